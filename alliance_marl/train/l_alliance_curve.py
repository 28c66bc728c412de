"""L-ALLIANCE's learning curve: validation μ(T_task) against learning missions.

L-ALLIANCE learns from the task times it monitors while it works, so its training
budget is missions. This runs one L-ALLIANCE team through missions on seeds
``learn_seed, learn_seed + 1, ...`` (as the experiments' learning phase does,
:func:`~alliance_marl.policies.l_alliance.policy.learn_over_missions`) and, after
each count in ``missions``, starts fresh teams from the statistics learned so far on
the validation seeds (5000, 5001, ...; disjoint from the learning and the held-out
seeds). Hand-set ``alliance`` on the same validation seeds is the reference line::

    alliance-marl train l-alliance-curve --preset hetero-speed-capacity \\
        --estimator regression --missions 0 1 2 3 5 8 --val-seeds 4 --out curve.csv

Columns: :data:`COLUMNS`; a PNG beside the CSV when matplotlib imports.
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["COLUMNS", "l_alliance_curve", "VAL_SEED0"]

COLUMNS = ("missions", "env_steps", "val_T_task_mean", "val_F_ratio",
           "alliance_T_task_mean")
VAL_SEED0 = 5000


def l_alliance_curve(preset: str = "hetero-speed-capacity",
                     missions: Sequence[int] = (0, 1, 2, 3, 5, 8), val_seeds: int = 4,
                     learn_seed: int = 1000, overrides: Mapping[str, Any] | None = None,
                     out: str | None = None, progress: bool = True, batch: bool = True,
                     **kw: Any) -> list[dict[str, Any]]:
    """The curve rows (see the module docstring); ``kw``: L-ALLIANCE options (e.g.
    ``estimator="regression"``). Written to ``out`` (CSV and PNG) if given. ``batch``:
    the validation episodes of a point (and the reference's) run as one vector env
    (:func:`~alliance_marl.policies.rollout.run_episodes`; the same rows); the learning
    missions run one after the other, each learning from the last."""
    from alliance_marl.envs.factory import make_env
    from alliance_marl.policies.l_alliance.policy import L_ALLIANCE_PRESET, LAlliancePolicy
    from alliance_marl.policies.rollout import run_episode, run_episodes

    ms = sorted({int(m) for m in missions})
    if not ms or ms[0] < 0:
        raise ValueError(f"missions = {list(missions)!r}: expected counts >= 0")
    if not (isinstance(val_seeds, int) and val_seeds >= 1):
        raise ValueError(f"val_seeds = {val_seeds!r}: expected an integer >= 1")
    kw = {**L_ALLIANCE_PRESET, **kw}
    ov = dict(overrides or {})
    seeds = list(range(VAL_SEED0, VAL_SEED0 + val_seeds))
    def env():
        return make_env("orchard_v0", preset, ov)

    def validate(policy):
        return run_episodes(policy, seeds, "orchard_v0", preset, ov, batch=batch)

    ref = [m["T_task_mean"] for m in validate("alliance")]
    learner = LAlliancePolicy.from_env(env(), **kw)
    done = steps = 0
    rows: list[dict[str, Any]] = []
    for n in ms:
        while done < n:  # one team learns over missions learn_seed, learn_seed + 1, ...
            steps += run_episode(learner, env=env(), seed=learn_seed + done)["steps"]
            done += 1
        stats = learner.stats()
        val = validate(lambda e, st=stats: LAlliancePolicy.from_env(
            e, stats=copy.deepcopy(st), **kw))
        tt = [m["T_task_mean"] for m in val]
        fr = [m["F_ratio"] for m in val]
        rows.append({"missions": n, "env_steps": steps,
                     "val_T_task_mean": float(np.nanmean(tt)), "val_F_ratio": float(np.mean(fr)),
                     "alliance_T_task_mean": float(np.nanmean(ref))})
        if progress:
            print(f"[l-alliance curve] {n} missions ({steps} env steps): validation "
                  f"mu(T_task) {rows[-1]['val_T_task_mean']:.2f} s (alliance "
                  f"{rows[-1]['alliance_T_task_mean']:.2f} s)", file=sys.stderr, flush=True)
    if out:
        from alliance_marl.train.es_params import write_curve

        write_curve(rows, out, COLUMNS, _plot)
    return rows


def _plot(rows: Sequence[Mapping[str, Any]], ax: Any) -> None:
    x = [r["missions"] for r in rows]
    ax.plot(x, [r["val_T_task_mean"] for r in rows], "o-", label="L-ALLIANCE (validation)")
    ax.plot(x, [r["alliance_T_task_mean"] for r in rows], "--", label="alliance (same seeds)")
    ax.set_xlabel("learning missions")
    ax.set_ylabel("μ(T_task) [s]")
    ax.legend(fontsize=8)
