"""Hungarian re-assignment at every event — **centralised oracle** (``hungarian-oracle``).

Information model: one planner for the whole team reads the true global state
(``env.unwrapped.oracle_state()``: positions, loads, statuses, phases, task states;
timed tasks: the pooled joint observation, see :mod:`.oracle`) and every robot's
observation (a robot can only be sent to a task held in one of *its* slots, through
its action mask). Robots do not communicate with the planner over the radio.

Events (re-solve): a task published, taken up or completed, a robot's status
changing (fault, stall, recovery, join), a robot starting or finishing a load /
unload (becoming idle), a robot learning or forgetting a task, a robot's base option
changing (reaching its threshold, end of work). Between events every robot keeps its
assignment.

Assignment (``scipy.optimize.linear_sum_assignment``): rows = active robots that are
not loading or unloading (those are **never reassigned**; they keep their task or
base); columns = outstanding tasks, plus one private *base* and one private *idle*
column per robot. Costs:

- robot → task: travel time (lane-route length, :class:`.common.FieldMap`, over the
  robot's current speed limit) plus its load time; timed tasks: the robot's
  remaining work time on the task ((``work_time`` − own progress) / work rate) plus
  ``1e-3 × rank`` (oldest first among equals). Infeasible — the robot does not know the task or its
  free capacity does not hold the basket (its mask) — costs ``BIG`` (never chosen).
- base column: ``base_cost`` + travel time to the nearest base, only when the robot
  may return (at or above its threshold, or any load after the end-of-work flag);
  full robots (no task fits) therefore go to base.
- idle column: ``idle_cost`` > ``base_cost`` ≫ any task cost.

So the solution first assigns as many tasks as possible, then minimises total travel
time; robots left over return to base if they may, else wait. A robot at or above
its threshold keeps collecting while a feasible task is left for it.
Deterministic (no randomness).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.baselines.central import CentralNode
from alliance_marl.policies.baselines.common import BIG, check_observations, env_info
from alliance_marl.policies.baselines.oracle import (
    CentralisedPlanner,
    Plan,
    TeamView,
    plan_action,
)

__all__ = ["HungarianOraclePolicy", "assignment_costs"]


class HungarianOraclePolicy(TeamPolicy):
    """Event-driven optimal re-assignment — **centralised oracle** (global state)."""

    name = "hungarian-oracle"
    centralised = True

    def __init__(self, planner: CentralisedPlanner, *, base_cost: float = 1e5,
                 idle_cost: float = 1e6, central_fails_at: float | None = None) -> None:
        if not 0 < base_cost < idle_cost < BIG:
            raise ValueError(f"hungarian: expected 0 < base_cost ({base_cost}) < idle_cost "
                             f"({idle_cost}) < {BIG}")
        self.planner = planner
        self.info = planner.info
        self.possible_agents = list(self.info.agents)
        self.base_cost = float(base_cost)
        self.idle_cost = float(idle_cost)
        self.central = CentralNode(central_fails_at)
        self.reset()

    @classmethod
    def from_env(cls, env: Any, *, seed: int | None = None, base_cost: float = 1e5,
                 idle_cost: float = 1e6, central_fails_at: float | None = None
                 ) -> HungarianOraclePolicy:
        """Build from the env (``possible_agents``, spaces, ``unwrapped.config`` and
        ``unwrapped.oracle_state``); act on that env's observations. ``seed`` is
        accepted for a uniform interface (deterministic). Task mode only.
        ``central_fails_at`` [s]: the solver's host fails then (:mod:`.central`)."""
        info = env_info(env, "hungarian")
        return cls(CentralisedPlanner(env, info, "hungarian"), base_cost=base_cost,
                   idle_cost=idle_cost, central_fails_at=central_fails_at)

    def reset(self, seed: int | None = None) -> None:
        self.plans: list[Plan] = [None] * len(self.possible_agents)
        self._sig: tuple | None = None
        self.n_solves = 0
        self.last_assignment: dict[int, Plan] = {}

    def act(self, observations: Mapping[str, Any]) -> dict[str, int]:
        check_observations(observations, self.possible_agents, "hungarian")
        view = self.planner.view(observations)
        ns, nav = self.info.n_slots, self.info.navigation
        if not self.central.alive(view.t):
            fb = self.central.fallback
            return {a: plan_action(view, r, self._set_plan(r, fb(view, r, self.plans[r], ns,
                                                                 observations[a])), ns)
                    for r, a in enumerate(self.possible_agents) if a in observations}
        sig = view.signature(ns, nav)
        if sig != self._sig:
            self._sig = sig
            self._solve(view)
        return {a: plan_action(view, r, self.plans[r], ns)
                for r, a in enumerate(self.possible_agents) if a in observations}

    def _set_plan(self, r: int, plan: Plan) -> Plan:
        self.plans[r] = plan
        return plan

    # ------------------------------------------------------------------ solving
    def _solve(self, view: TeamView) -> None:
        self.n_solves += 1
        n = len(self.possible_agents)
        for r in range(n):
            if not view.active[r]:
                self.plans[r] = None
            elif view.busy[r]:  # never reassign a loading / unloading robot
                tid = int(view.target_id[r])
                self.plans[r] = (("task", tid) if view.loading[r] else
                                 ("base", tid)) if tid >= 0 else None
        rows = [r for r in range(n) if view.active[r] and not view.busy[r]]
        if not rows:
            return
        cost, bases = assignment_costs(self.planner, view, rows, self.base_cost,
                                       self.idle_cost)
        try:
            from scipy.optimize import linear_sum_assignment
        except ImportError as exc:  # pragma: no cover - depends on extras
            raise ImportError("the hungarian baseline needs scipy: "
                              "pip install 'alliance_marl[eval]'") from exc
        ri, ci = linear_sum_assignment(cost)
        w = len(view.waiting)
        out: dict[int, Plan] = {}
        for i, c in zip(ri.tolist(), ci.tolist(), strict=True):
            r = rows[i]
            if cost[i, c] >= BIG:
                plan: Plan = None
            elif c < w:
                plan = ("task", view.waiting[c])
            elif c < w + len(rows) and bases[i] >= 0:
                plan = ("base", bases[i])
            else:
                plan = None
            self.plans[r] = plan
            out[r] = plan
        self.last_assignment = out

    def record(self) -> dict[str, Any]:
        return {"policy": self.name, "information": "centralised-oracle",
                "base_cost": self.base_cost, "idle_cost": self.idle_cost,
                "central_node": self.central.record()}


