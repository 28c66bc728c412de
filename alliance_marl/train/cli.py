"""``alliance-marl train ...`` subcommands (hooked into :mod:`alliance_marl.cli` with
:func:`add_train_parser`).

::

    alliance-marl train params --algo ppo|sac --timesteps N --env NAME --seed S [S ...]
                               [--scope robot|team] [--out PATH] [--preset P]
                               [--set key=value ...] [--decision-period SEC]
                               [--params phi delta_slow delta_fast psi] [--max-factor F]
                               [--base key=value ...] [--eval-seeds N]
                               [--workers W] [--backend local|ray [--address A]]
    alliance-marl train params-v2 --timesteps N [--reset-while-active] [--n-envs K]
                                  [--val-every N] [--val-seeds N] [--out PATH] ...
    alliance-marl train marl --timesteps N --env NAME --seed S [S ...] [--out PATH]
                             [--action-repeat K] ...
    alliance-marl train mappo|ippo [--steps N] [--num-envs B] [--rollout-steps T]
                                   [--seed S [S ...]] [--out PATH] [--preset P]
                                   [--set key=value ...] [--workers W]
                                   [--backend local|ray [--address A]] ...
    alliance-marl train tune --trials N [--tune-seeds 0 1 2] [--out best.json] ...
    alliance-marl train l-alliance-curve [--preset P] [--estimator class|regression]
                                         [--missions 0 1 2 3 5 8] [--out curve.csv]
    alliance-marl train migrate PATH [PATH ...]
    alliance-marl train info PATH

Several seeds are separate training runs, distributed with
:func:`alliance_marl.eval.sweep.run_jobs` (``--backend ray`` spreads them over a Ray
cluster); with several seeds ``--out`` is a directory. Training needs the ``train``
extra.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

from alliance_marl.cli_args import add_no_batch

__all__ = ["add_train_parser", "run_train_job"]


def _parse_set(items: list[str] | None) -> dict[str, Any]:
    from alliance_marl.cli_args import parse_set

    return parse_set(items or [])


def _common(p: argparse.ArgumentParser, timesteps: int) -> None:
    p.add_argument("--timesteps", type=int, default=timesteps,
                   help=f"learner samples (default {timesteps})")
    p.add_argument("--env", default="orchard_v0", help="orchard_v0 or timed_tasks_v0")
    p.add_argument("--preset", default=None, help="env preset (default: the env's default)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="env config override, repeatable (e.g. --set loss_prob=0.3)")
    p.add_argument("--seed", type=int, nargs="+", default=[0],
                   help="training seed(s) (< 10000); several = several runs")
    p.add_argument("--out", default=None,
                   help="checkpoint path (one seed) or directory (several seeds)")
    p.add_argument("--n-envs", type=int, default=1, help="env copies per run")
    p.add_argument("--vec-mode", choices=["dummy", "subproc"], default="dummy",
                   help="env copies in this process or in subprocesses")
    p.add_argument("--eval-seeds", type=int, default=5,
                   help="held-out evaluation seeds (10000, 10001, ...); 0 = none")
    p.add_argument("--workers", type=int, default=1, help="parallel runs (local backend)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``train`` (with ``params``, ``marl``, ``tune``, ``info``) to ``subparsers``
    of the main parser; each leaf sets ``func``."""
    t = subparsers.add_parser("train", help="train RL parameter policies or MARL, tune "
                              "constant parameters (needs the train extra)")
    ts = t.add_subparsers(dest="train_command", required=True)

    p = ts.add_parser("params", help="train a parameter policy for ALLIANCE (PPO or SAC)")
    p.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    p.add_argument("--scope", choices=["robot", "team"], default="robot",
                   help="robot: per-robot shared policy (decentralised); team: one "
                   "setting from team summaries (centralised)")
    p.add_argument("--decision-period", type=float, default=5.0, help="[s] of sim time")
    p.add_argument("--params", nargs="+", default=None,
                   help="controlled parameters (default phi delta_slow delta_fast psi; "
                   "also lam, return_fast)")
    p.add_argument("--max-factor", type=float, default=4.0,
                   help="multipliers range over [1/F, F]")
    p.add_argument("--base", action="append", metavar="KEY=VALUE",
                   help="base ALLIANCE parameter, repeatable (e.g. --base phi=300)")
    p.add_argument("--reward", action="append", metavar="TERM=WEIGHT",
                   help="reward weight, repeatable: wait (per task-second, default "
                   "-1/60), completed, latency, collision")
    _common(p, 3000)
    p.set_defaults(func=cmd_params)

    v = ts.add_parser("params-v2", help="train rl-params version 2: per-task ALLIANCE "
                      "parameters decided on events, with a shared per-task network (PPO)")
    v.add_argument("--timesteps", type=int, default=3000, help="learner samples")
    v.add_argument("--env", default="orchard_v0")
    v.add_argument("--preset", default=None)
    v.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="env config override, repeatable")
    v.add_argument("--seed", type=int, default=0, help="training seed (< 10000)")
    v.add_argument("--reset-while-active", action="store_true",
                   help="ALLIANCE's literal reading: a teammate's first message also "
                   "resets the active set (default: only the others, as alliance-eta)")
    v.add_argument("--max-factor", type=float, default=4.0,
                   help="per-task multipliers range over [1/F, F]")
    v.add_argument("--max-hold", type=float, default=30.0,
                   help="[s] a robot decides at least this often")
    v.add_argument("--n-envs", type=int, default=2, help="env copies")
    v.add_argument("--vec-mode", choices=["dummy", "subproc"], default="dummy")
    v.add_argument("--n-steps", type=int, default=1024,
                   help="PPO rollout length per vector slot")
    v.add_argument("--batch-size", type=int, default=512,
                   help="PPO minibatch (or the largest divisor of the rollout below it)")
    v.add_argument("--n-epochs", type=int, default=5)
    v.add_argument("--lr", type=float, default=1e-4, help="learning rate")
    v.add_argument("--gamma", type=float, default=0.95, help="discount per decision step")
    v.add_argument("--gae-lambda", type=float, default=0.9)
    v.add_argument("--target-kl", type=float, default=0.02,
                   help="stop an update's epochs early beyond this KL (0: never)")
    v.add_argument("--log-std-init", type=float, default=-1.5,
                   help="initial log std of the per-row Gaussian (exponent units)")
    v.add_argument("--val-every", type=int, default=20_000,
                   help="validate every N learner samples")
    v.add_argument("--val-seeds", type=int, default=4, help="validation seeds (from 5000)")
    v.add_argument("--eval-seeds", type=int, default=5,
                   help="held-out evaluation seeds (10000, ...); 0 = none")
    v.add_argument("--out", default="rl-params-v2.npz")
    v.add_argument("--curve", default=None, help="learning-curve CSV (default: beside --out)")
    v.add_argument("--json", action="store_true")
    v.add_argument("--quiet", action="store_true")
    v.set_defaults(func=cmd_params_v2)

    m = ts.add_parser("marl", help="train end-to-end shared-parameter MaskablePPO")
    m.add_argument("--action-repeat", type=int, default=5,
                   help="env steps each chosen target is held")
    m.add_argument("--no-commit", action="store_true",
                   help="re-decide every action-repeat steps instead of keeping a chosen "
                   "task or base until it is done")
    _common(m, 20000)
    m.set_defaults(func=cmd_marl)

    for algo, what in (("mappo", "centralised critic on state()"),
                       ("ippo", "local critic on the robot's own features")):
        a = ts.add_parser(algo, help=f"train {algo.upper()} ({what}) on events over the "
                          "batched orchard (TorchRL's PPO loss)")
        _mappo_args(a)
        a.set_defaults(func=cmd_mappo, algo=algo)

    u = ts.add_parser("tune", help="Optuna over constant ALLIANCE parameters")
    u.add_argument("--trials", type=int, default=20)
    u.add_argument("--tune-seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="training seeds scored per trial (< 10000)")
    u.add_argument("--env", default="orchard_v0")
    u.add_argument("--preset", default=None)
    u.add_argument("--set", action="append", metavar="KEY=VALUE")
    u.add_argument("--params", nargs="+", default=None)
    u.add_argument("--max-factor", type=float, default=4.0)
    u.add_argument("--base", action="append", metavar="KEY=VALUE")
    u.add_argument("--objective", default="T_task_mean")
    u.add_argument("--seed", type=int, default=0, help="sampler seed")
    u.add_argument("--out", default="tuned-constants.json")
    u.add_argument("--workers", type=int, default=1)
    u.add_argument("--backend", choices=["local", "ray"], default="local")
    u.add_argument("--quiet", action="store_true")
    add_no_batch(u)
    u.set_defaults(func=cmd_tune)

    e = ts.add_parser("es", help="CMA-ES over the task parameter function of ALLIANCE "
                      "(es-params)")
    e.add_argument("--generations", type=int, default=20)
    e.add_argument("--popsize", type=int, default=8)
    e.add_argument("--seeds-per-candidate", type=int, default=8,
                   help="training seeds per candidate, cycling through the conditions")
    e.add_argument("--val-seeds", type=int, default=8, help="validation seeds (from 5000)")
    e.add_argument("--val-every", type=int, default=2, help="validate every N generations")
    e.add_argument("--env", default="orchard_v0")
    e.add_argument("--preset", default=None)
    e.add_argument("--sigma0", type=float, default=1.0)
    e.add_argument("--seed", type=int, default=0, help="CMA-ES seed")
    e.add_argument("--workers", type=int, default=1)
    e.add_argument("--backend", choices=["local", "ray"], default="local")
    e.add_argument("--address", default=None, help="Ray cluster address")
    e.add_argument("--out", default="es-params.json")
    e.add_argument("--curve", default=None, help="learning-curve CSV (default: beside --out)")
    e.add_argument("--quiet", action="store_true")
    add_no_batch(e)
    e.set_defaults(func=cmd_es)

    c = ts.add_parser("l-alliance-curve", help="L-ALLIANCE's learning curve: validation "
                      "mu(T_task) against learning missions (no torch needed)")
    c.add_argument("--preset", default="hetero-speed-capacity", help="orchard preset")
    c.add_argument("--set", action="append", metavar="KEY=VALUE")
    c.add_argument("--estimator", choices=["class", "regression"], default="class")
    c.add_argument("--no-categories", action="store_true",
                   help="streaming ordering (every task shortest first)")
    c.add_argument("--missions", type=int, nargs="+", default=[0, 1, 2, 3, 5, 8])
    c.add_argument("--val-seeds", type=int, default=4, help="validation seeds (from 5000)")
    c.add_argument("--learn-seed", type=int, default=1000)
    c.add_argument("--out", default="l-alliance-curve.csv")
    c.add_argument("--quiet", action="store_true")
    add_no_batch(c)
    c.set_defaults(func=cmd_l_alliance_curve)

    g = ts.add_parser("migrate", help="rewrite a format-1 checkpoint as format 2 (adds the "
                      "metadata checksum; only for files you trust)")
    g.add_argument("paths", nargs="+")
    g.set_defaults(func=cmd_migrate)

    i = ts.add_parser("info", help="print a checkpoint's metadata")
    i.add_argument("path")
    i.add_argument("--full", action="store_true", help="all metadata as JSON")
    i.set_defaults(func=cmd_info)
    return t


def _mappo_args(a: argparse.ArgumentParser) -> None:
    from alliance_marl.train.mappo import MappoConfig

    d = MappoConfig()
    a.add_argument("--steps", type=int, default=d.total_env_steps,
                   help=f"env steps of the run (default {d.total_env_steps:,})")
    a.add_argument("--preset", default=d.preset, help="orchard preset")
    a.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="env config override, repeatable")
    a.add_argument("--seed", type=int, nargs="+", default=[0],
                   help="training seed(s); several = several runs")
    a.add_argument("--out", default=None, help="checkpoint path without .npz (one seed) "
                   "or directory (several seeds); default ./<algo>-orchard")
    for name, typ, help_ in (
            ("num_envs", int, "orchards stepped together"),
            ("rollout_steps", int, "env steps per orchard per iteration"),
            ("epochs", int, "PPO epochs per iteration"),
            ("minibatch", int, "decisions per gradient step"),
            ("lr", float, "Adam learning rate"),
            ("lr_schedule", str, "constant or linear (to 0 at --steps)"),
            ("select", str, "best (lowest validation mu(T_task)) or last"),
            ("gamma", float, "discount per second of sim time"),
            ("lmbda", float, "GAE lambda (per decision)"),
            ("clip", float, "PPO clip range"),
            ("entropy_coef", float, "entropy bonus"),
            ("hidden", int, "width of the set network"),
            ("critic_hidden", int, "width of the MAPPO critic's MLP"),
            ("tau", float, "how long a heard claim counts [s]"),
            ("idle_period", float, "re-decision period of a robot holding nothing [s]"),
            ("mission_cost", float, "training reward per second until the mission ends "
             "(subtracted)"),
            ("eval_every", int, "iterations between validations"),
            ("eval_seeds", int, "validation seeds (5000, 5001, ...); 0 = none"),
            ("torch_threads", int, "torch threads per run")):
        a.add_argument("--" + name.replace("_", "-"), dest=name, type=typ,
                       default=getattr(d, name), help=f"{help_} (default {getattr(d, name)})")
    a.add_argument("--workers", type=int, default=1, help="parallel runs (local backend)")
    a.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="run the seeds as Ray tasks with --backend ray")
    a.add_argument("--address", default=None, help="Ray cluster address (--backend ray)")
    a.add_argument("--json", action="store_true", help="print the results as JSON")
    a.add_argument("--quiet", action="store_true", help="no progress lines")


