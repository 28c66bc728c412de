"""Environments: ``orchard_v0`` (and ``timed_tasks_v0``), registered with PettingZoo.

Registered ids (``pettingzoo.make("parallel", id)`` / ``("aec", id)``):
``alliance_marl/orchard-small-v0``, ``alliance_marl/orchard-default-v0``,
``alliance_marl/orchard-large-v0``, ``alliance_marl/orchard-thesis-v0``, and
``alliance_marl/timed-thesis-1-v0``, ``alliance_marl/timed-thesis-2-v0``,
``alliance_marl/timed-thesis-3-base-v0``, ``alliance_marl/timed-thesis-3-fail-v0``,
``alliance_marl/timed-thesis-3-join-v0``.
"""

from __future__ import annotations

from alliance_marl.envs.config import ConfigError, OrchardConfig, RadioConfig
from alliance_marl.envs.presets import ORCHARD_PRESETS


def _register() -> None:
    import warnings

    from pettingzoo.env_registry.registration import aec_registry, parallel_registry, register

    for name in ORCHARD_PRESETS:
        rid = f"alliance_marl/orchard-{name}-v0"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if rid not in parallel_registry:
                register("parallel", rid, "alliance_marl.envs.orchard_v0:parallel_env",
                         kwargs={"preset": name})
            if rid not in aec_registry:
                register("aec", rid, "alliance_marl.envs.orchard_v0:raw_env",
                         kwargs={"preset": name})
    from alliance_marl.envs.timed_tasks_v0 import register_presets

    register_presets()


_register()

__all__ = ["ConfigError", "OrchardConfig", "RadioConfig", "ORCHARD_PRESETS"]
