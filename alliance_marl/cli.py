"""Command line: ``alliance-marl run | experiment | compare | train | bench``.

``alliance-marl run --env orchard_v0 --preset NAME --policy NAME --seed S
[--set key=value ...] [--json] [--record out.gif]`` runs one episode and prints its
metrics. ``alliance-marl experiment NAME|thesis|orchard|all --seeds N --out DIR
[--workers W] [--backend local|ray [--address A]]`` runs experiments and writes a
results folder (see :mod:`alliance_marl.eval.report`). ``alliance-marl compare --seeds N
--out DIR [--policies ...] [--conditions ...] [--preset P]`` runs the ``compare``
experiment (every policy, shipped checkpoints, held-out seeds from 10 000, no faults /
30 % loss / one robot failing) and writes the same folder. ``alliance-marl train
params|marl|tune|info`` trains learned policies (see :mod:`alliance_marl.train.cli`;
needs the ``train`` extra). ``alliance-marl bench`` prints
the speed table (see :mod:`alliance_marl.bench`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from alliance_marl.cli_args import add_no_batch, parse_set  # parse_set: also the old path


def workers_arg(text: str) -> int | None:
    """argparse type of ``--workers``: an integer >= 1, or ``auto`` (one per CPU)."""
    if text.strip().lower() == "auto":
        return None
    try:
        return positive_int(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1 or 'auto'"
                                         ) from None


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1")
    return n


def _jsonable(m: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in m.items()}


def cmd_run(args: argparse.Namespace) -> int:
    from alliance_marl.eval.runner import run_episode

    overrides = parse_set(args.set or [])
    _check_record(args.record)
    row = run_episode(args.policy, env_id=args.env, preset=args.preset, seed=args.seed,
                      overrides=overrides, record=args.record)
    if args.json:
        print(json.dumps(_jsonable(row)))
    else:
        width = max(len(k) for k in row)
        for k, v in row.items():
            print(f"{k:<{width}}  {v:.3f}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    """Print an env's resolved config as YAML, or (``--keys``) the override keys."""
    from alliance_marl.envs import config as C
    from alliance_marl.envs.factory import DEFAULT_PRESETS, env_module

    mod = env_module(args.env)
    cfg = mod.make_config(args.preset or DEFAULT_PRESETS[args.env],
                          **parse_set(args.set or []))
    if args.keys:
        top = {f.name for f in C.fields(cfg)}
        nested = C._section_fields(cfg)
        print("\n".join(sorted(top | set(nested))))
    else:
        print(C.to_yaml(cfg), end="")
    return 0


def _run_and_report(names: list[Any], args: argparse.Namespace) -> int:
    from alliance_marl.eval.report import JOURNAL, OutputExists, run_experiments
    from alliance_marl.eval.sweep import Interrupted, JobsFailed

    journal = f"{args.out}/{JOURNAL}"
    try:
        res = run_experiments(names, seeds=args.seeds, out=args.out, workers=args.workers,
                              backend=args.backend, address=args.address,
                              policies=args.policies, make_plots=not args.no_plots,
                              latex=args.latex, resume=args.resume,
                              overwrite=args.overwrite, batch=not args.no_batch)
    except (OutputExists, ConnectionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        n = sum(r is not None for r in exc.rows)
        print(f"\ninterrupted ({exc}): {n} of {len(exc.rows)} episodes are kept in "
              f"{journal}; run the same command with --resume to finish", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished episodes are kept in {journal}; run the same "
              "command with --resume to finish", file=sys.stderr)
        return 130
    except JobsFailed as exc:
        n = sum(r is not None for r in exc.rows)
        print(f"error: {exc}\n{n} finished episodes are kept in {journal}; failed jobs "
              f"(index: reason):", file=sys.stderr)
        for i, why in exc.failures.items():
            print(f"  {i}: {why.strip().splitlines()[-1] if why.strip() else why}",
                  file=sys.stderr)
        return 1
    extra = f", {res['resumed']} from the journal" if res.get("resumed") else ""
    print(f"wrote {args.out}/results.csv and {args.out}/tables.md "
          f"({len(res['rows'])} episodes{extra}, {res['wall_time']:.1f} s)")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    return _run_and_report(args.names, args)


def cmd_compare(args: argparse.Namespace) -> int:
    import dataclasses

    from alliance_marl.eval.experiments import EXPERIMENTS

    exp = EXPERIMENTS["compare"]
    changes: dict[str, Any] = {}
    if args.conditions:
        known = {c.name: c for c in exp.conditions}
        bad = [c for c in args.conditions if c not in known]
        if bad:
            from alliance_marl.envs.config import UnknownName, did_you_mean

            raise UnknownName(f"--conditions: unknown condition {bad[0]!r}"
                              f"{did_you_mean(bad[0], known)}; available: {list(known)}")
        changes["conditions"] = tuple(known[c] for c in args.conditions)
    if args.preset:
        changes["preset"] = args.preset
    if changes:
        exp = dataclasses.replace(exp, **changes)
    return _run_and_report([exp], args)


def add_sweep_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=positive_int, default=None,
                   help="seeds per cell (default 10)")
    p.add_argument("--out", default="results", help="results folder")
    p.add_argument("--workers", type=workers_arg, default=None,
                   help="local worker processes: a count >= 1, or auto (the default: one "
                   "per CPU)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray)")
    p.add_argument("--latex", action="store_true", help="also write tables.tex")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true",
                   help="keep the episodes already in OUT/episodes.jsonl, run the rest")
    g.add_argument("--overwrite", action="store_true",
                   help="replace the results already in OUT")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    add_no_batch(p)