def cmd_mappo(args: argparse.Namespace) -> int:
    from alliance_marl.train.mappo import MappoConfig

    fields = ("num_envs", "rollout_steps", "epochs", "minibatch", "lr", "lr_schedule",
              "select", "gamma", "lmbda",
              "clip", "entropy_coef", "hidden", "critic_hidden", "tau", "idle_period",
              "mission_cost",
              "eval_every", "eval_seeds", "torch_threads")
    seeds = list(args.seed)
    jobs = []
    for s in seeds:
        cfg = {"algo": args.algo, "preset": args.preset, "overrides": _parse_set(args.set),
               "total_env_steps": args.steps, "seed": s,
               **{k: getattr(args, k) for k in fields}}
        MappoConfig(**cfg)  # refuse bad settings before any run starts
        if len(seeds) == 1:
            out = args.out or f"{args.algo}-orchard"
        else:
            out = os.path.join(args.out or ".", f"{args.algo}-orchard-s{s}")
        if out.endswith(".npz"):
            out = out[:-4]
        jobs.append({"kind": "mappo", "config": cfg, "out": out, "progress": not args.quiet})
    return _run(jobs, args, show=_mappo_line)


def _mappo_line(r: dict[str, Any]) -> None:
    print(f"checkpoint {r['checkpoint']}: {r['env_steps']:,} env steps, "
          f"{r['samples']:,} decisions, {r['wall_s']:.0f} s wall "
          f"({r['env_steps_per_s']:,.0f} env steps/s); validation mu(T_task) "
          f"{r.get('val_T_task_mean', float('nan')):.1f} s, F_ratio "
          f"{r.get('val_F_ratio', float('nan')):.1f} %; curve {r['curve_csv']}")


