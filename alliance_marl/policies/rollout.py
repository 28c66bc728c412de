"""One episode: (policy name or object, env id and config, seed) → one metrics row.

Every policy goes through the same loop: ``policy.reset(seed)``, ``env.reset(seed)``,
then ``env.step(policy.act(obs))`` until the episode ends. The policy only sees the
observations. The row holds every key of ``env.unwrapped.metrics()`` plus
``steps`` and ``wall_time`` [s].

:func:`run_job` is the same for a job dict of an experiment grid (the rows that
:func:`alliance_marl.util.jobs.run_jobs` returns). Evaluation
(:mod:`alliance_marl.eval.runner` re-exports these) and training both run their
episodes here.

:func:`run_job_group` runs jobs of one env config (:func:`env_key`: env id, preset
and overrides; any policies and seeds) as one vector env, when its compiled batch
step can run them (``venv.fast_path``; :func:`group_key` is None for other configs,
whose jobs the runner sends out alone): a
:class:`~alliance_marl.policies.batched.BatchedTeamPolicy` of the jobs' policies acts
for all of them, and each row is the one :func:`run_job` gives for that job (env
``b`` of a batch plays the single env's trajectory, the batched policy the per-env
decisions), except ``wall_time``: the batch's wall time over its episodes. Other
groups run their jobs one after the other, in the group's envs. :func:`run_episodes`
does the same for one policy (a registered name, or a function of the env that builds
one) over several seeds, outside an experiment grid.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.envs.factory import make_env

__all__ = ["make_team_policy", "run_episode", "run_episodes", "run_job", "run_job_group",
           "env_key", "group_key", "grouping", "write_video"]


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


def run_job(job: dict[str, Any], env=None) -> dict[str, Any]:
    """One episode of a job dict → its result row (job columns, then metrics; with
    ``job["completion_times"]`` also the tasks' completion times). ``env``: run it in
    this env (made from the job's env id, preset and overrides)."""
    metrics = run_episode(job.get("policy_name", job["policy"]), env_id=job["env_id"],
                          preset=job["preset"], seed=job["seed"], overrides=job["overrides"],
                          policy_kwargs=job.get("policy_kwargs"),
                          completion_times=bool(job.get("completion_times")), env=env)
    return _job_row(job, metrics)


def _job_row(job: Mapping[str, Any], metrics: Mapping[str, Any]) -> dict[str, Any]:
    row = {"experiment": job["experiment"], "condition": job["condition"],
           "policy": job["policy"], "seed": job["seed"], **job["columns"]}
    row.update(metrics)
    return row


def env_key(job: Mapping[str, Any]) -> str:
    """The env config of a job (env id, preset, overrides) as a string."""
    return json.dumps([job["env_id"], job["preset"], job["overrides"]], sort_keys=True,
                      default=_plain)


def _plain(x: Any) -> Any:
    """JSON for what ``json`` cannot write: arrays and numpy scalars by value, else the
    repr."""
    return x.tolist() if isinstance(x, (np.ndarray, np.generic)) else repr(x)


_BATCHABLE: dict[str, bool] = {}


def group_key(job: Mapping[str, Any]) -> str | None:
    """The :func:`env_key` of a job when the vector env's compiled batch step can run
    its config, so that jobs of one key run together (:func:`run_job_group`); else None:
    a batch would run such jobs one by one anyway, so they go out alone and keep the
    workers evenly loaded. A config that cannot be built is None too (its job then
    reports the error itself)."""
    key = env_key(job)
    ok = _BATCHABLE.get(key)
    if ok is None:
        from alliance_marl.envs.factory import DEFAULT_PRESETS, env_module
        from alliance_marl.envs.vector import make_vector_env

        try:
            venv = make_vector_env(env_module(job["env_id"]), 1,
                                   job["preset"] or DEFAULT_PRESETS[job["env_id"]], None,
                                   None, "disabled", job["overrides"])
        except Exception:  # noqa: BLE001 - the job runs alone and raises there
            ok = False
        else:
            ok = venv.fast_path
            venv.close()
        _BATCHABLE[key] = ok
    return key if ok else None


def grouping(batch: bool) -> dict[str, Any]:
    """The ``run_jobs`` options (:func:`alliance_marl.util.jobs.run_jobs`) that run
    episode jobs (``fn=run_job``) in batches (:func:`run_job_group`), or one by one."""
    return {"group": group_key if batch else None, "group_fn": run_job_group}


def run_job_group(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``jobs`` (one :func:`env_key`), as one vector env when its
    compiled batch step runs them (module docstring)."""
    from alliance_marl.envs.factory import DEFAULT_PRESETS, env_module
    from alliance_marl.envs.vector import make_vector_env

    if not jobs:
        return []
    keys = {env_key(j) for j in jobs}
    if len(keys) > 1:
        raise ValueError(f"run_job_group: the jobs have {len(keys)} env configs: expected "
                         "one (env id, preset, overrides)")
    j0, n = jobs[0], len(jobs)
    venv = make_vector_env(env_module(j0["env_id"]), n,
                           j0["preset"] or DEFAULT_PRESETS[j0["env_id"]], None, None,
                           "disabled", j0["overrides"])
    try:
        if n == 1 or not venv.fast_path:
            return [run_job(j, env=e) for j, e in zip(jobs, venv.envs, strict=True)]
        return _run_batched(jobs, venv)
    finally:
        venv.close()


def _run_batched(jobs: list[dict[str, Any]], venv) -> list[dict[str, Any]]:
    """:func:`run_job_group` on the compiled batch step: ``venv`` has one env per job."""
    seeds = [int(j["seed"]) for j in jobs]
    pols = [make_team_policy(j.get("policy_name", j["policy"]), e, s, j.get("policy_kwargs"))
            for j, e, s in zip(jobs, venv.envs, seeds, strict=True)]
    metrics = _batched_metrics(pols, seeds, venv,
                               [bool(j.get("completion_times")) for j in jobs])
    return [_job_row(j, m) for j, m in zip(jobs, metrics, strict=True)]


def _batched_metrics(pols: list, seeds: list[int], venv,
                     completion_times: list[bool] | None = None) -> list[dict[str, Any]]:
    """Episode ``b`` of policy ``pols[b]`` on env ``b`` of ``venv`` (seed ``seeds[b]``),
    all as one batch: :func:`run_episode`'s rows (with ``completion_times[b]`` its
    tasks' completion times), ``wall_time`` the batch's over its episodes."""
    from alliance_marl.policies.batched import BatchedTeamPolicy

    n = len(pols)
    team = BatchedTeamPolicy(pols, venv.possible_agents, velocity=venv.velocity)
    team.reset(seed=seeds)
    venv.hold_ended = True  # an env whose episode ended waits for the others, unstepped
    obs, _ = venv.reset(seed=seeds)
    metrics: list[dict[str, Any] | None] = [None] * n
    steps = np.zeros(n, dtype=np.int64)
    running = np.ones(n, dtype=bool)
    t0 = time.perf_counter()
    while running.any():
        obs, _rew, term, trunc, _info = venv.step(
            team.act(obs, venv.episode_start, venv.awaiting_reset))
        steps[running] += 1
        for b in np.flatnonzero(running & (term | trunc)).tolist():
            running[b] = False
            env = venv.envs[b]
            m = dict(env.metrics())
            m["steps"] = int(steps[b])
            if completion_times and completion_times[b]:
                m["completion_times"] = env.task_times()[1].tolist()
            metrics[b] = m
    wall = (time.perf_counter() - t0) / n
    for m in metrics:
        ct = m.pop("completion_times", None)
        m["wall_time"] = wall
        if ct is not None:
            m["completion_times"] = ct
    return metrics


def run_episodes(policy: Any, seeds: Sequence[int], env_id: str = "orchard_v0",
                 preset: str | None = None, overrides: Mapping[str, Any] | None = None,
                 policy_kwargs: Mapping[str, Any] | None = None,
                 batch: bool = True) -> list[dict[str, Any]]:
    """One episode per seed, each row the one :func:`run_episode` gives for it alone
    (but for ``wall_time``). ``policy``: a registered name, or a function of the env
    that returns a new team policy for it (called once per episode). With ``batch``,
    the episodes run as one vector env with a batched team policy when the compiled
    batch step can run the config (``venv.fast_path``), else one after the other."""
    from alliance_marl.envs.factory import DEFAULT_PRESETS, env_module
    from alliance_marl.envs.vector import make_vector_env

    if not (isinstance(policy, str) or callable(policy)) or hasattr(policy, "act"):
        raise TypeError(f"policy {policy!r}: expected a registered name or a function of "
                        "the env that returns a new team policy (one policy object cannot "
                        "play several episodes at once)")
    seeds = [int(s) for s in seeds]
    if not seeds:
        return []

    def make(env):
        if isinstance(policy, str):
            return make_team_policy(policy, env, None, policy_kwargs)
        return policy(env)

    preset = preset or DEFAULT_PRESETS[env_id]
    overrides = dict(overrides or {})
    if not batch or len(seeds) == 1:
        rows = []
        for s in seeds:
            env = make_env(env_id, preset, overrides)
            rows.append(run_episode(make(env), env=env, seed=s))
        return rows
    venv = make_vector_env(env_module(env_id), len(seeds), preset, None, None, "disabled",
                           overrides)
    try:
        if not venv.fast_path:
            return [run_episode(make(e), env=e, seed=s)
                    for e, s in zip(venv.envs, seeds, strict=True)]
        return _batched_metrics([make(e) for e in venv.envs], seeds, venv)
    finally:
        venv.close()
