"""CMA-ES over the weights of ALLIANCE's task parameter function (``es-params``).

The searched object is a :class:`~alliance_marl.policies.alliance.task_params.LinearTaskParams`:
per (robot, task) pair, from the robot's own features,

- the activation delay (``theta / delta_fast``): a bias and one weight per feature
  (:data:`~alliance_marl.policies.alliance.task_params.TASK_FEATURES`);
- ``phi`` and ``psi``: a bias and a weight on the route length each.

That is :data:`N_GENES` = 13 numbers. The search runs in a normalised space: gene
``g`` is ``START[g] + SCALE[g] * x[g]`` with ``x = 0`` the hand-set ``alliance-eta`` rule
(delay 0.2 s + 0.1 s/m x route, φ = ψ = 90 s), so CMA-ES's initial step size 1 moves
each gene by about its scale. The bounds of :class:`TaskParamBounds` apply to every
candidate, so no weight vector can make a rate 0 or negative.

Scoring (:func:`train_es`): every generation draws ``seeds_per_candidate`` training
seeds (below 10 000, new ones each generation) and crosses them with the conditions
(:data:`TRAIN_CONDITIONS`: no faults, one robot failing at 300 s, a robot slowed to
5 % at 300 s, 30 % loss) in turn; every candidate of the generation runs the same
episodes, so candidates are compared on paired seeds. A candidate's score is the mean
``T_task_mean`` over its episodes plus ``penalty`` per missing percent of ``F_ratio``.
CMA-ES is rank-based, so the conditions' different scales do not need weighting.
The episodes run through :func:`alliance_marl.util.jobs.run_jobs`: a local process
pool (``workers``) or Ray (``backend="ray"``, ``address``), unchanged. With ``batch``
(the default; ``--no-batch`` turns it off) the episodes of one condition that the
vector env's compiled batch step can run (each of the four: faults and Bernoulli loss
are in its scope) go to a worker together and run as one vector env
(:func:`alliance_marl.policies.rollout.run_job_group`); the scores and the artefact are
the same either way, but for the wall times.

The learning curve (:data:`CURVE_COLUMNS`) records, per generation, the episodes and
env steps used so far, the best and mean training score, and every ``val_every``
generations the validation ``T_task_mean`` of the distribution mean on fixed
validation seeds (``VAL_SEED0``…, the same conditions). It goes to CSV and, with
matplotlib, PNG.

The artefact is JSON (:func:`save_es`, :func:`load_es`): the function, the ALLIANCE
options and the bounds it ran with, the training record and a SHA-256 over the
canonical JSON of everything else (it detects edits and corruption; it is not a
signature). Loading validates every field and executes nothing.

CMA-ES comes from the maintained ``cma`` package (the ``train`` extra).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.policies.alliance.options import AllianceOptions
from alliance_marl.policies.alliance.task_params import (
    TASK_FEATURES,
    LinearTaskParams,
    TaskParamBounds,
)
from alliance_marl.policies.registry import ETA_OPTIONS, ETA_RULE

__all__ = ["GENES", "N_GENES", "START", "SCALE", "TRAIN_CONDITIONS", "ES_ALLIANCE_KWARGS",
           "genes_to_function", "train_es", "save_es", "load_es", "CURVE_COLUMNS",
           "VAL_SEED0", "EsError"]

GENES: tuple[tuple[str, str], ...] = (
    (("delay", "bias"),) + tuple(("delay", f) for f in TASK_FEATURES)
    + (("phi", "bias"), ("phi", "route"), ("psi", "bias"), ("psi", "route")))
"""(output, feature or ``"bias"``) of each gene."""
N_GENES = len(GENES)
_START = {("delay", "bias"): ETA_RULE["base_delay"], ("delay", "route"): ETA_RULE["per_metre"],
          ("phi", "bias"): 90.0, ("psi", "bias"): 90.0}
START = np.array([_START.get(g, 0.0) for g in GENES])
"""Gene values at ``x = 0``: the ``alliance-eta`` rule."""
_SCALE = {("delay", "bias"): 0.5, ("delay", "route"): 0.05, ("delay", "eta"): 0.05,
          ("delay", "fit"): 1.0, ("delay", "age"): 0.02, ("delay", "claimed"): 2.0,
          ("delay", "load"): 1.0, ("delay", "base"): 0.02, ("delay", "is_return"): 1.0,
          ("phi", "bias"): 30.0, ("phi", "route"): 0.5, ("psi", "bias"): 30.0,
          ("psi", "route"): 0.5}
SCALE = np.array([_SCALE[g] for g in GENES])
"""Gene change per unit of the normalised search variable [s per feature unit]."""

TRAIN_CONDITIONS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("no-faults", {}),
    ("one-fails", {"faults": ({"kind": "fail", "robot": 0, "at": 300.0},)}),
    ("slow-robot", {"faults": ({"kind": "slow", "robot": 0, "at": 300.0, "factor": 0.05},)}),
    ("loss-30", {"loss_prob": 0.3}),
)
"""Conditions the training episodes cycle through (the ``compare`` conditions)."""

ES_ALLIANCE_KWARGS: dict[str, Any] = dict(ETA_OPTIONS)
"""ALLIANCE options of ``es-params``: those of ``alliance-eta``
(:data:`alliance_marl.policies.registry.ETA_OPTIONS`)."""

VAL_SEED0 = 5000
"""First validation seed (training seeds are drawn below it, held-out ones from 10 000)."""
CURVE_COLUMNS = ("generation", "episodes", "env_steps", "wall_time_s", "train_best",
                 "train_mean", "val_T_task_mean", "val_F_ratio_min")
KIND = "es-params"


class EsError(ValueError):
    """A malformed ``es-params`` file."""


def genes_to_function(g: Sequence[float]) -> LinearTaskParams:
    """The task parameter function of gene values ``g`` (length :data:`N_GENES`)."""
    g = np.asarray(g, dtype=np.float64).reshape(-1)
    if g.shape[0] != N_GENES:
        raise ValueError(f"genes: expected {N_GENES} values, got {g.shape[0]}")
    bias: dict[str, float] = {}
    weights: dict[str, dict[str, float]] = {}
    for (out, f), v in zip(GENES, g.tolist(), strict=True):
        if f == "bias":
            bias[out] = v
        else:
            weights.setdefault(out, {})[f] = v
    return LinearTaskParams(bias=bias, weights=weights)


def _cma():
    try:
        import cma
    except ImportError as exc:
        raise ImportError("es-params training needs the cma package: pip install "
                          "'alliance_marl[train]' (or pip install cma)") from exc
    return cma


def _jobs(fns: Sequence[LinearTaskParams], seeds: Sequence[int], env: str, preset: str | None,
          tag: str) -> list[dict[str, Any]]:
    jobs = []
    for c, fn in enumerate(fns):
        for i, s in enumerate(seeds):
            cond, ov = TRAIN_CONDITIONS[i % len(TRAIN_CONDITIONS)]
            jobs.append({"experiment": tag, "condition": cond, "policy": f"cand{c}",
                         "policy_name": KIND, "seed": int(s), "env_id": env,
                         "preset": preset or "default", "overrides": dict(ov),
                         "columns": {"candidate": c},
                         "policy_kwargs": {"function": fn.as_dict()}})
    return jobs


def _scores(rows: list[dict[str, Any]], n: int, per: int, penalty: float
            ) -> tuple[list[float], int, float]:
    scores, steps, fmin = [], 0, 100.0
    for c in range(n):
        mine = rows[c * per:(c + 1) * per]
        vals = []
        for r in mine:
            tt = float(r["T_task_mean"])
            fr = float(r["F_ratio"])
            fmin = min(fmin, fr)
            vals.append((tt if math.isfinite(tt) else 1e4) + penalty * max(0.0, 100.0 - fr))
            steps += int(r["steps"])
        scores.append(float(np.mean(vals)))
    return scores, steps, fmin


def train_es(*, generations: int = 20, popsize: int = 8, seeds_per_candidate: int = 8,
             val_seeds: int = 8, val_every: int = 2, env: str = "orchard_v0",
             preset: str | None = None, sigma0: float = 1.0, seed: int = 0,
             train_seed0: int = 0, penalty: float = 10.0, workers: int = 1,
             backend: str = "local", address: str | None = None, out: str | None = None,
             curve: str | None = None, command: str | None = None,
             progress: bool = True, batch: bool = True) -> dict[str, Any]:
    """Run CMA-ES (see the module docstring); returns the artefact dict (also written
    to ``out``). ``curve``: the learning-curve CSV path (default ``out`` with
    ``-curve.csv``); a PNG beside it when matplotlib imports."""
    from alliance_marl.policies.rollout import grouping, run_job
    from alliance_marl.util.jobs import run_jobs

    grouped = grouping(batch)

    for name, v, lo in (("generations", generations, 1), ("popsize", popsize, 2),
                        ("seeds_per_candidate", seeds_per_candidate, 1),
                        ("val_seeds", val_seeds, 0), ("val_every", val_every, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"train_es: {name} = {v!r}: expected an integer >= {lo}")
    last_train = train_seed0 + generations * seeds_per_candidate
    if last_train > VAL_SEED0:
        raise ValueError(f"train_es: training seeds {train_seed0}..{last_train - 1} reach the "
                         f"validation seeds (from {VAL_SEED0}); use fewer generations or seeds")
    cma = _cma()
    es = cma.CMAEvolutionStrategy(np.zeros(N_GENES), float(sigma0),
                                  {"popsize": popsize, "seed": seed + 1, "verbose": -9})
    t0 = time.perf_counter()
    episodes = env_steps = 0
    rows_out: list[dict[str, Any]] = []
    val_seed_list = list(range(VAL_SEED0, VAL_SEED0 + val_seeds))

    def validate(x: np.ndarray, gen: int) -> tuple[float, float]:
        nonlocal episodes, env_steps
        if not val_seed_list:
            return math.nan, math.nan
        fn = genes_to_function(START + SCALE * x)
        rows = run_jobs(_jobs([fn], val_seed_list, env, preset, "es-val"), run_job,
                        workers=workers, backend=backend, address=address, **grouped,
                        desc=f"validation {gen}")
        episodes += len(rows)
        env_steps += sum(int(r["steps"]) for r in rows)
        return (float(np.mean([r["T_task_mean"] for r in rows])),
                float(min(r["F_ratio"] for r in rows)))

    v0, f0 = validate(np.zeros(N_GENES), 0)
    rows_out.append(dict(zip(CURVE_COLUMNS, (0, episodes, env_steps,
                                             time.perf_counter() - t0, math.nan, math.nan,
                                             v0, f0), strict=True)))
    best_x, best_score = np.zeros(N_GENES), math.inf
    for gen in range(1, generations + 1):
        xs = es.ask()
        fns = [genes_to_function(START + SCALE * np.asarray(x)) for x in xs]
        s0 = train_seed0 + (gen - 1) * seeds_per_candidate
        seeds = list(range(s0, s0 + seeds_per_candidate))
        rows = run_jobs(_jobs(fns, seeds, env, preset, "es-train"), run_job,
                        workers=workers, backend=backend, address=address, **grouped,
                        desc=f"generation {gen}")
        scores, steps, _ = _scores(rows, len(xs), seeds_per_candidate, penalty)
        episodes += len(rows)
        env_steps += steps
        es.tell(xs, scores)
        i = int(np.argmin(scores))
        if scores[i] < best_score:
            best_score, best_x = scores[i], np.asarray(xs[i], dtype=np.float64)
        val = (math.nan, math.nan)
        if gen % val_every == 0 or gen == generations:
            val = validate(np.asarray(es.mean), gen)
        rows_out.append(dict(zip(CURVE_COLUMNS, (
            gen, episodes, env_steps, time.perf_counter() - t0, float(min(scores)),
            float(np.mean(scores)), *val), strict=True)))
        if progress:
            print(f"es-params generation {gen}/{generations}: best {min(scores):.2f}, mean "
                  f"{np.mean(scores):.2f}, validation {val[0]:.2f} s, {episodes} episodes, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
    final = START + SCALE * np.asarray(es.mean)
    art = {
        "kind": KIND,
        "function": genes_to_function(final).as_dict(),
        "alliance_kwargs": dict(ES_ALLIANCE_KWARGS),
        "bounds": TaskParamBounds().as_dict(),
        "training": {
            "command": command, "env": env, "preset": preset or "default",
            "generations": generations, "popsize": popsize,
            "seeds_per_candidate": seeds_per_candidate, "train_seeds": [
                train_seed0, train_seed0 + generations * seeds_per_candidate - 1],
            "val_seeds": [VAL_SEED0, VAL_SEED0 + val_seeds - 1] if val_seeds else [],
            "conditions": [c for c, _ in TRAIN_CONDITIONS], "sigma0": sigma0,
            "seed": seed, "penalty": penalty, "episodes": episodes, "env_steps": env_steps,
            "wall_time_s": round(time.perf_counter() - t0, 1),
            "final": "distribution mean", "best_sampled_score": best_score,
            "best_sampled_genes": (START + SCALE * best_x).tolist(),
            "curve": rows_out,
        },
    }
    if out:
        save_es(art, out)
        write_curve(rows_out, curve or os.path.splitext(out)[0] + "-curve.csv")
    return art


def write_curve(rows: Sequence[Mapping[str, Any]], path: str,
                columns: Sequence[str] = CURVE_COLUMNS, plot: Any = None) -> None:
    """A learning curve as CSV (``columns``) and, with matplotlib, PNG (same stem);
    ``plot(rows, ax)`` draws it (default: the CMA-ES curve)."""
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns))
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in columns})
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    (plot or _plot_es_curve)(rows, ax)
    fig.tight_layout()
    fig.savefig(os.path.splitext(path)[0] + ".png", dpi=100)
    plt.close(fig)


def _plot_es_curve(rows: Sequence[Mapping[str, Any]], ax: Any) -> None:
    x = [r["env_steps"] for r in rows]
    ax.plot(x[1:], [r["train_mean"] for r in rows[1:]], label="training mean (generation)")
    ax.plot(x[1:], [r["train_best"] for r in rows[1:]], label="training best (generation)")
    vx = [(a, r["val_T_task_mean"]) for a, r in zip(x, rows, strict=True)
          if r["val_T_task_mean"] == r["val_T_task_mean"]]
    if vx:
        ax.plot(*zip(*vx, strict=True), "o-", label="validation (distribution mean)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("score / μ(T_task) [s]")
    ax.legend(fontsize=8)


# --------------------------------------------------------------------------- files


def _digest(art: Mapping[str, Any]) -> str:
    body = {k: v for k, v in art.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=True).encode()).hexdigest()


def save_es(art: Mapping[str, Any], path: str) -> None:
    """Write an artefact with its SHA-256 (over every other field)."""
    out = {k: v for k, v in art.items() if k != "sha256"}
    out["sha256"] = _digest(out)
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(out, fh, indent=1, sort_keys=True)
    os.replace(tmp, path)


_MAX_BYTES = 1 << 20
_OPTION_NAMES = {"rate_jitter", "reset_while_active", "clamp_at_theta", "tie_break"}


def load_es(path: str) -> dict[str, Any]:
    """Read and validate an ``es-params`` file: JSON only, the hash checked, the
    function rebuilt through :class:`LinearTaskParams` (which rejects unknown outputs,
    features and non-finite numbers) and the ALLIANCE options checked by name."""
    try:
        size = os.path.getsize(path)
    except OSError as exc:
        raise EsError(f"es-params file {path!r}: {exc.strerror}") from None
    if size > _MAX_BYTES:
        raise EsError(f"es-params file {path!r}: {size} bytes, expected at most {_MAX_BYTES}")
    try:
        with open(path, encoding="utf-8") as fh:
            art = json.load(fh)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EsError(f"es-params file {path!r} is not JSON: {exc}") from None
    if not isinstance(art, dict) or art.get("kind") != KIND:
        raise EsError(f"es-params file {path!r}: expected a JSON object with kind {KIND!r}")
    for key in ("function", "alliance_kwargs", "sha256"):
        if key not in art:
            raise EsError(f"es-params file {path!r}: missing field {key!r}")
    if art["sha256"] != _digest(art):
        raise EsError(f"es-params file {path!r}: SHA-256 mismatch (the file was modified)")
    try:
        fn = LinearTaskParams.from_dict(art["function"])
    except ValueError as exc:
        raise EsError(f"es-params file {path!r}: function: {exc}") from None
    if not fn.outputs:
        raise EsError(f"es-params file {path!r}: function has no outputs; expected biases "
                      "for some of 'delay', 'phi', 'psi'")
    kw = art["alliance_kwargs"]
    if not isinstance(kw, dict) or set(kw) - _OPTION_NAMES:
        raise EsError(f"es-params file {path!r}: alliance_kwargs {kw!r}: expected options "
                      f"among {sorted(_OPTION_NAMES)}")
    try:
        AllianceOptions(**kw)
    except (TypeError, ValueError) as exc:
        raise EsError(f"es-params file {path!r}: alliance_kwargs: {exc}") from None
    b = art.get("bounds", {})
    try:
        if not isinstance(b, dict):
            raise TypeError("expected an object")
        TaskParamBounds(**b)
    except (TypeError, ValueError) as exc:
        raise EsError(f"es-params file {path!r}: bounds {b!r}: {exc}") from None
    return art
