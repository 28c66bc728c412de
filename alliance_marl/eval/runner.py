"""One episode: (policy name or object, env id and config, seed) → one metrics row.

Every policy goes through the same loop: ``policy.reset(seed)``, ``env.reset(seed)``,
then ``env.step(policy.act(obs))`` until the episode ends. The policy only sees the
observations. The row holds every key of ``env.unwrapped.metrics()`` plus
``steps`` and ``wall_time`` [s].
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Mapping
from typing import Any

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


def make_team_policy(policy: Any, env, seed: int | None = None,
                     policy_kwargs: Mapping[str, Any] | None = None):
    """A policy object from a registry name (``"alliance"``, ``"greedy"``, ...) or an
    object with ``reset``/``act``."""
    if isinstance(policy, str):
        from alliance_marl.policies.registry import make_policy

        return make_policy(policy, env, **dict(policy_kwargs or {}))
    if not (hasattr(policy, "act") and hasattr(policy, "reset")):
        raise TypeError(f"policy {policy!r}: expected a registered name or an object with "
                        "reset(seed) and act(observations)")
    return policy


def run_episode(policy: Any, env_id: str = "orchard_v0", preset: str | None = None,
                seed: int = 0, overrides: Mapping[str, Any] | None = None,
                policy_kwargs: Mapping[str, Any] | None = None, record: str | None = None,
                max_steps: int | None = None, env=None,
                completion_times: bool = False) -> dict[str, Any]:
    """Run one episode and return its metrics row (see module docstring).

    ``record``: write a GIF/MP4 of the episode there (orchard; needs ``imageio``).
    ``completion_times``: also return the tasks' completion times [s] (task-id order,
    NaN = not completed) under ``"completion_times"``.
    """
    if env is None:
        ov = dict(overrides or {})
        if record:
            ov["render_mode"] = "rgb_array"
        env = make_env(env_id, preset, ov)
    pol = make_team_policy(policy, env, seed, policy_kwargs)
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    frames = [env.render()] if record else None
    steps = 0
    t0 = time.perf_counter()
    while env.agents and (max_steps is None or steps < max_steps):
        obs, *_ = env.step(pol.act(obs))
        steps += 1
        if frames is not None:
            frames.append(env.render())
    wall = time.perf_counter() - t0
    row = dict(env.unwrapped.metrics())
    row["steps"] = steps
    row["wall_time"] = wall
    if completion_times:
        row["completion_times"] = env.unwrapped.task_times()[1].tolist()
    if frames is not None:
        write_video(record, frames, fps=int(round(1.0 / env.unwrapped.config.dt)))
    env.close()
    return row


def write_video(path: str, frames: list, fps: int = 10) -> None:
    """Write frames (uint8 HxWx3) to a GIF or MP4 (by extension)."""
    try:
        import imageio.v2 as imageio
    except ImportError as exc:  # pragma: no cover - depends on extras
        raise ImportError("recording needs imageio: pip install 'alliance_marl[render]'") from exc
    frames = [f for f in frames if f is not None][::max(1, fps // 5)]
    if path.endswith(".gif"):
        imageio.mimsave(path, frames, duration=1.0 / 5)
    else:
        imageio.mimsave(path, frames, fps=5)
