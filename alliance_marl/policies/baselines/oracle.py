"""The team view of the centralised baselines: global state plus every robot's slots.

Orchard: the true world state from ``env.unwrapped.oracle_state()`` (positions,
loads, statuses, phases, task states) — an oracle, not something the robots sense.
A robot can still only be sent to a task through one of *its* task slots, so the
view also keeps each robot's ``{task id: slot}`` and action mask from the joint
observation.

Timed tasks: ``oracle_state()`` of ``timed_tasks_v0`` (statuses, work rates, true
task states, every robot's progress on every task). An env without it falls back
to the **joint observation** (every robot's own status, work rate, task slots and
progress pooled; outstanding = the union of the robots' known tasks): still
centralised, but without information that no robot has.

In the timed-task view ``v`` is the robot's work-rate factor (1 at full rate), so
remaining work time = (``work_time`` − progress) / ``v``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import (
    PHASE_LOADING,
    PHASE_UNLOADING,
    S_SPEED_LIMIT,
    S_STATUS,
    STATUS_ACTIVE,
    T_PROGRESS,
    TARGET_BASE,
)
from alliance_marl.policies.baselines.common import EnvInfo, slot_ids

__all__ = ["TeamView", "Plan", "team_view", "plan_action", "ORACLE_WAITING", "ORACLE_LOADING"]

ORACLE_WAITING, ORACLE_LOADING = 1, 2  # oracle_state()["task_state"] values

Plan = tuple[str, int] | None
"""A robot's plan: ``("task", id)``, ``("base", b)`` or ``None`` (idle)."""


@dataclass
class TeamView:
    """One step's view for a centralised planner. Robot arrays are ``(R,)`` in
    ``possible_agents`` order; task arrays are indexed by task id."""

    t: float
    active: np.ndarray  # bool: can act
    busy: np.ndarray  # bool: loading / unloading (never reassigned)
    loading: np.ndarray  # bool: loading (subset of busy)
    busy_left: np.ndarray  # [s]
    returning: np.ndarray  # bool: the env's current target is a base
    target_id: np.ndarray  # int
    xy: np.ndarray  # (R, 2) [m] (zeros without navigation)
    v: np.ndarray  # [m/s]
    load: np.ndarray
    capacity: np.ndarray
    threshold: np.ndarray
    waiting: list[int]  # outstanding task ids, ascending (not being loaded)
    task_xy: np.ndarray  # (N, 2) [m]
    task_amount: np.ndarray  # (N,)
    base_xy: np.ndarray  # (B, 2) [m]
    slots: list[dict[int, int]]  # per robot: {task id: slot}
    masks: list[np.ndarray]  # per robot: action mask
    progress: list[dict[int, float]]  # per robot: own work on each known task [s] (timed)

    def base_ok(self, r: int, n_slots: int) -> bool:
        m = self.masks[r]
        return bool(m[1 + n_slots:].any())

    def fits(self, r: int, j: int, navigation: bool) -> bool:
        """Can robot ``r`` be sent to task ``j`` now (known to it, mask allows it)?
        Timed tasks: known is enough (the thesis model closes windows briefly)."""
        k = self.slots[r].get(j)
        if k is None:
            return False
        return bool(self.masks[r][1 + k]) if navigation else True

    def signature(self, n_slots: int, navigation: bool) -> tuple:
        """Changes exactly at the planner's events: a task published or taken up or
        completed, a robot's status or busy state changing (a robot becoming idle),
        a robot learning or forgetting a task, a robot's base option changing."""
        known = tuple(tuple(sorted(s)) for s in self.slots)
        base = tuple(bool(m[1 + n_slots:].any()) for m in self.masks) if navigation else ()
        return (tuple(self.active.tolist()), tuple(self.busy.tolist()), tuple(self.waiting),
                known, base)


