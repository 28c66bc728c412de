"""Evaluation helpers of the training entry points: held-out seeds, policies by
name (``rl-params:PATH`` / ``marl:PATH`` resolved here), per-policy means with 95 %
confidence intervals."""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.train.tuning_env import TRAIN_SEED_LIMIT

__all__ = ["held_out_seeds", "make_named_policy", "evaluate_policies", "baseline_spec"]


def held_out_seeds(seeds: int | Sequence[int]) -> list[int]:
    """``n`` → ``[10000, ..., 10000 + n - 1]``; a list is checked to be held out."""
    if isinstance(seeds, (int, np.integer)):
        return list(range(TRAIN_SEED_LIMIT, TRAIN_SEED_LIMIT + int(seeds)))
    out = [int(s) for s in seeds]
    bad = [s for s in out if s < TRAIN_SEED_LIMIT]
    if bad:
        raise ValueError(f"evaluation seeds {bad} are below {TRAIN_SEED_LIMIT}, the range "
                         "training draws from; use held-out seeds >= 10000")
    return out


def make_named_policy(name: str, env: Any, **kw: Any):
    """A registry policy, resolving ``rl-params[:PATH]`` / ``marl[:PATH]`` here so that
    evaluation works before the registry dispatches ``name:PATH`` itself."""
    from alliance_marl.train.policies import FACTORIES

    base, sep, arg = name.partition(":")
    if base in FACTORIES:
        return FACTORIES[base](env, path=arg or None, **kw)
    from alliance_marl.policies.registry import make_policy

    return make_policy(name, env, **kw)


def evaluate_policies(policies: Sequence[str] | Mapping[str, Any], env: str,
                      preset: str | None, overrides: Mapping[str, Any] | None,
                      seeds: Sequence[int],
                      metrics: Sequence[str] = ("T_task_mean", "F_ratio", "picker_wait_total",
                                                "T_mission"),
                      progress: bool = False) -> dict[str, Any]:
    """Run each policy on each held-out seed; per policy the mean, 95 % CI
    half-width and n of each metric (``mean_ci``), plus the per-seed values.

    ``policies``: registry names (``rl-params:PATH`` allowed), or a mapping label →
    name or ``(name, kwargs)``."""
    from alliance_marl.envs.factory import make_env
    from alliance_marl.policies.rollout import run_episode
    from alliance_marl.util.stats import mean_ci

    seeds = held_out_seeds(list(seeds))
    if not isinstance(policies, Mapping):
        policies = {_short(p): p for p in policies}
    out: dict[str, Any] = {"seeds": list(seeds), "env_id": env, "preset": preset,
                           "overrides": dict(overrides or {}), "policies": {}}
    for label, spec in policies.items():
        name, kw = (spec, {}) if isinstance(spec, str) else (spec[0], dict(spec[1]))
        rows = []
        t0 = time.perf_counter()
        for s in seeds:
            e = make_env(env, preset, overrides)
            pol = make_named_policy(name, e, **kw)
            rows.append(run_episode(pol, env=e, seed=s))
        res: dict[str, Any] = {"policy": _short(name),
                               "kwargs": {k: v for k, v in kw.items()
                                          if isinstance(v, (bool, int, float, str))}}
        for m in metrics:
            vals = [float(r[m]) for r in rows]
            mu, hw, n = mean_ci(vals)
            res[m] = {"mean": mu, "ci95": hw, "n": n, "values": vals}
        out["policies"][label] = res
        if progress:
            tt = res["T_task_mean"]
            print(f"[eval] {label}: T_task_mean {tt['mean']:.2f} ± "
                  f"{_nan0(tt['ci95']):.2f} s, F_ratio {res['F_ratio']['mean']:.1f} % "
                  f"({len(seeds)} held-out seeds, {time.perf_counter() - t0:.0f} s)",
                  file=sys.stderr, flush=True)
    return out


def baseline_spec(tuning: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """The untrained reference of a tuning config: ALLIANCE with its base
    parameters and options (= the registry's ``alliance`` for default bases)."""
    from alliance_marl.train.tuning_env import alliance_options

    kw = {**alliance_options(tuning.get("alliance_kwargs")),
          **{k: v for k, v in dict(tuning.get("base_params") or {}).items() if v is not None}}
    return "alliance", kw


def _short(name: str) -> str:
    base, sep, arg = name.partition(":")
    return base if sep else name


def _nan0(x: float) -> float:
    return 0.0 if x is None or (isinstance(x, float) and math.isnan(x)) else x


def default_out(kind: str, env: str, seed: int, directory: str | None = None) -> str:
    name = f"{kind}-{env}-s{seed}.npz"
    return os.path.join(directory, name) if directory else name
