"""Speed of the pybullet backend against the kinematic one: env-steps/s and real-time
factor (simulated seconds per wall-clock second) on the ``small`` orchard.

Run ``python -m alliance_marl.bench_bullet`` (needs ``pip install
'alliance_marl[bullet]'``). For each robot count, backend and policy it times
``--steps`` env steps (resetting when an episode ends) and prints wall-clock and
CPU-time figures (CPU time is what to compare on a busy machine). Policies:

- ``random``: a uniformly random target among those the action mask allows, every
  step (as :mod:`alliance_marl.bench`); robots keep moving, the worst case for
  bullet;
- ``greedy``: nearest feasible basket, back to base at the threshold; robots wait
  for baskets, load and unload as in a real mission, and idle bullet robots sleep.

``--physics-rate`` times bullet at other physics rates [Hz] (default 240).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from alliance_marl.envs import obs_layout as L


def random_policy(env, rng: np.random.Generator):
    def act(obs):
        out = {}
        for a, o in obs.items():
            choices = np.flatnonzero(o["action_mask"])
            out[a] = int(choices[rng.integers(len(choices))])
        return out

    return act


def greedy_policy(env, rng: np.random.Generator | None = None):
    """Nearest feasible basket; nearest base at the threshold or once work is over.
    A basket claimed by a lower-index robot within the last second is left alone."""
    n_slots = env.unwrapped.config.n_task_slots
    heard: dict[str, dict[int, float]] = {a: {} for a in env.possible_agents}
    index = {a: i for i, a in enumerate(env.possible_agents)}

    def act(obs):
        out = {}
        for a, o in obs.items():
            s, tasks, mask, t = o["self"], o["tasks"], o["action_mask"], float(o["time"][0])
            for row in o["inbox"][o["inbox"][:, L.I_VALID] > 0]:
                if (row[L.I_TYPE] == L.TYPE_COLLECTION and row[L.I_KIND] == L.ACTIVATED
                        and row[L.I_SENDER] < index[a]):
                    heard[a][int(row[L.I_TASK])] = t
            bases = np.flatnonzero(mask[1 + n_slots:])
            if len(bases) and (s[L.S_LOAD] >= s[L.S_THRESHOLD] or s[L.S_WORK_OVER]):
                out[a] = L.base_action(n_slots, int(bases[np.argmin(o["bases"][bases,
                                                                               L.B_DIST])]))
                continue
            free = [int(k) for k in np.flatnonzero(mask[1:1 + n_slots])
                    if t - heard[a].get(int(tasks[k, L.T_ID]), -math.inf) > 1.0]
            out[a] = L.slot_action(min(free, key=lambda k: tasks[k, L.T_DIST])) if free else 0
        return out

    return act


POLICIES = {"random": random_policy, "greedy": greedy_policy}


def make_env(physics: str, n_robots: int, physics_rate: float | None = None):
    from alliance_marl.envs import orchard_v0

    kw = {} if physics_rate is None else {"physics_rate": physics_rate}
    return orchard_v0.parallel_env("small", physics=physics, n_robots=n_robots, **kw)


def time_env(env, policy_name: str, steps: int, seed: int = 0) -> dict[str, float]:
    """Run ``steps`` env steps; returns env-steps/s and real-time factors (wall, CPU)."""
    rng = np.random.default_rng(seed)
    policy = POLICIES[policy_name](env, rng)
    obs, _ = env.reset(seed=seed)
    dt = env.unwrapped.config.dt
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            policy = POLICIES[policy_name](env, rng)
        obs, *_ = env.step(policy(obs))
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    return {"sps": steps / wall, "rtf": steps * dt / wall, "sps_cpu": steps / cpu,
            "rtf_cpu": steps * dt / cpu}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m alliance_marl.bench_bullet",
                                description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, nargs="+", default=[3, 10])
    p.add_argument("--policies", nargs="+", default=["random", "greedy"],
                   choices=sorted(POLICIES))
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--physics-rate", type=float, nargs="+", default=[240.0],
                   help="bullet physics rates to time [Hz]")
    args = p.parse_args(argv)
    print(f"orchard_v0 preset=small, {args.steps} steps per row, dt = 0.1 s")
    head = (f"{'robots':>6} {'policy':>7} {'backend':>14} {'env-steps/s':>12} "
            f"{'real-time x':>12} {'env-steps/s cpu':>16} {'real-time x cpu':>16}")
    print(head)
    print("-" * len(head))
    for n in args.robots:
        for pol in args.policies:
            runs = [("kinematic", None)] + [("bullet", r) for r in args.physics_rate]
            for physics, rate in runs:
                env = make_env(physics, n, rate)
                res = time_env(env, pol, args.steps, args.seed)
                env.close()
                name = physics if rate is None else f"bullet@{rate:g}Hz"
                print(f"{n:>6} {pol:>7} {name:>14} {res['sps']:>12,.0f} {res['rtf']:>12,.1f} "
                      f"{res['sps_cpu']:>16,.0f} {res['rtf_cpu']:>16,.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
