"""Recorded trajectory hashes: the envs' trajectories must not change when the
simulation's code is restructured.

Each case runs an env (random masked actions, or ALLIANCE in the loop) for a fixed
number of steps and hashes every step's observations and rewards, in agent and key
order, then the episode metrics. ``golden_trajectories.json`` holds the hashes that
the code gave when the file was written; ``tests/envs/test_golden.py`` checks that
today's code gives the same ones. Rewrite the file only for a change that is meant
to alter trajectories, and say so in the commit:

    python -m tests.envs.golden --write

The hashes are of float64 bytes, so they hold for one platform's C library and numpy
(``sin``, ``cos``, ``atan2``, ``hypot``); the file records the platform it was written
on and the test skips elsewhere.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
from pathlib import Path

import numpy as np

PATH = Path(__file__).with_name("golden_trajectories.json")

_FAULTS = [{"kind": "fail", "robot": 1, "at": 20.0}, {"kind": "join", "robot": 3, "at": 30.0}]
_STALL = [{"kind": "stall", "robot": 2, "at": 15.0, "duration": 10.0},
          {"kind": "slow", "robot": 0, "at": 5.0, "factor": 0.5},
          {"kind": "fail", "robot": 1, "at": 60.0}]
_TIMED_FAULTS = [{"kind": "slow", "robot": 0, "at": 5.0, "factor": 0.5},
                 {"kind": "radio", "robot": 1, "at": 8.0, "duration": 20.0},
                 {"kind": "stall", "robot": 2, "at": 15.0, "duration": 10.0},
                 {"kind": "fail", "robot": 1, "at": 60.0}]

# name -> (env, preset, policy, steps, seed, overrides)
CASES: dict[str, tuple[str, str, str, int, int, dict]] = {
    "orchard-task": ("orchard", "small", "random", 700, 5, dict(n_robots=3)),
    "orchard-velocity": ("orchard", "small", "random", 700, 5,
                         dict(n_robots=4, action_mode="velocity")),
    "orchard-faults-loss": ("orchard", "small", "random", 700, 5,
                            dict(n_robots=4, loss_prob=0.3, inbox_size=1, faults=_FAULTS)),
    "orchard-rays-noise": ("orchard", "small", "random", 700, 5,
                           dict(n_robots=2, n_rays=2, gps_noise=0.05, compass_noise=0.02)),
    "orchard-hetero-range": ("orchard", "small", "random", 700, 2,
                             dict(n_robots=3, capacity=[30, 40, 60], threshold=[5, 15, 30],
                                  comm_range=8.0, jitter=0.3)),
    "orchard-alliance-faults": ("orchard", "small", "alliance", 2500, 3,
                                dict(n_robots=4, faults=_STALL)),
    "orchard-alliance-velocity": ("orchard", "small", "alliance", 2500, 3,
                                  dict(n_robots=3, action_mode="velocity")),
    "orchard-alliance-default": ("orchard", "default", "alliance", 3000, 1, {}),
    "orchard-expiry": ("orchard", "small", "alliance", 2500, 2,
                       dict(n_robots=3, task_expiry=3.0, beacon_period=5.0,
                            loss_model="gilbert_elliott", jitter=0.2)),
    "orchard-bullet": ("orchard", "small", "random", 300, 4,
                       dict(n_robots=3, physics="bullet")),
    "orchard-bullet-alliance": ("orchard", "small", "alliance", 600, 4,
                                dict(n_robots=2, physics="bullet")),
    "timed-thesis-fail": ("timed", "thesis-3-fail", "alliance", 0, 2, dict(work_model="thesis")),
    "timed-plain-join": ("timed", "thesis-3-join", "alliance", 0, 2, {}),
    "timed-loss-few-slots": ("timed", "thesis-1", "alliance", 0, 2,
                             dict(n_robots=5, work_model="thesis", thesis_first_iteration=10,
                                  loss_prob=0.3, inbox_size=1, n_task_slots=8)),
    "timed-stall-radio-slow": ("timed", "thesis-1", "alliance", 0, 3,
                               dict(n_robots=3, work_model="thesis", faults=_TIMED_FAULTS,
                                    loss_prob=0.2)),
    "timed-random-faults": ("timed", "thesis-1", "random", 0, 6,
                            dict(n_robots=4, mttf=40.0, mttr=8.0, comm_range=6.0,
                                 robot_positions=[[0, 0], [5, 0], [0, 5], [9, 9]],
                                 jitter=0.3)),
    "timed-expiry": ("timed", "thesis-1", "alliance", 0, 1,
                     dict(n_robots=3, task_expiry=4.0, loss_model="gilbert_elliott",
                          beacon_period=3.0, faults=[{"kind": "fail", "robot": 0,
                                                      "at": 30.0}])),
    "timed-fused": ("timed", "thesis-1", "alliance", 0, 4, dict(n_robots=3)),
    "timed-random": ("timed", "thesis-1", "random", 0, 4,
                     dict(n_robots=3, work_time=[5.0, 10.0, 3.0], broadcast_period=0.1)),
}


def digest(h, obs: dict, rew: dict) -> None:
    """Feed one step's observations and rewards, in agent and key order, to ``h``."""
    for a in sorted(obs):
        for key in sorted(obs[a]):
            h.update(np.ascontiguousarray(obs[a][key]).tobytes())
    h.update(np.array([rew[a] for a in sorted(rew)], dtype=float).tobytes())


def _make(kind: str, preset: str, kw: dict):
    from alliance_marl.envs import orchard_v0, timed_tasks_v0

    mod = orchard_v0 if kind == "orchard" else timed_tasks_v0
    return mod.parallel_env(preset, **kw)


def trajectory_hash(name: str, **extra) -> str:
    """The hash of case ``name`` run by today's code (``extra``: more overrides, such
    as ``kernels="python"``, which must not change it)."""
    from alliance_marl.policies.registry import make_policy
    from tests.conftest import masked_random_actions

    kind, preset, policy, steps, seed, kw = CASES[name]
    env = _make(kind, preset, {**kw, **extra})
    rng = np.random.default_rng(seed)
    pol = None
    if policy != "random" or kind == "timed":
        pol = make_policy(policy, env)
        pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    h = hashlib.sha256()
    k = 0
    while env.agents and (steps == 0 or k < steps):
        act = pol.act(obs) if pol is not None else masked_random_actions(env, obs, rng)
        obs, rew, *_ = env.step(act)
        digest(h, obs, rew)
        k += 1
    h.update(repr(sorted(env.unwrapped.metrics().items())).encode())
    env.close()
    return h.hexdigest()


def platform_id() -> str:
    return f"{platform.system()}-{platform.machine()}-{platform.libc_ver()[0]}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help="rewrite golden_trajectories.json")
    ap.add_argument("--case", action="append", help="only these cases (not with --write)")
    ap.add_argument("--kernels", default="auto", help="the envs' kernels option")
    args = ap.parse_args()
    if args.case:
        for name in args.case:
            print(name, trajectory_hash(name, kernels=args.kernels))
        return
    out = {"platform": platform_id(), "numpy": np.__version__,
           "hashes": {name: trajectory_hash(name) for name in CASES}}
    if args.write:
        PATH.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
