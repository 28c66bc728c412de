"""Speed benchmark: env-steps/s and agent-steps/s with random (masked) actions.

Run ``alliance-marl bench`` or ``python -m alliance_marl.bench``. For each robot count
and action mode it times ``--steps`` env steps of the default orchard (resetting when
an episode ends) and a trivial dict-only ``ParallelEnv`` with the same agents and
observation keys, the floor cost of the PettingZoo API. Random actions are drawn
from the action mask with a seeded numpy generator (not ``space.sample``, whose
own cost would dominate). ``env-steps/s`` counts the whole loop (drawing the actions
included); ``env.step alone`` leaves the action draws out. Each timing starts after
a short warm-up, so the compiled kernels (``OrchardConfig.kernels``) are loaded, and
each row is the fastest of ``--repeat`` runs of the same seeded steps.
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
    """Uniform random allowed target per agent (one uniform draw per agent per step)."""
    mode = env.unwrapped.config.action_mode if hasattr(env.unwrapped, "config") else "task"

    def act(obs: dict) -> dict:
        out = {}
        u = rng.random(len(obs)).tolist()
        for (a, o), ui in zip(obs.items(), u, strict=True):
            choices = [i for i, m in enumerate(o["action_mask"].tolist()) if m]
            tgt = choices[int(ui * len(choices))]
            if mode == "velocity":
                out[a] = {"target": tgt, "twist": rng.uniform(-1, 1, 2).astype(np.float32)}
            else:
                out[a] = tgt
        return out

    return act


WARMUP_STEPS = 50
"""Steps run before timing (compiled kernels load from numba's cache on first use)."""


def time_env(env, steps: int, seed: int = 0, policy=None) -> tuple[float, float, float]:
    """Run ``steps`` env steps after a short warm-up; returns (env-steps/s, simulated
    seconds per wall second, env-steps/s counting ``env.step`` alone, not the policy)."""
    rng = np.random.default_rng(seed)
    act = policy or _random_action_fn(env, rng)
    obs, _ = env.reset(seed=seed)
    for _ in range(WARMUP_STEPS):
        obs, *_ = env.step(act(obs)) if env.agents else env.reset()
    obs, _ = env.reset(seed=seed)
    dt = getattr(getattr(env.unwrapped, "config", None), "dt", 0.0)
    t_act = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        t1 = time.perf_counter()
        a = act(obs)
        t_act += time.perf_counter() - t1
        obs, *_ = env.step(a)
    wall = time.perf_counter() - t0
    return steps / wall, steps * dt / wall, steps / (wall - t_act)


def time_trivial(n: int, keys: list[str], steps: int) -> float:
    env = TrivialParallelEnv(n, keys)
    obs, _ = env.reset()
    acts = dict.fromkeys(env.agents, 0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(acts)
    return steps / (time.perf_counter() - t0)


def time_alliance(env, steps: int, seed: int = 0, kernels: str = "auto",
                  policy: str = "alliance") -> tuple[float, float]:
    """ALLIANCE in the loop: (real-time factor, policy µs per robot per step).
    ``kernels``: the controllers' option (``"python"``, ``"auto"`` or ``"numba"``);
    ``policy``: a registered ALLIANCE variant (``alliance``, ``alliance-eta``, ...)."""
    from alliance_marl.policies.registry import make_policy

    pol = make_policy(policy, env, kernels=kernels)
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(WARMUP_STEPS):
        obs, *_ = env.step(pol.act(obs)) if env.agents else env.reset()
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    t_pol = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            pol.reset()
            obs, _ = env.reset()
        t1 = time.perf_counter()
        acts = pol.act(obs)
        t_pol += time.perf_counter() - t1
        obs, *_ = env.step(acts)
    wall = time.perf_counter() - t0
    n = len(env.possible_agents)
    return steps * env.unwrapped.config.dt / wall, t_pol / steps / n * 1e6


def alliance_table(robots: list[int], steps: int, seed: int, repeat: int = 3,
                   kernels: str = "auto", policies: tuple[str, ...] = ("alliance",),
                   overrides: dict[str, Any] | None = None) -> None:
    """ALLIANCE in the loop on the timed tasks (thesis-2) and the default orchard
    (``overrides``: config overrides of every row; an env whose config has no such
    field prints its rows as n/a)."""
    from alliance_marl.envs import orchard_v0, timed_tasks_v0

    ov = overrides or {}
    print(f"ALLIANCE in the loop, {steps} steps, best of {repeat}, kernels: "
          f"{_kernels_in_use(kernels)}" + (f"; overrides {ov}" if ov else ""))
    print(f"{'env':>28} {'policy':>14} {'robots':>6} {'real-time x':>12} "
          f"{'policy us/robot/step':>21}")
    timed_kw = {"schedule": "start_gaps", "kernels": kernels, **ov}
    cases = [("timed thesis-2 (100 tasks)", timed_tasks_v0, "thesis-2", timed_kw),
             ("orchard default", orchard_v0, "default", {"kernels": kernels, **ov})]
    for name, mod, preset, kw in cases:
        why = _config_error(mod, preset, kw)
        if why:
            print(f"{name:>28} {'':>14} {'':>6} {'n/a':>12} {'':>21}  (--set: {why[:60]})")
            continue
        for n in robots:
            for pol in policies:
                try:
                    runs = [time_alliance(mod.parallel_env(preset, n_robots=n, **kw), steps,
                                          seed, kernels, pol) for _ in range(repeat)]
                except ValueError as exc:  # e.g. no shipped artefact for this env
                    print(f"{name:>28} {pol:>14} {n:>6} {'n/a':>12} {'':>21}  "
                          f"({str(exc).splitlines()[0][:60]})")
                    continue
                rtf, us = max(runs, key=lambda r: r[0])
                print(f"{name:>28} {pol:>14} {n:>6} {rtf:>12,.0f} {us:>21,.1f}")


def _config_error(mod, preset: str, overrides: dict[str, Any]) -> str | None:
    """Why ``mod.make_config(preset, **overrides)`` fails (the first line), or None."""
    from alliance_marl.envs.config import ConfigError

    try:
        mod.make_config(preset, **overrides)
    except ConfigError as exc:
        return str(exc).splitlines()[0]
    return None


def _kernels_in_use(choice: str = "auto") -> str:
    return "python (uncompiled)" if choice == "python" else "numba"


def time_vector(venv, env_steps: int, seed: int = 0, policy=None) -> tuple[float, float]:
    """Env-steps/s of a vector env (``B`` env-steps per ``step`` call) with random masked
    actions, or ``policy`` (a :class:`~alliance_marl.policies.batched.BatchedTeamPolicy`),
    in the loop; and of its ``step`` calls alone (the single env's ``env.step alone``;
    VMAS's rows draw their actions before the timing)."""
    rng = np.random.default_rng(seed)
    if policy is not None:
        policy.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    calls = max(1, env_steps // venv.num_envs)

    def act(o):
        if policy is None:
            return venv.sample_masked(o, rng)
        return policy.act(o, venv.episode_start, venv.awaiting_reset)

    for _ in range(min(20, calls)):  # warm-up
        obs, *_ = venv.step(act(obs))
    clock, alone = time.perf_counter, 0.0
    t0 = clock()
    for _ in range(calls):
        a = act(obs)
        t1 = clock()
        obs, *_ = venv.step(a)
        alone += clock() - t1
    n = calls * venv.num_envs
    return n / (clock() - t0), n / alone


def _best(runs: list[tuple[float, ...]]) -> tuple[float, ...]:
    """The fastest of repeated runs, column by column."""
    return tuple(max(col) for col in zip(*runs, strict=True))


def vector_table(robots: list[int], num_envs: list[int], preset: str, steps: int,
                 seed: int, repeat: int, alliance: bool, policies: tuple[str, ...],
                 fast_parallel: bool = False, env_name: str = "orchard",
                 per_world: bool = False, overrides: dict[str, Any] | None = None) -> None:
    """The vector env beside the single env, in the same run: random masked actions,
    or (``alliance``) the batched policies beside the single-env policies. The vector
    env runs its fast path (the compiled batch step) whenever the config is in its
    scope; the ``path`` column says which step ran (``fast``, ``fast-par`` with
    ``fast_parallel``, or ``per-world``). ``env_name``: ``"orchard"`` or ``"timed"``;
    ``per_world``: also a row with the fast path off (``fast=False``) at each ``B``;
    ``overrides``: config overrides of every env (``--set``)."""
    from alliance_marl.envs import orchard_v0, timed_tasks_v0
    from alliance_marl.policies.batched import BatchedTeamPolicy

    mod = timed_tasks_v0 if env_name == "timed" else orchard_v0
    what = ", ".join(policies) if alliance else "random masked actions"
    print(f"{mod.__name__.rsplit('.', 1)[-1]} preset={preset} vector_env, {what}, "
          f"{steps} env-steps per row, "
          f"best of {repeat}; single = one parallel_env in the same run "
          f"({'policy and env' if alliance else 'env.step alone'})"
          + (f"; overrides {overrides}" if overrides else ""))
    print(f"{'robots':>6} {'policy':>14} {'B':>6} {'path':>9} {'vector env-steps/s':>19} "
          f"{'single env-steps/s':>19} {'ratio':>6} {'venv.step alone':>16}")
    for n in robots:
        for name in (policies if alliance else ("random",)):
            ov = {"n_robots": n, **(overrides or {})}
            env = mod.parallel_env(preset, **ov)
            if alliance:  # real-time factor / dt = env-steps/s
                single = max(time_alliance(env, steps, seed, policy=name)[0]
                             for _ in range(repeat)) / env.unwrapped.config.dt
            else:
                single = max(time_env(env, steps, seed)[2] for _ in range(repeat))
            env.close()
            for b in num_envs:
                for fast in ((None, False) if per_world else (None,)):
                    venv = mod.vector_env(b, preset, fast=fast, fast_parallel=fast_parallel,
                                          **ov)
                    path = ("per-world" if not venv.fast_path
                            else "fast-par" if fast_parallel else "fast")
                    pol = BatchedTeamPolicy.from_vector_env(name, venv) if alliance else None
                    vec, alone = _best([time_vector(venv, steps, seed, pol)
                                        for _ in range(repeat)])
                    venv.close()
                    print(f"{n:>6} {name:>14} {b:>6} {path:>9} {vec:>19,.0f} "
                          f"{single:>19,.0f} {vec / single:>6.2f} {alone:>16,.0f}")


def time_vmas(scenario: str, num_envs: int, n_agents: int, env_steps: int,
               seed: int = 0) -> float:
    """Env-steps/s of a VMAS scenario on torch CPU (``B`` env-steps per ``step``), with
    random actions drawn before the timing. Needs ``pip install vmas``."""
    import torch
    import vmas

    env = vmas.make_env(scenario, num_envs=num_envs, device="cpu", continuous_actions=True,
                        n_agents=n_agents, seed=seed)
    env.reset()
    calls = max(1, env_steps // num_envs)
    acts = [[env.get_random_action(a) for a in env.agents] for _ in range(8)]
    with torch.no_grad():
        for i in range(min(20, calls)):  # warm-up
            env.step(acts[i % 8])
        t0 = time.perf_counter()
        for i in range(calls):
            env.step(acts[i % 8])
    return calls * num_envs / (time.perf_counter() - t0)


def vmas_rows(num_envs: list[int], steps: int, seed: int, repeat: int,
              fast_parallel: bool = False) -> None:
    """VMAS ``transport`` (4 agents) at each ``B``, torch CPU, beside the orchard vector
    env's fast path with 3 robots measured in the same run (``fast_parallel``: over
    numba's threads, as VMAS uses torch's)."""
    from alliance_marl.envs import orchard_v0

    try:
        import vmas  # noqa: F401
    except ImportError:
        print("VMAS comparison skipped: pip install vmas")
        return
    print(f"VMAS transport (4 agents, torch CPU, {__import__('torch').get_num_threads()} "
          "threads) beside orchard_v0 vector_env (3 robots, default preset, fast path"
          f"{', fast_parallel' if fast_parallel else ''}), same run")
    print("(orchard: with its random masked actions drawn in the loop, and its step calls "
          "alone as VMAS is timed)")
    print(f"{'B':>6} {'VMAS env-steps/s':>17} {'orchard env-steps/s':>20} {'ratio':>6} "
          f"{'orchard step alone':>19} {'ratio':>6}")
    for b in num_envs:
        vm = max(time_vmas("transport", b, 4, steps, seed) for _ in range(repeat))
        venv = orchard_v0.vector_env(b, "default", n_robots=3, fast_parallel=fast_parallel)
        orc, alone = _best([time_vector(venv, steps, seed) for _ in range(repeat)])
        venv.close()
        print(f"{b:>6} {vm:>17,.0f} {orc:>20,.0f} {orc / vm:>6.2f} {alone:>19,.0f} "
              f"{alone / vm:>6.2f}")


def mappo_rows(num_envs: list[int], preset: str, steps: int, seed: int, repeat: int,
               algos: tuple[str, ...] = ("mappo", "ippo")) -> None:
    """MAPPO / IPPO training throughput beside the raw vector env, in the same run:
    random masked actions on ``vector_env`` (every robot acts every step), the
    event-driven collector with the numpy actor (no learning), and whole training
    iterations (collection plus PPO updates, no validation). Needs the train extra."""
    import tempfile

    from alliance_marl.envs import orchard_v0
    from alliance_marl.train.events import RobotEvents, team_layout
    from alliance_marl.train.mappo import (
        EventCollector,
        MappoConfig,
        _torch_modules,
        actor_arrays,
        train_mappo,
    )
    from alliance_marl.train.set_nets import SetActorNumpy

    print(f"orchard_v0 preset={preset}, {steps} env-steps per row, best of {repeat}; "
          "ratio = against the raw vector env (random masked actions) in the same run")
    print(f"{'B':>5} {'what':>26} {'env-steps/s':>12} {'ratio':>6}")
    for b in num_envs:
        venv = orchard_v0.vector_env(b, preset)
        raw = max(time_vector(venv, steps, seed)[0] for _ in range(repeat))
        print(f"{b:>5} {'vector env, random':>26} {raw:>12,.0f} {1.0:>6.2f}")
        layout = team_layout(venv.envs[0])
        cfg = MappoConfig(num_envs=b, preset=preset)
        rows = max(1, steps // b)

        def collect(venv=venv, layout=layout, b=b, cfg=cfg, rows=rows) -> float:
            team = RobotEvents(layout, b)
            col = EventCollector(venv, team, gamma=cfg.gamma, centralised=True,
                                 rng=np.random.default_rng(seed))
            net = _torch_modules(cfg, layout, col.state_dim)[0]
            actor = SetActorNumpy(actor_arrays(net))
            col.start(seed)
            t0 = time.perf_counter()
            col.collect(rows, actor)
            return col.env_steps / (time.perf_counter() - t0)

        ev = max(collect() for _ in range(repeat))
        print(f"{b:>5} {'event collector (mappo)':>26} {ev:>12,.0f} {ev / raw:>6.2f}")
        venv.close()
        for algo in algos:
            best = 0.0
            for _ in range(repeat):
                with tempfile.TemporaryDirectory() as d:
                    r = train_mappo(MappoConfig(algo=algo, preset=preset, num_envs=b,
                                                rollout_steps=min(1024, rows),
                                                total_env_steps=steps, eval_seeds=0,
                                                seed=seed), d + "/m", log=None)
                best = max(best, r["env_steps_per_s"])
            print(f"{b:>5} {algo + ' training':>26} {best:>12,.0f} {best / raw:>6.2f}")


def main(argv: list[str] | None = None) -> int:
    from alliance_marl.envs import orchard_v0

    p = argparse.ArgumentParser(prog="alliance-marl bench", description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, nargs="+", default=[3, 10, 30])
    p.add_argument("--modes", nargs="+", default=["task", "velocity"],
                   choices=["task", "velocity"])
    p.add_argument("--preset", default="default")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=3,
                   help="runs per row; the fastest is printed (the machine's noise only "
                        "ever slows a run down)")
    p.add_argument("--kernels", choices=["auto", "numba", "python"], default="auto",
                   help="the envs' kernels option and, with --alliance, the ALLIANCE "
                        "controllers' (python: uncompiled kernels and the controllers' "
                        "Python code)")
    p.add_argument("--alliance", action="store_true",
                   help="instead: real-time factor and policy cost with ALLIANCE in the loop")
    p.add_argument("--policies", nargs="+", default=["alliance"],
                   help="with --alliance: the registered ALLIANCE variants to time, one row "
                        "each in the same run (e.g. alliance alliance-eta es-params)")
    p.add_argument("--vector", action="store_true",
                   help="instead: vector_env env-steps/s at each --num-envs beside the "
                        "single env (with --alliance: batched policies beside single ones)")
    p.add_argument("--num-envs", type=int, nargs="+", default=[1, 16, 256],
                   help="with --vector: batch sizes B")
    p.add_argument("--vmas", action="store_true",
                   help="with --vector: also VMAS transport (4 agents) at each --num-envs "
                        "beside the orchard's fast path, over numba's threads with "
                        "--fast-parallel (needs pip install vmas)")
    p.add_argument("--mappo", action="store_true",
                   help="instead: MAPPO / IPPO training env-steps/s (collection plus "
                        "updates) beside the raw vector env, at each --num-envs "
                        "(needs the train extra)")
    p.add_argument("--fast-parallel", action="store_true",
                   help="with --vector: the fast path over numba's threads (prange)")
    p.add_argument("--env", choices=["orchard", "timed"], default="orchard",
                   help="with --vector: orchard_v0 or timed_tasks_v0 (whose --preset "
                        "default is thesis-1)")
    p.add_argument("--per-world", action="store_true",
                   help="with --vector: also each B with the fast path off, same run")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override of the envs timed, repeatable (e.g. --set "
                   "loss_prob=0.3); with --alliance alone, of both envs' rows (an env "
                   "without the field prints n/a); not used by --vmas and --mappo")
    args = p.parse_args(argv)
    from alliance_marl.cli_args import parse_set

    overrides = parse_set(args.set)
    if "n_robots" in overrides:  # it would override every row's --robots
        p.error("--set n_robots: give the robot counts with --robots")
    if overrides:  # a bad key or value is a usage error naming the field
        from alliance_marl.envs import orchard_v0, timed_tasks_v0

        timed = args.vector and args.env == "timed"
        mod = timed_tasks_v0 if timed else orchard_v0
        why = _config_error(mod, "thesis-1" if timed else args.preset, overrides)
        if why and args.alliance and not args.vector:  # the table's timed rows count too
            if _config_error(timed_tasks_v0, "thesis-2", overrides) is None:
                why = None
        if why:
            p.error(f"--set: {why}")
    if args.repeat < 1:
        p.error(f"--repeat {args.repeat}: expected >= 1")
    if any(b < 1 for b in args.num_envs):
        p.error(f"--num-envs {args.num_envs}: expected counts >= 1")
    if args.mappo:
        mappo_rows(args.num_envs, args.preset, args.steps, args.seed, args.repeat)
        return 0
    if args.vector:
        preset = ("thesis-1" if args.env == "timed" and args.preset == "default"
                  else args.preset)
        vector_table(args.robots, args.num_envs, preset, args.steps, args.seed,
                     args.repeat, args.alliance, tuple(args.policies), args.fast_parallel,
                     args.env, args.per_world, overrides)
        if args.vmas:
            vmas_rows(args.num_envs, args.steps, args.seed, args.repeat, args.fast_parallel)
        return 0
    if args.alliance:
        alliance_table(args.robots, args.steps, args.seed, args.repeat, args.kernels,
                       tuple(args.policies), overrides)
        return 0
    print(f"orchard_v0 preset={args.preset}, random masked actions, {args.steps} steps, "
          f"best of {args.repeat}, kernels: {_kernels_in_use(args.kernels)}"
          + (f", overrides {overrides}" if overrides else ""))
    print(f"{'robots':>6} {'mode':>8} {'env-steps/s':>12} {'agent-steps/s':>14} "
          f"{'real-time x':>12} {'env.step alone':>15} {'trivial env-steps/s':>20}")
    for n in args.robots:
        for mode in args.modes:
            env = orchard_v0.parallel_env(args.preset, **{
                "n_robots": n, "action_mode": mode, "kernels": args.kernels, **overrides})
            keys = list(env.observation_space(env.possible_agents[0]).spaces)
            runs = [time_env(env, args.steps, args.seed) for _ in range(args.repeat)]
            sps, rtf, env_only = max(runs)
            triv = max(time_trivial(n, keys, args.steps) for _ in range(args.repeat))
            print(f"{n:>6} {mode:>8} {sps:>12,.0f} {sps * n:>14,.0f} {rtf:>12,.0f} "
                  f"{env_only:>15,.0f} {triv:>20,.0f}")
            env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