# --------------------------------------------------------------------------- jobs


def run_train_job(job: dict[str, Any]) -> dict[str, Any]:
    """One training run (a job dict from the CLI) → its result dict. Top-level so the
    sweep runner can ship it to worker processes or Ray."""
    from alliance_marl.train.train import train_marl, train_params

    kind = job.pop("kind")
    if kind == "mappo":
        from alliance_marl.train.mappo import MappoConfig, train_mappo

        return train_mappo(MappoConfig(**job["config"]), job["out"],
                           log=print if job.get("progress", True) else None)
    if kind == "params":
        return train_params(**job)
    if kind == "marl":
        return train_marl(**job)
    raise ValueError(f"unknown training job kind {kind!r}")


def _outs(out: str | None, seeds: list[int], prefix: str) -> list[str | None]:
    if len(seeds) == 1:
        return [out]
    d = out or "."
    return [os.path.join(d, f"{prefix}-s{s}.npz") for s in seeds]


def _run(jobs: list[dict[str, Any]], args: argparse.Namespace, show: Any = None) -> int:
    """Run the training jobs (local pool or Ray); print one summary per run
    (``show(result)``, else the SB3 trainers' lines) or, with ``--json``, JSON."""
    from alliance_marl.eval.sweep import run_jobs

    results = run_jobs(jobs, workers=args.workers, backend=args.backend,
                       address=args.address, desc="training runs", fn=run_train_job)
    if args.json:
        print(json.dumps(results, default=str))
        return 0
    for r in results:
        if show is not None:
            show(r)
            continue
        tr = r["training"]
        print(f"checkpoint {r['checkpoint']}: {tr['learner_samples']} samples, "
              f"{tr['env_steps']} env steps ({tr['sim_time_s']:.0f} s simulated), "
              f"{tr['episodes']} episodes, {tr['wall_time_s']:.1f} s wall")
        ev = r.get("evaluation") or {}
        for label, res in ev.get("policies", {}).items():
            tt, fr = res["T_task_mean"], res["F_ratio"]
            hw = 0.0 if math.isnan(tt["ci95"]) else tt["ci95"]
            print(f"  {label:<10} mu(T_task) {tt['mean']:8.2f} ± {hw:5.2f} s   "
                  f"F_ratio {fr['mean']:6.1f} %   ({tt['n']} held-out seeds)")
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    from alliance_marl.train.param_actions import DEFAULT_NAMES

    seeds = list(args.seed)
    jobs = []
    for s, out in zip(seeds, _outs(args.out, seeds, f"rl-params-{args.env}"), strict=True):
        jobs.append({"kind": "params", "algo": args.algo, "timesteps": args.timesteps,
                     "env": args.env, "preset": args.preset,
                     "overrides": _parse_set(args.set), "scope": args.scope, "seed": s,
                     "decision_period": args.decision_period,
                     "params": tuple(args.params or DEFAULT_NAMES),
                     "max_factor": args.max_factor, "base_params": _parse_set(args.base),
                     "reward": _parse_set(args.reward) or None,
                     "n_envs": args.n_envs, "vec_mode": args.vec_mode,
                     "eval_seeds": args.eval_seeds, "out": out,
                     "progress": not args.quiet})
    return _run(jobs, args)


