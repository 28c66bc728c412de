"""Black-box tuning of constant ALLIANCE parameters — the "tuned constants" control.

:func:`tune_constants` searches constant multipliers (the same log-scaled
``[-1, 1]`` parametrisation as the RL action, :class:`ParamSpec`) with Optuna's TPE
sampler. Each trial runs ALLIANCE with those constants on the **training** seeds
(below 10 000) and scores the mean of ``objective`` (default ``T_task_mean``); a
trial whose F_ratio falls below 100 % on any seed gets ``penalty`` added. The best
parameters are returned and written as JSON::

    {"kind": "tuned-constants", "params": {"phi": ..., ...}, "alliance_kwargs": {...},
     "objective": "T_task_mean", "value": ..., "trials": [...], "config": {...}}

A trial of 4 or more seeds (:data:`alliance_marl.util.jobs.GROUP_MIN`) runs them as one
vector env when its compiled batch step can run the config (``batch``, the default:
:func:`alliance_marl.policies.rollout.run_job_group`; the same scores as one episode at
a time).

Use them with ``make_policy("alliance", env, **tuned_alliance_kwargs(path))``.
Optuna is part of the ``train`` extra and imported only here.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.train.param_actions import DEFAULT_NAMES, ParamSpec
from alliance_marl.train.tuning_env import TRAIN_SEED_LIMIT, alliance_options

__all__ = ["tune_constants", "tuned_alliance_kwargs", "load_tuned"]


def _optuna():
    try:
        import optuna
    except ImportError as exc:
        raise ImportError("static tuning needs Optuna: pip install 'alliance_marl[train]' "
                          "(or pip install optuna)") from exc
    return optuna


def tune_constants(env: str = "orchard_v0", preset: str | None = None,
                   overrides: Mapping[str, Any] | None = None, *, n_trials: int = 20,
                   seeds: Sequence[int] = (0, 1, 2),
                   params: Sequence[str] = DEFAULT_NAMES,
                   max_factor: float | Mapping[str, float] = 4.0,
                   base_params: Mapping[str, Any] | None = None,
                   alliance_kwargs: Mapping[str, Any] | None = None,
                   objective: str = "T_task_mean", penalty: float = 1000.0,
                   seed: int = 0, out: str | None = None, workers: int = 1,
                   backend: str = "local", progress: bool = True,
                   batch: bool = True) -> dict[str, Any]:
    """Optuna search over constant parameters (see the module docstring); returns the
    result dict (also written to ``out`` as JSON when given). The first trial is the
    hand-set setting (all multipliers 1)."""
    optuna = _optuna()
    from alliance_marl.envs.factory import DEFAULT_PRESETS
    from alliance_marl.policies.rollout import grouping, run_job
    from alliance_marl.util.jobs import run_jobs

    seeds = [int(s) for s in seeds]
    bad = [s for s in seeds if not 0 <= s < TRAIN_SEED_LIMIT]
    if bad:
        raise ValueError(f"tuning seeds {bad}: expected training seeds in [0, "
                         f"{TRAIN_SEED_LIMIT}); seeds from {TRAIN_SEED_LIMIT} are held out")
    if "return_fast" in params:
        raise ValueError("static tuning of return_fast is not supported (it is a per-task "
                         "override); tune the other parameters")
    spec = ParamSpec(params, max_factor, base_params)
    preset = preset or DEFAULT_PRESETS[env]
    opts = alliance_options(alliance_kwargs)
    base = {k: v for k, v in spec.base.items() if v is not None}
    trials: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def evaluate(values: dict[str, float]) -> tuple[float, dict[str, Any]]:
        kw = {**opts, **base, **values}
        jobs = [{"experiment": "tuning", "condition": "", "policy": "alliance", "seed": s,
                 "env_id": env, "preset": preset, "overrides": dict(overrides or {}),
                 "columns": {}, "policy_kwargs": kw} for s in seeds]
        rows = run_jobs(jobs, run_job, workers, backend, desc="tuning", **grouping(batch))
        vals = [float(r[objective]) for r in rows]
        fr = [float(r["F_ratio"]) for r in rows]
        score = float(np.mean(vals)) if all(math.isfinite(v) for v in vals) else penalty
        if min(fr) < 100.0:
            score += penalty
        return score, {"per_seed": vals, "F_ratio": fr}

    def obj(trial: Any) -> float:
        a = np.array([trial.suggest_float(n, -1.0, 1.0) for n in spec.names])
        values = spec.values(a)
        score, extra = evaluate(values)
        trials.append({"number": trial.number, "action": a.tolist(), "params": values,
                       "value": score, **extra})
        if progress:
            best = min(t["value"] for t in trials)
            print(f"[tune] trial {trial.number + 1}/{n_trials}: {objective} {score:.3f} "
                  f"(best {best:.3f}), {time.perf_counter() - t0:.0f} s", file=sys.stderr,
                  flush=True)
        return score

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=seed))
    study.enqueue_trial(dict.fromkeys(spec.names, 0.0))
    study.optimize(obj, n_trials=int(n_trials))
    best = min(trials, key=lambda t: t["value"])
    from alliance_marl import __version__

    result = {
        "kind": "tuned-constants", "objective": objective, "value": best["value"],
        "params": best["params"], "action": best["action"],
        "alliance_kwargs": {**opts, **base, **best["params"]},
        "hand_set_value": trials[0]["value"], "trials": trials,
        "config": {"env_id": env, "preset": preset, "overrides": dict(overrides or {}),
                   "seeds": seeds, "n_trials": int(n_trials), "spec": spec.as_dict(),
                   "sampler": "TPE", "sampler_seed": seed, "penalty": penalty},
        "package_version": __version__,
        "wall_time_s": round(time.perf_counter() - t0, 1),
    }
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=1, default=_json_default)
    return result


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {x!r}")


def load_tuned(path: str) -> dict[str, Any]:
    """Read a tuned-constants JSON file (plain JSON; nothing is executed)."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a tuned-constants file (not JSON text: "
                         f"{type(exc).__name__})") from None
    if not isinstance(data, dict) or data.get("kind") != "tuned-constants":
        raise ValueError(f"{path}: not a tuned-constants file (kind = "
                         f"{data.get('kind') if isinstance(data, dict) else None!r})")
    if not isinstance(data.get("alliance_kwargs"), dict):
        raise ValueError(f"{path}: tuned-constants file without an 'alliance_kwargs' "
                         "mapping (the parameters to run ALLIANCE with)")
    return data


def tuned_alliance_kwargs(path: str) -> dict[str, Any]:
    """Keyword arguments for the registry's ``alliance`` policy from a tuned file."""
    from dataclasses import fields

    from alliance_marl.policies.alliance.options import AllianceOptions
    from alliance_marl.policies.alliance.params import DEFAULTS

    kw = dict(load_tuned(path)["alliance_kwargs"])
    valid = set(DEFAULTS) | {f.name for f in fields(AllianceOptions)}
    bad = sorted(set(kw) - valid)
    if bad:
        raise ValueError(f"{path}: unknown ALLIANCE arguments {bad}")
    return kw
