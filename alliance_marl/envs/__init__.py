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
from alliance_marl.envs.team_view import CentralisedTeamEnv as CentralisedTeamEnv


def _register() -> None:
    from alliance_marl.envs.registration import register_presets
    from alliance_marl.envs.timed_tasks_v0 import register_presets as register_timed

    register_presets("orchard", "alliance_marl.envs.orchard_v0", ORCHARD_PRESETS)
    register_timed()


_register()

__all__ = ["ConfigError", "OrchardConfig", "RadioConfig", "ORCHARD_PRESETS"]