def team_view(info: EnvInfo, observations: Mapping[str, Any], oracle: Any | None) -> TeamView:
    """Build the view from the joint observation and ``oracle_state`` (a callable, or
    ``None`` for the joint-observation fallback of the timed-task env)."""
    n = len(info.agents)
    obs = [observations[a] for a in info.agents]
    slots = [slot_ids(o["tasks"]) for o in obs]
    masks = [o["action_mask"] for o in obs]
    t = float(obs[0]["time"][0])
    if oracle is not None and info.navigation:  # orchard, oracle
        st = oracle()
        idx = list(info.index)
        if idx == list(range(len(st["robot_status"]))):
            def pick(a: Any) -> np.ndarray:
                return a
        else:
            def pick(a: Any) -> np.ndarray:
                return np.asarray(a)[idx]
        phase, status = pick(st["robot_phase"]), pick(st["robot_status"])
        waiting = np.flatnonzero(st["task_state"] == ORACLE_WAITING).tolist()
        return TeamView(
            t=float(st["time"]), active=status == STATUS_ACTIVE,
            busy=(phase == PHASE_LOADING) | (phase == PHASE_UNLOADING),
            loading=phase == PHASE_LOADING, busy_left=pick(st["robot_busy_left"]),
            returning=pick(st["robot_target_kind"]) == TARGET_BASE,
            target_id=pick(st["robot_target_id"]).astype(np.int64),
            xy=pick(st["robot_xy"]), v=pick(st["robot_v_max"]), load=pick(st["robot_load"]),
            capacity=pick(st["robot_capacity"]), threshold=pick(st["robot_threshold"]),
            waiting=waiting, task_xy=st["task_xy"], task_amount=st["task_amount"],
            base_xy=np.asarray(st["base_xy"]).reshape(-1, 2),
            slots=slots, masks=masks, progress=[{} for _ in range(n)])
    z = np.zeros(n)
    if oracle is not None:  # timed tasks, oracle
        st = oracle()
        idx = list(info.index)
        status = np.asarray(st["robot_status"])[idx]
        waiting = np.flatnonzero(np.asarray(st["task_state"]) == ORACLE_WAITING).tolist()
        prog = np.asarray(st["task_progress"])[idx]
        progress = [{j: float(prog[i, j]) for j in waiting} for i in range(n)]
        rate = np.asarray(st["robot_work_rate"], dtype=np.float64)[idx]
        t = float(st["time"])
    else:  # joint observation only
        status = np.array([int(o["self"][S_STATUS]) for o in obs])
        waiting = sorted(set().union(*[set(s) for s in slots])) if slots else []
        progress = [{j: float(o["tasks"][k, T_PROGRESS]) for j, k in s.items()}
                    for o, s in zip(obs, slots, strict=True)]
        rate = np.array([float(o["self"][S_SPEED_LIMIT]) for o in obs])
    nt = (max(waiting) + 1) if waiting else 0
    return TeamView(
        t=t, active=status == STATUS_ACTIVE, busy=np.zeros(n, bool), loading=np.zeros(n, bool),
        busy_left=z, returning=np.zeros(n, bool), target_id=np.full(n, -1),
        xy=np.zeros((n, 2)), v=rate, load=z, capacity=np.full(n, np.inf),
        threshold=np.full(n, np.inf), waiting=waiting, task_xy=np.zeros((nt, 2)),
        task_amount=np.ones(nt), base_xy=np.zeros((0, 2)), slots=slots, masks=masks,
        progress=progress)


def plan_action(view: TeamView, r: int, plan: Plan, n_slots: int) -> int:
    """The target for robot ``r`` carrying out ``plan``: the plan's slot or base if the
    robot's mask allows it now, else idle (0)."""
    if plan is None or not view.active[r] or view.busy[r]:
        return 0
    kind, x = plan
    if kind == "task":
        k = view.slots[r].get(x)
        a = -1 if k is None else 1 + k
    else:
        a = 1 + n_slots + x
    return a if a > 0 and view.masks[r][a] else 0


class CentralisedPlanner:
    """Shared plumbing of the centralised baselines: the env surface, the oracle and
    travel-time estimates (lane-route length / the robot's current speed limit)."""

    def __init__(self, env: Any, info: EnvInfo, who: str) -> None:
        self.info = info
        self.oracle = getattr(env.unwrapped, "oracle_state", None)
        if self.oracle is None and info.navigation:
            raise ValueError(f"{who}: the env has no unwrapped.oracle_state(); the "
                             "centralised baselines need the global state")

    def remaining_work(self, view: TeamView, r: int, j: int) -> float:
        """Timed tasks: robot ``r``'s remaining work time on ``j`` at its rate [s]."""
        rem = max(float(self.info.work_time[r]) - view.progress[r].get(j, 0.0), 0.0)
        return rem / max(float(view.v[r]), 1e-6)

    def view(self, observations: Mapping[str, Any]) -> TeamView:
        missing = [a for a in self.info.agents if a not in observations]
        if missing:
            raise KeyError(f"centralised planner: observations missing for {missing}; a "
                           "centralised policy plans for the whole team at once")
        return team_view(self.info, observations, self.oracle)

    def travel(self, view: TeamView, r: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Travel time of robot ``r`` from ``src (..., 2)`` to ``dst (..., 2)`` [s]."""
        if not self.info.navigation:
            return np.zeros(np.broadcast_shapes(np.shape(src)[:-1], np.shape(dst)[:-1]))
        v = max(float(view.v[r]), 1e-6)
        return self.info.field.route_length(src, dst) / v

    def nearest_base(self, view: TeamView, r: int, src: np.ndarray) -> tuple[int, float]:
        """``(base, travel time)`` of the base nearest to ``src`` for robot ``r``."""
        d = self.travel(view, r, np.asarray(src)[None, :], view.base_xy)
        b = int(np.argmin(d))
        return b, float(d[b])