def _names_epilog() -> str:
    """The names the commands take, for ``--help``."""
    import textwrap

    from alliance_marl.envs.presets import ORCHARD_PRESETS
    from alliance_marl.envs.timed_config import TIMED_PRESETS
    from alliance_marl.eval.experiments import EXPERIMENTS, GROUPS
    from alliance_marl.policies.registry import list_policies

    def line(label: str, names: Any) -> str:
        return textwrap.fill(", ".join(names), width=88, initial_indent=f"  {label}: ",
                             subsequent_indent="    ", break_on_hyphens=False)

    return "\n".join(["names:", line("policies (--policy, --policies)", list_policies()),
                      line("orchard_v0 presets", sorted(ORCHARD_PRESETS)),
                      line("timed_tasks_v0 presets", sorted(TIMED_PRESETS)),
                      line("experiments", list(EXPERIMENTS)),
                      line("experiment groups", list(GROUPS))])


def _check_record(path: str | None) -> None:
    """Fail before the episode when its recording cannot be written."""
    if not path:
        return
    why = None
    try:
        import imageio.v2  # noqa: F401
    except ImportError:
        why = "--record needs imageio: pip install 'alliance_marl[render]'"
    if why is None and not path.endswith(".gif"):
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            why = (f"--record {path}: writing video needs the ffmpeg plugin (pip install "
                   "imageio-ffmpeg); or record a .gif")
    if why:
        print(f"error: {why}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="alliance-marl", description="ALLIANCE multi-robot task "
                                "allocation in a PettingZoo orchard.", epilog=_names_epilog(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run one episode and print its metrics")
    r.add_argument("--env", default="orchard_v0", help="orchard_v0 or timed_tasks_v0")
    r.add_argument("--preset", default=None, help="env preset (default: the env's default)")
    r.add_argument("--policy", default="greedy", help="policy name from the registry")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="config override, repeatable (e.g. --set loss_prob=0.3)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--record", default=None, metavar="PATH",
                   help="write a GIF/MP4 of the episode (needs the render extra)")
    r.set_defaults(func=cmd_run)
    e = sub.add_parser("experiment", help="run experiments and write tables and plots")
    e.add_argument("names", nargs="+", help="experiment names, 'thesis', 'orchard' or 'all'")
    e.add_argument("--policies", nargs="+", default=None,
                   help="override the experiments' policies (registry names)")
    add_sweep_args(e)
    e.set_defaults(func=cmd_experiment)
    c = sub.add_parser("compare", help="the main comparison: every policy under no faults, "
                       "30 %% loss and one robot failing, on held-out seeds")
    c.add_argument("--policies", nargs="+", default=None,
                   help="subset of the policies (default: all of the experiment's)")
    c.add_argument("--conditions", nargs="+", default=None,
                   help="subset of no-faults, loss-30, one-fails, slow-robot, central-fails")
    c.add_argument("--preset", default=None, help="orchard preset (default: default)")
    add_sweep_args(c)
    c.set_defaults(func=cmd_compare)
    g = sub.add_parser("config", help="print an env's resolved config (YAML) or its keys")
    g.add_argument("--env", default="orchard_v0", help="orchard_v0 or timed_tasks_v0")
    g.add_argument("--preset", default=None, help="env preset (default: the env's default)")
    g.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="config override, repeatable (e.g. --set loss_prob=0.3)")
    g.add_argument("--keys", action="store_true",
                   help="print the keys --set accepts, one per line")
    g.set_defaults(func=cmd_config)
    from alliance_marl.train.cli import add_train_parser

    add_train_parser(sub)
    b = sub.add_parser("bench", help="print env-steps/s (see alliance_marl.bench)",
                       add_help=False)
    b.set_defaults(func=None)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "bench":
        from alliance_marl.bench import main as bench_main

        return bench_main(argv[1:])
    debug = "--debug" in argv  # anywhere on the line: a traceback for bad input
    argv = [a for a in argv if a != "--debug"]
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except _user_errors() as exc:  # bad input: one line, not a traceback
        if debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _user_errors() -> tuple[type[BaseException], ...]:
    """The package's errors about its input (names, configs, files)."""
    from alliance_marl.envs.config import ConfigError, UnknownName
    from alliance_marl.policies.alliance.controller import ObservationError
    from alliance_marl.policies.l_alliance.persistence import StatsFormatError
    from alliance_marl.train.checkpoint import CheckpointError

    return (UnknownName, ConfigError, ObservationError, StatsFormatError, CheckpointError,
            FileNotFoundError)


if __name__ == "__main__":
    raise SystemExit(main())