def cmd_params_v2(args: argparse.Namespace) -> int:
    from alliance_marl.train.train import train_task_params

    cmd = " ".join(["alliance-marl train params-v2", f"--timesteps {args.timesteps}",
                    f"--env {args.env}", *([f"--preset {args.preset}"] if args.preset else []),
                    *[f"--set {x}" for x in (args.set or [])], f"--seed {args.seed}",
                    *(["--reset-while-active"] if args.reset_while_active else []),
                    f"--max-factor {args.max_factor}", f"--max-hold {args.max_hold}",
                    f"--n-envs {args.n_envs}", f"--n-steps {args.n_steps}",
                    f"--batch-size {args.batch_size}", f"--n-epochs {args.n_epochs}",
                    f"--lr {args.lr}", f"--gamma {args.gamma}",
                    f"--gae-lambda {args.gae_lambda}", f"--target-kl {args.target_kl}",
                    f"--log-std-init {args.log_std_init}",
                    f"--val-every {args.val_every}",
                    f"--val-seeds {args.val_seeds}", f"--eval-seeds {args.eval_seeds}",
                    f"--out {args.out}"])
    r = train_task_params(args.timesteps, args.env, args.preset, _parse_set(args.set),
                          args.seed, reset_while_active=args.reset_while_active,
                          max_factor=args.max_factor, max_hold=args.max_hold,
                          n_envs=args.n_envs, vec_mode=args.vec_mode,
                          log_std_init=args.log_std_init,
                          algo_kwargs={"n_steps": args.n_steps, "batch_size": args.batch_size,
                                       "n_epochs": args.n_epochs, "learning_rate": args.lr,
                                       "gamma": args.gamma, "gae_lambda": args.gae_lambda,
                                       "target_kl": args.target_kl or None},
                          val_every=args.val_every, val_seeds=args.val_seeds,
                          eval_seeds=args.eval_seeds, out=args.out, curve=args.curve,
                          command=cmd, progress=not args.quiet)
    if args.json:
        print(json.dumps(r, default=str))
        return 0
    tr = r["training"]
    first, last = tr["curve"][0], tr["curve"][-1]
    print(f"checkpoint {r['checkpoint']}: {tr['learner_samples']} samples, {tr['env_steps']} "
          f"env steps, {tr['episodes']} episodes, {tr['wall_time_s']:.0f} s; validation "
          f"mu(T_task) {first['val_T_task_mean']:.2f} s at the start, "
          f"{last['val_T_task_mean']:.2f} s at the end; curve {r['curve']}")
    for label, res in (r.get("evaluation") or {}).get("policies", {}).items():
        tt, fr = res["T_task_mean"], res["F_ratio"]
        hw = 0.0 if math.isnan(tt["ci95"]) else tt["ci95"]
        print(f"  {label:<12} mu(T_task) {tt['mean']:8.2f} ± {hw:5.2f} s   "
              f"F_ratio {fr['mean']:6.1f} %   ({tt['n']} held-out seeds)")
    return 0


