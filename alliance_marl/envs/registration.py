"""PettingZoo registration of the env presets (parallel and AEC ids)."""

from __future__ import annotations

from collections.abc import Iterable


def register_presets(env_name: str, module: str, presets: Iterable[str]) -> list[str]:
    """Register ``alliance_marl/<env_name>-<preset>-v0`` for each preset, as
    ``module:parallel_env`` and ``module:raw_env`` with ``preset=<preset>``
    (idempotent); returns the ids."""
    import warnings

    from pettingzoo.env_registry.registration import aec_registry, parallel_registry, register

    ids = []
    for name in presets:
        rid = f"alliance_marl/{env_name}-{name}-v0"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if rid not in parallel_registry:
                register("parallel", rid, f"{module}:parallel_env", kwargs={"preset": name})
            if rid not in aec_registry:
                register("aec", rid, f"{module}:raw_env", kwargs={"preset": name})
        ids.append(rid)
    return ids


def register_gym(gym_id: str, entry_point: str, **kwargs) -> str:
    """Register a Gymnasium id (``gymnasium.make(gym_id)``) once; returns it."""
    import gymnasium

    if gym_id not in gymnasium.registry:
        gymnasium.register(gym_id, entry_point=entry_point, kwargs=kwargs)
    return gym_id
