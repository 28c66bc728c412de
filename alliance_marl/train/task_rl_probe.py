"""How much each per-task multiplier of ``rl-params`` v2 can move the team: fixed row
rules played through the same event-driven team (:class:`~.task_rl.EventTeam`).

A rule maps one valid row of a robot's decision input (features divided by
:data:`~.task_rl.ROW_SCALES`) to the three exponents (delay, φ, ψ) in ``[-1, 1]``
(multiplier ``max_factor ** a``, 4 by default); ``zero`` is ``alliance-eta``. The
table shows which parameters a learner can use to change μ(T_task) at all::

    python -m alliance_marl.train.task_rl_probe --seeds 8 [--reset-while-active]

Validation seeds (5000, 5001, ...), the default orchard, no faults.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

import numpy as np

from alliance_marl.policies.alliance.task_params import FEATURE_INDEX

__all__ = ["RULES", "RuleActor", "probe"]

_C, _R = FEATURE_INDEX["claimed"], FEATURE_INDEX["is_return"]
RULES: dict[str, Callable[[np.ndarray], tuple[float, float, float]]] = {
    "zero": lambda r: (0.0, 0.0, 0.0),
    "delay/4": lambda r: (-1.0, 0.0, 0.0),
    "delay*4": lambda r: (1.0, 0.0, 0.0),
    "claimed: delay*4": lambda r: (1.0 if r[_C] > 0.5 else 0.0, 0.0, 0.0),
    "return: delay/4": lambda r: (-1.0 if r[_R] > 0.5 else 0.0, 0.0, 0.0),
    "phi/4": lambda r: (0.0, -1.0, 0.0),
    "phi*4": lambda r: (0.0, 1.0, 0.0),
    "psi/4": lambda r: (0.0, 0.0, -1.0),
    "psi*4": lambda r: (0.0, 0.0, 1.0),
}
"""The probed rules (row -> exponents)."""


class RuleActor:
    """A row rule in the shape of :class:`~.nets.RowActor` (``in_dim``, ``out_dim``,
    ``act``)."""

    def __init__(self, rule: Callable[[np.ndarray], Sequence[float]], n_rows: int,
                 n_cols: int, n_out: int = 3) -> None:
        self.rule, self.n_rows, self.n_cols, self.n_out = rule, n_rows, n_cols, n_out
        self.in_dim = 1 + n_rows * n_cols
        self.out_dim = n_rows * n_out

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.in_dim)
        out = np.zeros((len(x), self.n_rows, self.n_out))
        for b, xb in enumerate(x):
            rows = xb[1:].reshape(self.n_rows, self.n_cols)
            for r in np.flatnonzero(rows[:, -1] > 0.5):
                out[b, r] = self.rule(rows[r])
        return out.reshape(len(x), -1)


def probe(rules: Sequence[str] = tuple(RULES), seeds: Sequence[int] = range(5000, 5008),
          reset_while_active: bool = False) -> dict[str, list[float]]:
    """``T_task_mean`` per seed of each rule."""
    from alliance_marl.envs.factory import make_env
    from alliance_marl.policies.rollout import run_episode
    from alliance_marl.train.policies import RLTaskParamsPolicy
    from alliance_marl.train.task_rl import EventTeam

    probe_team = EventTeam(make_env("orchard_v0", None, {}),
                           alliance_kwargs={"reset_while_active": reset_while_active})
    opts, lay = probe_team.options, probe_team.layout
    out: dict[str, list[float]] = {}
    for name in rules:
        vals = []
        for s in seeds:
            e = make_env("orchard_v0", None, {})
            pol = RLTaskParamsPolicy(e, actor=RuleActor(RULES[name], lay.n_rows, lay.n_cols),
                                     options=opts)
            vals.append(float(run_episode(pol, env=e, seed=int(s))["T_task_mean"]))
        out[name] = vals
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m alliance_marl.train.task_rl_probe")
    ap.add_argument("--seeds", type=int, default=8, help="validation seeds from 5000")
    ap.add_argument("--reset-while-active", action="store_true")
    ap.add_argument("--rules", nargs="+", default=list(RULES), choices=list(RULES))
    args = ap.parse_args(argv)
    res = probe(args.rules, range(5000, 5000 + args.seeds), args.reset_while_active)
    base = np.array(res.get("zero", next(iter(res.values()))))
    print("| rule | mu(T_task) [s] | paired vs zero [s] |")
    print("|---|---|---|")
    for name, v in res.items():
        d = np.array(v) - base
        hw = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
        print(f"| {name} | {np.mean(v):.2f} | {d.mean():+.2f} ± {hw:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
