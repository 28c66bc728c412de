"""Held-out measurement of the learned policies against hand-set ALLIANCE.

``python -m alliance_marl.train.measure --seeds 10 --out DIR [--policies ...]
[--conditions none loss30 fail1] [--workers 2] [--backend local|ray]`` runs every
(condition, policy, held-out seed) episode on the default orchard through
:func:`alliance_marl.util.jobs.run_jobs`, writes ``DIR/results.csv`` (one row per
episode, as ``alliance-marl experiment``) and ``DIR/summary.json``, and prints, per
condition, μ(T_task) and F_ratio with 95 % CIs (``mean_ci``) and each policy's
paired per-seed change of μ(T_task) against ``alliance`` (negative = faster).

Conditions (:data:`CONDITIONS`): ``none`` (no faults), ``loss30`` (30 % Bernoulli
message loss), ``fail1`` (robot 0 fails silently at 300 s).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from alliance_marl.train.train import held_out_seeds

__all__ = ["CONDITIONS", "measure", "summarise"]

CONDITIONS: dict[str, dict[str, Any]] = {
    "none": {},
    "loss30": {"loss_prob": 0.3},
    "fail1": {"faults": [{"kind": "fail", "robot": 0, "at": 300.0}]},
}
METRICS = ("T_task_mean", "F_ratio", "picker_wait_total", "T_mission")


def _job(job: dict[str, Any]) -> dict[str, Any]:
    from alliance_marl.envs.factory import make_env
    from alliance_marl.policies.rollout import run_episode
    from alliance_marl.train.train import make_named_policy

    env = make_env(job["env_id"], job["preset"], job["overrides"])
    pol = make_named_policy(job["policy"], env, **job.get("policy_kwargs", {}))
    row = run_episode(pol, env=env, seed=job["seed"])
    out = {"experiment": "rl-measure", "condition": job["condition"],
           "policy": job["label"], "seed": job["seed"]}
    out.update(row)
    return out


def measure(policies: Mapping[str, Any], seeds: int | Sequence[int] = 10,
            conditions: Sequence[str] = tuple(CONDITIONS), env_id: str = "orchard_v0",
            preset: str = "default", workers: int = 1, backend: str = "local",
            address: str | None = None) -> list[dict[str, Any]]:
    """Episodes of every (condition, policy, seed); ``policies``: label → registry
    name (``rl-params:PATH`` allowed) or ``(name, kwargs)``."""
    from alliance_marl.util.jobs import run_jobs

    seeds = held_out_seeds(seeds)
    jobs = []
    for c in conditions:
        for label, spec in policies.items():
            name, kw = (spec, {}) if isinstance(spec, str) else spec
            for s in seeds:
                jobs.append({"env_id": env_id, "preset": preset,
                             "overrides": CONDITIONS[c], "condition": c, "label": label,
                             "policy": name, "policy_kwargs": dict(kw), "seed": s})
    return run_jobs(jobs, workers=workers, backend=backend, address=address,
                    desc="measure", fn=_job)


def summarise(rows: Sequence[Mapping[str, Any]], reference: str = "alliance"
              ) -> dict[str, Any]:
    """Per condition and policy: mean ± 95 % CI of each metric, and the paired
    per-seed relative change of μ(T_task) against ``reference`` [%]."""
    from alliance_marl.util.stats import mean_ci

    out: dict[str, Any] = {}
    conds = sorted({r["condition"] for r in rows}, key=list(CONDITIONS).index)
    for c in conds:
        rc = [r for r in rows if r["condition"] == c]
        ref = {r["seed"]: r for r in rc if r["policy"] == reference}
        pols = list(dict.fromkeys(r["policy"] for r in rc))
        out[c] = {}
        for p in pols:
            rp = [r for r in rc if r["policy"] == p]
            d: dict[str, Any] = {}
            for m in METRICS:
                mu, hw, n = mean_ci([float(r[m]) for r in rp])
                d[m] = {"mean": mu, "ci95": hw, "n": n}
            if p != reference and ref:
                rel = [100.0 * (float(r["T_task_mean"]) - float(ref[r["seed"]]["T_task_mean"]))
                       / float(ref[r["seed"]]["T_task_mean"]) for r in rp if r["seed"] in ref]
                mu, hw, n = mean_ci(rel)
                d["T_task_change_pct"] = {"mean": mu, "ci95": hw, "n": n}
                mref = mean_ci([float(ref[r["seed"]]["T_task_mean"]) for r in rp
                                if r["seed"] in ref])[0]
                d["T_task_ratio_of_means_pct"] = 100.0 * (d["T_task_mean"]["mean"] - mref) / mref
            out[c][p] = d
    return out


def format_table(summary: Mapping[str, Any]) -> str:
    def f(x: Mapping[str, Any], digits: int = 2) -> str:
        hw = x["ci95"]
        hw = 0.0 if hw is None or (isinstance(hw, float) and math.isnan(hw)) else hw
        return f"{x['mean']:.{digits}f} ± {hw:.{digits}f}"

    lines = ["| condition | policy | μ(T_task) [s] | F_ratio [%] | picker wait [s] | "
             "Δμ(T_task) vs alliance, paired [%] | n |",
             "|---|---|---|---|---|---|---|"]
    for c, pols in summary.items():
        for p, d in pols.items():
            ch = f(d["T_task_change_pct"], 1) if "T_task_change_pct" in d else "—"
            lines.append(f"| {c} | {p} | {f(d['T_task_mean'])} | {f(d['F_ratio'], 1)} | "
                         f"{f(d['picker_wait_total'], 0)} | {ch} | {d['T_task_mean']['n']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m alliance_marl.train.measure")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--out", default="rl-measure")
    p.add_argument("--policies", nargs="+", default=["alliance", "rl-params", "marl"],
                   help="registry names (rl-params:PATH allowed); label = name before ':'"
                   " or LABEL=NAME")
    p.add_argument("--tuned", default=None, help="tuned-constants JSON to add as 'tuned'")
    p.add_argument("--conditions", nargs="+", default=list(CONDITIONS),
                   choices=list(CONDITIONS))
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None)
    args = p.parse_args(argv)
    pols: dict[str, Any] = {}
    for item in args.policies:
        label, _, name = item.partition("=") if "=" in item else (item.split(":")[0], "", item)
        pols[label] = name
    if args.tuned:
        from alliance_marl.train.static_tuning import tuned_alliance_kwargs

        pols["tuned"] = ("alliance", tuned_alliance_kwargs(args.tuned))
    t0 = time.perf_counter()
    rows = measure(pols, args.seeds, args.conditions, workers=args.workers,
                   backend=args.backend, address=args.address)
    os.makedirs(args.out, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(os.path.join(args.out, "results.csv"), "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows)
    with open(os.path.join(args.out, "summary.json"), "w", encoding="utf-8") as fh:
        json.dump({"summary": summary, "policies": {k: str(v) for k, v in pols.items()},
                   "seeds": held_out_seeds(args.seeds), "conditions":
                   {c: CONDITIONS[c] for c in args.conditions},
                   "wall_time_s": round(time.perf_counter() - t0, 1)}, fh, indent=1)
    print(format_table(summary))
    print(f"({len(rows)} episodes, {time.perf_counter() - t0:.0f} s; wrote {args.out}/)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