def cmd_marl(args: argparse.Namespace) -> int:
    seeds = list(args.seed)
    jobs = []
    for s, out in zip(seeds, _outs(args.out, seeds, f"marl-{args.env}"), strict=True):
        jobs.append({"kind": "marl", "timesteps": args.timesteps, "env": args.env,
                     "preset": args.preset, "overrides": _parse_set(args.set), "seed": s,
                     "action_repeat": args.action_repeat, "commit": not args.no_commit,
                     "n_envs": args.n_envs,
                     "vec_mode": args.vec_mode, "eval_seeds": args.eval_seeds, "out": out,
                     "progress": not args.quiet})
    return _run(jobs, args)


def cmd_tune(args: argparse.Namespace) -> int:
    from alliance_marl.train.param_actions import DEFAULT_NAMES
    from alliance_marl.train.static_tuning import tune_constants

    res = tune_constants(args.env, args.preset, _parse_set(args.set), n_trials=args.trials,
                         seeds=args.tune_seeds, params=tuple(args.params or DEFAULT_NAMES),
                         max_factor=args.max_factor, base_params=_parse_set(args.base),
                         objective=args.objective, seed=args.seed, out=args.out,
                         workers=args.workers, backend=args.backend,
                         progress=not args.quiet, batch=not args.no_batch)
    print(f"wrote {args.out}: best {args.objective} {res['value']:.3f} "
          f"(hand-set {res['hand_set_value']:.3f}) with "
          + ", ".join(f"{k}={v:.4g}" for k, v in res["params"].items()))
    return 0


