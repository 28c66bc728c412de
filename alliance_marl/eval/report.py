"""Run experiments and write a results folder.

``DIR/results.csv``
                     one row per episode: experiment, condition, policy, seed, the swept
                     variables, then every metrics key;
``DIR/tables.md``
                     per experiment, means ± 95 % CI: first a compact table (F_ratio,
                     T_mission, μ(T_task), p95, the paired Δ against ``alliance``, and
                     the thesis's figures with the ratios ours / thesis), the notes,
                     then the table of all metrics and the paired table; plus
                     ``tables.tex`` (the full tables) if asked;
``DIR/*.png``
                     the plots;
``DIR/run.yaml``
                     package version, numba's version, seeds, experiment
                     definitions, policy options and the resolved env config of every
                     condition;
``DIR/episodes.jsonl``
                     the journal: one line ``{"key", "row"}`` per finished episode,
                     appended, flushed and fsync'd as each one finishes (job key:
                     :func:`~alliance_marl.eval.sweep.job_key`).

Durability: nothing finished is lost. ``results.csv``, the tables and ``run.yaml`` are
built from the journal in job order and written atomically (a temporary file, then a
rename). ``resume=True`` keeps the journal's rows whose key matches a job of this run
and runs only the others, so an interrupted run that is resumed writes the same
``results.csv`` and ``tables.md`` as an uninterrupted one, apart from wall times. A
folder that already holds results is refused unless ``resume`` or ``overwrite`` is
given (:class:`OutputExists`).

Speed: with ``batch`` (the default; ``--no-batch`` on the command line turns it off)
the episodes of one env config (env id, preset, overrides) go to a worker together
and run as one vector env where its compiled batch step can, with a batched team
policy (:func:`alliance_marl.policies.rollout.run_job_group`); every row is the one
the episode gives alone, except ``wall_time`` (the batch's over its episodes). A
batch's rows reach the journal when the batch ends.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

from alliance_marl import __version__
from alliance_marl.eval import plots, tables
from alliance_marl.eval.experiments import Experiment, resolve
from alliance_marl.eval.runner import make_env, make_team_policy
from alliance_marl.eval.sweep import job_key, run_jobs
from alliance_marl.util.files import atomic_write

PLOT_METRICS = ("T_mission", "T_task_mean")
JOURNAL = "episodes.jsonl"
OUTPUTS = ("results.csv", "tables.md", "tables.tex", "run.yaml", JOURNAL)
"""Files a run writes (besides its plots)."""


class OutputExists(FileExistsError):
    """The output folder already holds results and neither resume nor overwrite was
    asked for."""


class Journal:
    """The append-only episode journal of a results folder (see the module docstring)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def read(self) -> dict[str, dict[str, Any]]:
        """``{key: row}`` of the complete lines (a line cut short by a kill is
        ignored)."""
        out: dict[str, dict[str, Any]] = {}
        if not os.path.exists(self.path):
            return out
        with open(self.path, encoding="utf-8") as fh:
            for line in fh:
                if not line.endswith("\n"):
                    break
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(rec, dict) and isinstance(rec.get("row"), dict):
                    out[str(rec.get("key"))] = rec["row"]
        return out

    def open(self, truncate: bool) -> None:
        if not truncate and os.path.exists(self.path):
            self._trim()
        self._fh = open(self.path, "w" if truncate else "a", encoding="utf-8")

    def _trim(self) -> None:
        """Drop a last line cut short by a kill, so appends start on a new line."""
        with open(self.path, "rb+") as fh:
            data = fh.read()
            if data and not data.endswith(b"\n"):
                fh.truncate(data.rfind(b"\n") + 1)

    def append(self, key: str, row: dict[str, Any]) -> None:
        self._fh.write(json.dumps({"key": key, "row": row}, default=_plain) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        fh = getattr(self, "_fh", None)
        if fh is not None:
            fh.close()


def _env_key(job: dict[str, Any]) -> tuple:
    return job["env_id"], job["preset"], repr(sorted(job["overrides"].items()))


def _check_names(jobs: list[dict[str, Any]]) -> dict[tuple, dict[str, Any]]:
    """Every policy name and env config of ``jobs`` is valid, before anything runs
    (an unknown name is an error here, not in every worker). Returns the resolved
    config of each env (by :func:`_env_key`), for ``run.yaml``."""
    from alliance_marl.envs.config import to_dict
    from alliance_marl.policies.registry import check_policy_name

    for name in dict.fromkeys(j.get("policy_name", j["policy"]) for j in jobs):
        check_policy_name(name)
    configs: dict[tuple, dict[str, Any]] = {}
    for j in jobs:
        key = _env_key(j)
        if key not in configs:
            env = make_env(j["env_id"], j["preset"], j["overrides"])
            configs[key] = to_dict(env.unwrapped.config)
            env.close()
    return configs


def _check_out(out: str, resume: bool, overwrite: bool) -> None:
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    held = [f for f in OUTPUTS if os.path.exists(os.path.join(out, f))]
    if held and not (resume or overwrite):
        raise OutputExists(f"{out} already holds results ({', '.join(held)}); pass --resume "
                           "to finish that run or --overwrite to replace it")


def run_experiments(names: Sequence[str | Experiment] | str, seeds: int | None = None,
                    out: str = "results",
                    workers: int | None = None, backend: str = "local",
                    address: str | None = None, policies: Sequence[str] | None = None,
                    make_plots: bool = True, latex: bool = False,
                    quiet: bool = False, resume: bool = False,
                    overwrite: bool = False, batch: bool = True) -> dict[str, Any]:
    """Run the named experiments (names, groups, or :class:`Experiment` objects); returns
    ``{"rows", "records", "wall_time", "out", "resumed"}`` (see the module docstring for
    ``resume`` and ``overwrite``)."""
    exps = resolve(list(names) if not isinstance(names, str) else names)
    if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int)
                              or seeds < 1):
        raise ValueError(f"seeds = {seeds!r}: expected an integer >= 1")
    jobs = [j for e in exps for j in e.jobs(seeds, tuple(policies) if policies else None)]
    if not jobs:
        raise ValueError("this selection of experiments, policies and seeds has no episode "
                         "to run")
    env_configs = _check_names(jobs)
    _check_out(out, resume, overwrite)
    os.makedirs(out, exist_ok=True)
    if overwrite:  # the old tables must not outlive an interrupted replacement run
        for f in OUTPUTS:
            if os.path.exists(os.path.join(out, f)):
                os.remove(os.path.join(out, f))
    if make_plots:
        _mark_timeline_jobs(jobs)
    keys = [job_key(j) for j in jobs]
    journal = Journal(os.path.join(out, JOURNAL))
    known = journal.read() if resume else {}
    skip = {i: known[k] for i, k in enumerate(keys) if k in known}
    journal.open(truncate=not resume)
    if not quiet:
        kept = f", {len(skip)} kept from the journal" if resume else ""
        print(f"[episodes] {len(jobs)} in this run{kept}; each one is appended to "
              f"{journal.path} as it finishes (rerun with --resume after an interruption)",
              file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        rows = run_jobs(jobs, workers=workers, backend=backend, address=address,
                        on_row=lambda i, row: journal.append(keys[i], row), skip=skip,
                        batch=batch)
    finally:
        journal.close()
    wall = time.perf_counter() - t0
    timelines = {(r["condition"], r.get("work_model")): (r["seed"], r.pop("completion_times"))
                 for r in rows if "completion_times" in r}
    tables.write_csv(rows, os.path.join(out, "results.csv"))  # atomic (tables.write_csv)
    md = [f"# Results (alliance_marl {__version__})", "",
          f"{len(rows)} episodes in {wall:.1f} s wall time; means ± 95 % CI over seeds.", ""]
    tex = []
    all_records = {}
    for e in exps:
        rs = [r for r in rows if r["experiment"] == e.name]
        recs = tables.aggregate(rs)
        all_records[e.name] = recs
        pr = tables.paired(rs)  # empty unless alliance and other policies ran
        md += [tables.markdown_compact(recs, pr, title=f"{e.name}: {e.description}"), ""]
        md += _notes(e, recs)
        md += [tables.markdown(recs, title=f"{e.name}: all metrics"), ""]
        if pr:
            md += [tables.markdown_paired(pr, title=f"{e.name}: paired against alliance"), ""]
        if latex:
            tex += [f"% {e.name}", tables.latex(recs)]
        if make_plots and e.x:
            for m in PLOT_METRICS:
                plots.plot_sweep(recs, e.x, m, os.path.join(out, f"{e.name}_{m}.png"),
                                 title=f"{e.name}: {m}")
        if make_plots and not e.x and len({r["policy"] for r in recs}) > 1:
            for m in PLOT_METRICS:
                plots.plot_bars(recs, m, os.path.join(out, f"{e.name}_{m}.png"),
                                title=f"{e.name}: {m}")
        if make_plots and e.name == "thesis-3" and timelines:
            _timeline(timelines, os.path.join(out, "thesis-3_timeline.png"))
    atomic_write(os.path.join(out, "tables.md"), "\n".join(md))
    if latex:
        atomic_write(os.path.join(out, "tables.tex"), "\n".join(tex))
    _write_run_yaml(out, exps, jobs, seeds, wall, env_configs)
    if not quiet:
        print("\n".join(md))
    return {"rows": rows, "records": all_records, "wall_time": wall, "out": out,
            "resumed": len(skip)}


def _notes(e: Experiment, recs: list[dict[str, Any]]) -> list[str]:
    """Plain facts computed from the records, printed under each thesis table."""
    if not e.name.startswith("thesis"):
        return []
    lines = []
    ratios = [r["T_mission"][0] / r["reference"][0] for r in recs if r["reference"]]
    if ratios:
        lines.append(f"*Ratio ours / thesis on T_mission over the {len(ratios)} cells with a "
                     f"published figure: {min(ratios):.2f} … {max(ratios):.2f}.*")
    # the ratios per work model (or per condition and policy)
    one_policy = len({r["policy"] for r in recs}) == 1
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in recs:
        if r["reference"]:
            name = r.get("work_model") or (
                r["condition"] if one_policy else f"{r['condition']} / {r['policy']}")
            groups.setdefault(str(name), []).append(r)
    if len(groups) > 1 or any("work_model" in r for r in recs):
        for name, rs in groups.items():
            tm = [r["T_mission"][0] / r["reference"][0] for r in rs]
            mu = [r["T_task_mean"][0] / r["reference"][1] for r in rs]
            lines.append(f"*{name}: ratio ours / thesis T_mission {min(tm):.2f} … "
                         f"{max(tm):.2f}, μ(T_task) {min(mu):.2f} … {max(mu):.2f} "
                         f"({len(rs)} cells).*")
    worst = min(r["F_ratio"][0] for r in recs)
    lines.append(f"*Lowest mean F_ratio in this experiment: {worst:.1f} %.*")
    lines += [f"*Note: {n}*" for n in e.notes]
    return lines + [""]


def _mark_timeline_jobs(jobs: list[dict[str, Any]]) -> None:
    """Ask thesis-3's first seed of its first policy, per scenario and work model, for
    the completion times the timeline plot shows."""
    mine = [j for j in jobs if j["experiment"] == "thesis-3"]
    if mine:
        first = (mine[0]["policy"], min(j["seed"] for j in mine))
        for j in mine:
            if (j["policy"], j["seed"]) == first:
                j["completion_times"] = True


def _timeline(timelines: dict[tuple[str, Any], tuple[int, list[float]]], path: str) -> None:
    """Cumulative completions of one seed per robustness scenario and work model."""
    seed = min(s for s, _ in timelines.values())
    plots.plot_timeline({f"{cond} ({wm})" if wm else cond: times
                         for (cond, wm), (_, times) in timelines.items()}, path,
                        title=f"thesis-3: cumulative completions (seed {seed})")


def _write_run_yaml(out: str, exps: Sequence[Experiment], jobs: list[dict[str, Any]],
                    seeds: int | None, wall: float,
                    env_configs: dict[tuple, dict[str, Any]]) -> None:
    import yaml

    configs = []
    seen = set()
    for j in jobs:
        key = (j["experiment"], j["condition"], *_env_key(j))
        if key in seen:
            continue
        seen.add(key)
        configs.append({"experiment": j["experiment"], "condition": j["condition"],
                        "env": j["env_id"], "preset": j["preset"],
                        "overrides": _plain(j["overrides"]),
                        "config": env_configs[_env_key(j)]})
    policy_records = {}
    for e in exps:
        ran = {j["policy"]: j.get("policy_name", j["policy"]) for j in jobs
               if j["experiment"] == e.name}
        for label, name in ran.items():
            if label not in policy_records:
                env = make_env(e.env_id, e.preset)
                pol = make_team_policy(name, env, policy_kwargs=e.policy_kwargs.get(label))
                policy_records[label] = _plain(pol.record())
    import numba

    doc = {
        "package": "alliance_marl", "version": __version__, "wall_time_s": round(wall, 3),
        "numba": numba.__version__,
        "seeds": sorted({j["seed"] for j in jobs}),
        "experiments": [_plain(dataclasses.asdict(e)) for e in exps],
        "policies": policy_records, "configs": configs,
    }
    atomic_write(os.path.join(out, "run.yaml"), yaml.safe_dump(doc, sort_keys=False))


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and callable(v.item):
        return v.item()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return repr(v)