def assignment_costs(planner: CentralisedPlanner, view: TeamView, rows: list[int],
                     base_cost: float, idle_cost: float) -> tuple[np.ndarray, list[int]]:
    """The cost matrix ``(len(rows), W + 2 len(rows))`` of the module docstring and the
    nearest base per row (-1 where the robot may not return)."""
    info = planner.info
    w, m = len(view.waiting), len(rows)
    cost = np.full((m, w + 2 * m), BIG)
    bases: list[int] = []
    wait = np.asarray(view.waiting, dtype=np.int64)
    for i, r in enumerate(rows):
        if w:
            ok = np.array([view.fits(r, int(j), info.navigation) for j in wait])
            if info.navigation:
                tt = planner.travel(view, r, view.xy[r][None, :], view.task_xy[wait])
                c = tt + info.load_time[r]
            else:
                rem = np.array([planner.remaining_work(view, r, int(j)) for j in wait])
                c = rem + 1e-3 * np.arange(w)
            cost[i, :w] = np.where(ok, c, BIG)
        if info.navigation and view.base_ok(r, info.n_slots):
            b, tb = planner.nearest_base(view, r, view.xy[r])
            cost[i, w + i] = base_cost + tb
            bases.append(b)
        else:
            bases.append(-1)
        cost[i, w + m + i] = idle_cost
    return cost, bases
