"""Environments by id: ``make_env("orchard_v0", "default", {"loss_prob": 0.3})``.

The env ids are the modules' names (``orchard_v0``, ``timed_tasks_v0``); each module
is imported when its env is first made. Training, evaluation and the command line
build their envs here (:mod:`alliance_marl.eval.runner` re-exports these names).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

__all__ = ["ENV_MODULES", "DEFAULT_PRESETS", "env_module", "make_env"]

ENV_MODULES = {
    "orchard_v0": "alliance_marl.envs.orchard_v0",
    "timed_tasks_v0": "alliance_marl.envs.timed_tasks_v0",
}
DEFAULT_PRESETS = {"orchard_v0": "default", "timed_tasks_v0": "thesis-1"}


def env_module(env_id: str):
    if env_id not in ENV_MODULES:
        raise ValueError(f"unknown env {env_id!r}; expected one of {sorted(ENV_MODULES)}")
    return importlib.import_module(ENV_MODULES[env_id])


def make_env(env_id: str = "orchard_v0", preset: str | None = None,
             overrides: Mapping[str, Any] | None = None):
    """A ParallelEnv by id, preset and config overrides."""
    mod = env_module(env_id)
    return mod.parallel_env(preset or DEFAULT_PRESETS[env_id], **dict(overrides or {}))
