"""Compile every numba kernel of the package into numba's on-disk cache, once.

The kernels compile on first use (a minute or two in all); later processes load them
from the cache in seconds. Running this first, in one process, spares parallel test
workers or experiment workers from each compiling the same kernels at the same time::

    python -m alliance_marl.compile
"""

from __future__ import annotations

import time


def compile_all() -> list[tuple[str, float]]:
    """Compile (or load) the kernels by running a few steps of each path that uses
    them (numba compiles a kernel for the argument types of its first call); returns
    ``(what, seconds)`` per path."""
    import importlib.util

    from alliance_marl.envs import orchard_v0, timed_tasks_v0
    from alliance_marl.policies.batched import BatchedTeamPolicy
    from alliance_marl.policies.registry import make_policy

    def single(mod, preset, steps=60, **kw):
        env = mod.parallel_env(preset, **kw)
        pol = make_policy("alliance", env)
        pol.reset(seed=0)
        obs, _ = env.reset(seed=0)
        for _ in range(steps):
            obs, *_ = env.step(pol.act(obs))

    def batch(parallel, mod=orchard_v0, preset="small"):
        venv = mod.vector_env(2, preset, fast_parallel=parallel)
        pol = BatchedTeamPolicy.from_vector_env("alliance", venv)
        pol.reset(seed=0)
        obs, _ = venv.reset(seed=0)
        for _ in range(60):
            obs, *_ = venv.step(pol.act(obs, venv.episode_start, venv.awaiting_reset))

    paths = [
        ("orchard, ALLIANCE", lambda: single(orchard_v0, "small")),
        ("orchard, Python step", lambda: single(orchard_v0, "small", loss_prob=0.1)),
        ("orchard, velocity mode", lambda: single(orchard_v0, "small",
                                                  action_mode="velocity")),
        ("timed tasks, ALLIANCE", lambda: single(timed_tasks_v0, "thesis-1")),
        ("timed tasks, faults", lambda: single(timed_tasks_v0, "thesis-3-fail")),
        ("vector env, batched ALLIANCE", lambda: batch(False)),
        ("vector env, parallel", lambda: batch(True)),
        ("timed vector env", lambda: batch(False, timed_tasks_v0, "thesis-1")),
        ("timed vector env, parallel", lambda: batch(True, timed_tasks_v0, "thesis-1")),
    ]
    if importlib.util.find_spec("pybullet") is not None:
        paths.append(("orchard on pybullet", lambda: single(orchard_v0, "small", steps=5,
                                                            physics="bullet")))
    out = []
    for name, run in paths:
        t0 = time.perf_counter()
        run()
        out.append((name, time.perf_counter() - t0))
    return out


def main() -> None:
    for name, s in compile_all():
        print(f"{name:>30}: {s:6.1f} s")


if __name__ == "__main__":
    main()
