"""Speed benchmark: env-steps/s and agent-steps/s with random (masked) actions.

Run ``alliance-marl bench`` or ``python -m alliance_marl.bench``. For each robot count
and action mode it times ``--steps`` env steps of the default orchard (resetting when
an episode ends) and a trivial dict-only ``ParallelEnv`` with the same agents and
observation keys, the floor cost of the PettingZoo API. Random actions are drawn
from the action mask with a seeded numpy generator (not ``space.sample``, whose
own cost would dominate).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np


class TrivialParallelEnv:
    """Dict-only ParallelEnv with the orchard's agent names and observation keys."""

    def __init__(self, n: int, keys: list[str]) -> None:
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents = list(self.possible_agents)
        self._obs = {k: np.zeros(4, dtype=np.float32) for k in keys}
        self.t = 0

    def reset(self, seed: int | None = None):
        self.agents = list(self.possible_agents)
        return {a: self._obs for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        self.t += 1
        obs = {a: self._obs for a in self.agents}
        rew = dict.fromkeys(self.agents, 0.0)
        term = dict.fromkeys(self.agents, False)
        trunc = dict.fromkeys(self.agents, False)
        return obs, rew, term, trunc, {a: {} for a in self.agents}


def _random_action_fn(env, rng: np.random.Generator):
    mode = env.unwrapped.config.action_mode if hasattr(env.unwrapped, "config") else "task"

    def act(obs: dict) -> dict:
        out = {}
        for a, o in obs.items():
            m = o["action_mask"]
            choices = np.flatnonzero(m)
            tgt = int(choices[rng.integers(len(choices))])
            if mode == "velocity":
                out[a] = {"target": tgt, "twist": rng.uniform(-1, 1, 2).astype(np.float32)}
            else:
                out[a] = tgt
        return out

    return act


def time_env(env, steps: int, seed: int = 0, policy=None) -> tuple[float, float]:
    """Run ``steps`` env steps; returns (env-steps/s, simulated seconds per wall second)."""
    rng = np.random.default_rng(seed)
    act = policy or _random_action_fn(env, rng)
    obs, _ = env.reset(seed=seed)
    dt = getattr(getattr(env.unwrapped, "config", None), "dt", 0.0)
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        obs, *_ = env.step(act(obs))
    wall = time.perf_counter() - t0
    return steps / wall, steps * dt / wall


def time_trivial(n: int, keys: list[str], steps: int) -> float:
    env = TrivialParallelEnv(n, keys)
    obs, _ = env.reset()
    acts = dict.fromkeys(env.agents, 0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(acts)
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    from alliance_marl.envs import orchard_v0

    p = argparse.ArgumentParser(prog="alliance-marl bench", description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, nargs="+", default=[3, 10, 30])
    p.add_argument("--modes", nargs="+", default=["task", "velocity"],
                   choices=["task", "velocity"])
    p.add_argument("--preset", default="default")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print(f"orchard_v0 preset={args.preset}, random masked actions, {args.steps} steps")
    print(f"{'robots':>6} {'mode':>8} {'env-steps/s':>12} {'agent-steps/s':>14} "
          f"{'real-time x':>12} {'trivial env-steps/s':>20}")
    for n in args.robots:
        for mode in args.modes:
            env = orchard_v0.parallel_env(args.preset, n_robots=n, action_mode=mode)
            keys = list(env.observation_space(env.possible_agents[0]).spaces)
            sps, rtf = time_env(env, args.steps, args.seed)
            triv = time_trivial(n, keys, args.steps)
            print(f"{n:>6} {mode:>8} {sps:>12,.0f} {sps * n:>14,.0f} {rtf:>12,.0f} "
                  f"{triv:>20,.0f}")
            env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