def cmd_es(args: argparse.Namespace) -> int:
    from alliance_marl.train.es_params import train_es

    cmd = (f"alliance-marl train es --generations {args.generations} --popsize {args.popsize} "
           f"--seeds-per-candidate {args.seeds_per_candidate} --val-seeds {args.val_seeds} "
           f"--val-every {args.val_every} --env {args.env}"
           + (f" --preset {args.preset}" if args.preset else "")
           + f" --sigma0 {args.sigma0} --seed {args.seed} --workers {args.workers} "
           f"--out {args.out}")
    art = train_es(generations=args.generations, popsize=args.popsize,
                   seeds_per_candidate=args.seeds_per_candidate, val_seeds=args.val_seeds,
                   val_every=args.val_every, env=args.env, preset=args.preset,
                   sigma0=args.sigma0, seed=args.seed, workers=args.workers,
                   backend=args.backend, address=args.address, out=args.out,
                   curve=args.curve, command=cmd.strip(), progress=not args.quiet,
                   batch=not args.no_batch)
    tr = art["training"]
    first, last = tr["curve"][0], tr["curve"][-1]
    print(f"wrote {args.out}: {tr['episodes']} episodes, {tr['env_steps']} env steps, "
          f"{tr['wall_time_s']:.0f} s; validation mu(T_task) {first['val_T_task_mean']:.2f} "
          f"s at the start, {last['val_T_task_mean']:.2f} s at the end")
    return 0


def cmd_l_alliance_curve(args: argparse.Namespace) -> int:
    from alliance_marl.train.l_alliance_curve import l_alliance_curve

    kw: dict[str, Any] = {"estimator": args.estimator}
    if args.no_categories:
        kw["categories"] = False
    rows = l_alliance_curve(args.preset, args.missions, args.val_seeds, args.learn_seed,
                            _parse_set(args.set), args.out, not args.quiet,
                            batch=not args.no_batch, **kw)
    print(f"wrote {args.out}: " + ", ".join(
        f"{r['missions']} missions {r['val_T_task_mean']:.2f} s" for r in rows)
        + f" (alliance {rows[0]['alliance_T_task_mean']:.2f} s on the same seeds)")
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    from alliance_marl.train.checkpoint import CheckpointError, migrate

    rc = 0
    for p in args.paths:
        try:
            migrate(p)
            print(f"{p}: format 2")
        except (CheckpointError, FileNotFoundError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            rc = 2
    return rc


def cmd_info(args: argparse.Namespace) -> int:
    from alliance_marl.train.checkpoint import CheckpointError, load_checkpoint

    try:
        ck = load_checkpoint(args.path)
    except (CheckpointError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(ck.meta if args.full else ck.summary(), indent=1, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (``python -m alliance_marl.train.cli params ...``)."""
    parser = argparse.ArgumentParser(prog="alliance-marl")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    args = parser.parse_args(["train", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
