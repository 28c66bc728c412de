"""The central node of the centralised baselines, and what robots do when it fails.

``hungarian-oracle`` and ``auction-centralised`` compute every assignment on one
computer. Here that computer is a **base station at base 0** (``host``): it reads the
global state and tells each robot its plan. Nothing else in the team can take its
role, so it is a single point of failure; the decentralised policies (ALLIANCE and its
variants, ``greedy``, ``random``) have no such node.

``central_fails_at`` [s] (a policy argument; the ``central-fails`` condition of
``compare`` sets it to 300 s) kills the node at that sim time. From then on no plan
is computed or changed. Each robot does what a fielded robot with a lost server link
does by default:

1. it carries out the last plan it was given (a basket it was sent to, while that
   basket is still in its task slots; a base trip, until it has unloaded);
2. then, if it carries any load and its own action mask allows a base, it drives to
   the nearest base (its own ``bases`` distances) and unloads there;
3. then it waits (idle) for the server to return, which it does not in an episode.

Baskets published or left unassigned after the failure are therefore never
collected, and the rows show it as F_ratio below 100 %. Robots are not hurt: the env
sees no fault, and a robot's own failure is a separate condition (``one-fails``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import B_DIST
from alliance_marl.policies.baselines.oracle import Plan, TeamView

__all__ = ["CentralNode", "CENTRAL_HOST"]

CENTRAL_HOST = "base 0"
"""Where the centralised baselines' planner runs."""


@dataclass
class CentralNode:
    """The planner's host and its failure time [s] (``None``: never fails)."""

    fails_at: float | None = None
    host: str = CENTRAL_HOST

    def __post_init__(self) -> None:
        if self.fails_at is not None:
            v = self.fails_at
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v >= 0):
                raise ValueError(f"central_fails_at = {v!r}: expected a time >= 0 [s] or None")
            self.fails_at = float(v)

    def alive(self, t: float) -> bool:
        return self.fails_at is None or t < self.fails_at

    def fallback(self, view: TeamView, r: int, plan: Plan, n_slots: int,
                 obs: Any) -> Plan:
        """Robot ``r``'s plan after the node failed (see the module docstring)."""
        if plan is not None:
            kind, x = plan
            if kind == "task" and x in view.slots[r]:
                return plan
            if kind == "base" and view.load[r] > 0:
                return plan
        if view.load[r] > 0 and view.base_ok(r, n_slots):
            bases = obs["bases"]
            if len(bases):
                return ("base", int(np.argmin(bases[:, B_DIST])))
        return None

    def record(self) -> dict[str, Any]:
        return {"host": self.host, "fails_at": self.fails_at}
