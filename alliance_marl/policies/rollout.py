"""One episode: (policy name or object, env id and config, seed) → one metrics row.

Every policy goes through the same loop: ``policy.reset(seed)``, ``env.reset(seed)``,
then ``env.step(policy.act(obs))`` until the episode ends. The policy only sees the
observations. The row holds every key of ``env.unwrapped.metrics()`` plus
``steps`` and ``wall_time`` [s].

:func:`run_job` is the same for a job dict of an experiment grid (the rows that
:func:`alliance_marl.util.jobs.run_jobs` returns). Evaluation
(:mod:`alliance_marl.eval.runner` re-exports these) and training both run their
episodes here.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from alliance_marl.envs.factory import make_env

__all__ = ["make_team_policy", "run_episode", "run_job", "write_video"]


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


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of a job dict → its result row (job columns, then metrics; with
    ``job["completion_times"]`` also the tasks' completion times)."""
    metrics = run_episode(job.get("policy_name", job["policy"]), env_id=job["env_id"],
                          preset=job["preset"], seed=job["seed"], overrides=job["overrides"],
                          policy_kwargs=job.get("policy_kwargs"),
                          completion_times=bool(job.get("completion_times")))
    row = {"experiment": job["experiment"], "condition": job["condition"],
           "policy": job["policy"], "seed": job["seed"], **job["columns"]}
    row.update(metrics)
    return row
