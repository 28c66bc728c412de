"""Count numba's reference-count operations per world step of a vector env.

    .venv/bin/python scripts/nrt_refcounts.py [--env orchard|timed] [--num-envs B]
        [--steps N] [--actions random|idle] [--callers K] [--set KEY=VALUE ...]

Every array a compiled function binds, passes or unpacks costs numba an atomic
increment and a later decrement (``NRT_incref`` / ``NRT_decref``). On this package's
batch steps these atomics take about a third of the samples a profiler takes, so their
count per world step is a figure worth watching when a kernel changes. The script runs
itself under gdb (which must be installed): a breakpoint on each of the two functions
counts every call while ``venv.step`` runs ``N`` times (after a warm-up, with the
actions drawn beforehand), and ``--callers K`` also lists the ``K`` compiled functions
that call them most. Breakpoints are slow: keep ``B`` and ``N`` small (the defaults
take about 20 s). Run it with ``B`` = 1 and then a larger ``B``: the difference,
divided by the extra worlds, is the count per world step without the per-call part.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile

GDB_SCRIPT = r"""
set pagination off
set confirm off
handle SIGUSR1 stop nopass
python
import gdb, json, os
counts = {"inc": 0, "dec": 0}
callers = {}
want_callers = int(os.environ["NRT_COUNT_CALLERS"])
class Count(gdb.Breakpoint):
    def __init__(self, spec, key):
        super().__init__(spec, internal=True)
        self.key = key
    def stop(self):
        counts[self.key] += 1
        if want_callers:
            try:
                f = gdb.newest_frame().older()
                name = (f.name() or "?") if f is not None else "?"
            except gdb.error:
                name = "?"
            key = (self.key, name)
            callers[key] = callers.get(key, 0) + 1
        return False
marks = {"n": 0}
def on_stop(ev):
    if not (isinstance(ev, gdb.SignalEvent) and ev.stop_signal == "SIGUSR1"):
        return
    marks["n"] += 1
    if marks["n"] == 1:
        inc, dec = map(int, open(os.environ["NRT_COUNT_ADDR"]).read().split())
        Count(f"*{inc}", "inc")
        Count(f"*{dec}", "dec")
    else:
        top = sorted(callers.items(), key=lambda kv: -kv[1])[:want_callers]
        with open(os.environ["NRT_COUNT_OUT"], "w") as fh:
            json.dump({"counts": counts, "callers": [[k[0], k[1], v] for k, v in top]}, fh)
gdb.events.stop.connect(on_stop)
end
run
continue
continue
"""


def _short(name: str) -> str:
    """A compiled function's gdb name without numba's ABI tags and signature (gdb
    leaves long names mangled: ``_ZN`` then length-prefixed parts)."""
    if name.startswith("_ZN"):
        parts, i = [], 3
        while i < len(name) and name[i].isdigit():
            j = i
            while name[j].isdigit():
                j += 1
            n = int(name[i:j])
            parts.append(name[j:j + n])
            i = j + n
        name = ".".join(parts)
    name = name.split("[abi:")[0].split("(")[0]
    return name.replace("::", ".").strip(".") or "?"


def child(args: argparse.Namespace) -> None:
    import numpy as np
    from numba.core.registry import cpu_target

    from alliance_marl.cli_args import parse_set
    from alliance_marl.envs import orchard_v0, timed_tasks_v0

    mod = orchard_v0 if args.env == "orchard" else timed_tasks_v0
    venv = mod.vector_env(num_envs=args.num_envs, n_robots=args.robots,
                          **parse_set(args.set))
    if not venv.fast_path:
        raise SystemExit(f"the batch step does not run this config: {venv.fast_path_reason}")
    obs, _ = venv.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)

    def actions(obs):
        m = obs["action_mask"]
        if args.actions == "idle":
            return np.zeros(m.shape[:-1], dtype=np.int64)
        return (m * rng.random(m.shape)).argmax(-1)  # a random allowed action

    for _ in range(args.warmup):
        obs, *_ = venv.step(actions(obs))
    engine = cpu_target.target_context.codegen()._engine
    with open(os.environ["NRT_COUNT_ADDR"], "w") as fh:
        fh.write(f"{engine.get_function_address('NRT_incref')} "
                 f"{engine.get_function_address('NRT_decref')}")
    drawn = []
    for _ in range(args.steps):  # drawn outside the counted window, on the same obs
        drawn.append(actions(obs))
    os.kill(os.getpid(), signal.SIGUSR1)
    for a in drawn:
        venv.step(a)
    os.kill(os.getpid(), signal.SIGUSR1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=("orchard", "timed"), default="orchard")
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--actions", choices=("random", "idle"), default="random")
    p.add_argument("--callers", type=int, default=0, metavar="K")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.num_envs < 1 or args.steps < 1 or args.warmup < 0 or args.callers < 0:
        p.error("--num-envs and --steps: expected >= 1; --warmup and --callers: >= 0")
    if args.child:
        child(args)
        return 0
    gdb = shutil.which("gdb")
    if gdb is None:
        p.error("gdb was not found on PATH (it sets the breakpoints that count)")
    import json

    with tempfile.TemporaryDirectory() as tmp:
        script = os.path.join(tmp, "count.gdb")
        with open(script, "w") as fh:
            fh.write(GDB_SCRIPT)
        env = {**os.environ, "NRT_COUNT_ADDR": os.path.join(tmp, "addr"),
               "NRT_COUNT_OUT": os.path.join(tmp, "out.json"),
               "NRT_COUNT_CALLERS": str(args.callers)}
        argv_child = [sys.executable, os.path.abspath(__file__), "--child",
                      *(argv if argv is not None else sys.argv[1:])]
        run = subprocess.run([gdb, "-q", "-batch", "-x", script, "--args", *argv_child],
                             env=env, capture_output=True, text=True)
        out = os.path.join(tmp, "out.json")
        if not os.path.exists(out):
            sys.stderr.write(run.stdout[-2000:] + run.stderr[-2000:])
            raise SystemExit("the counted run did not finish (gdb's output above)")
        with open(out) as fh:
            res = json.load(fh)
    inc, dec = res["counts"]["inc"], res["counts"]["dec"]
    n = args.steps * args.num_envs
    print(f"{args.env} vector env, B = {args.num_envs}, {args.robots} robots, {args.steps} "
          f"steps of {args.actions} actions after {args.warmup}"
          + (f", overrides {args.set}" if args.set else ""))
    print(f"NRT_incref {inc:,}, NRT_decref {dec:,}: {inc / n:,.1f} + {dec / n:,.1f} = "
          f"{(inc + dec) / n:,.1f} per world step ({(inc + dec) / args.steps:,.1f} per "
          "batch step)")
    for kind, name, count in res["callers"]:
        print(f"  {count / n:8.1f} {kind}  {_short(name)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
