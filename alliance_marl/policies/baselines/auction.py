"""Sequential single-item auction — **centralised** (``auction-centralised``).

Gerkey & Matarić's "Sold!"/MURDOCH scheme, with the auctioneer and the bidders'
cost estimates run centrally: the env's radio carries only ACTIVATED / FINISHED
messages, so bids and awards cannot travel over it. The auctioneer reads the true
global state (``env.unwrapped.oracle_state()``; timed tasks: the pooled joint
observation, see :mod:`.oracle`) and every robot's observation (a robot can only be
sent to a task in one of *its* slots).

Auctions: every outstanding task that is not awarded is auctioned, one at a time in
publication order (task id), at every step until it is sold — normally on the step
after its publication, once robots know it. Bidders: active robots that know the
task. A robot's bid is its estimated completion time of the task appended to its
queue of awarded tasks: finish the current load/unload (``busy_left``) or the base
trip it is on, then each queued task in order (lane-route travel at its speed limit
+ load time), with a base trip (travel + unload time) inserted wherever the next
basket would not fit; a plan that needs a base trip below the threshold is
infeasible (no bid). Timed tasks: the sum of the robot's remaining work time (at its
work rate) on its queue and on the task. Lowest bid wins; ties: lower robot index.
Awards are final — no re-assignment of sold tasks between healthy robots (that is
the Hungarian baseline).

Execution (each robot, its own queue): a robot heading to a base continues until it
has unloaded; else it goes for its queue head if the basket fits, or to the nearest
base if it does not; with an empty queue it returns to base if it may (at or above
its threshold, or any load after end of work), else waits.

Fault handling: a lost award is not possible (the auctioneer calls the robots
directly). The awards of a robot that fails, stalls or is not deployed (oracle
status) are withdrawn and re-auctioned at once among the others; a basket a failed
robot was loading is reopened by the env and auctioned again. Tasks nobody can take
now (no bidder) stay unsold and are offered again every step, so none is orphaned
while some robot can eventually take it (and ``tasks_outstanding`` shows it
otherwise). Deterministic.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.baselines.central import CentralNode
from alliance_marl.policies.baselines.common import BIG, check_observations, env_info
from alliance_marl.policies.baselines.oracle import CentralisedPlanner, Plan, TeamView, plan_action

__all__ = ["AuctionPolicy"]


class AuctionPolicy(TeamPolicy):
    """Sequential single-item auctions with queue-based bids — **centralised**."""

    name = "auction-centralised"
    centralised = True

    def __init__(self, planner: CentralisedPlanner, *,
                 central_fails_at: float | None = None) -> None:
        self.planner = planner
        self.central = CentralNode(central_fails_at)
        self.info = planner.info
        self.possible_agents = list(self.info.agents)
        self.reset()

    @classmethod
    def from_env(cls, env: Any, *, seed: int | None = None,
                 central_fails_at: float | None = None) -> AuctionPolicy:
        """Build from the env (``possible_agents``, spaces, ``unwrapped.config`` and
        ``unwrapped.oracle_state``); act on that env's observations. ``seed`` is
        accepted for a uniform interface (deterministic). Task mode only.
        ``central_fails_at`` [s]: the auctioneer's host fails then (:mod:`.central`)."""
        info = env_info(env, "auction")
        return cls(CentralisedPlanner(env, info, "auction"), central_fails_at=central_fails_at)

    def reset(self, seed: int | None = None) -> None:
        n = len(self.possible_agents)
        self.queues: list[list[int]] = [[] for _ in range(n)]
        self.going_home: list[int | None] = [None] * n
        self.sales: list[tuple[float, int, int, float]] = []  # (t, task, winner, bid)
        self.reauctioned: list[tuple[float, int, int]] = []  # (t, task, from robot)
        self.last_plans: list[Plan] = [None] * n  # the plans last given (for a failure)

    # ------------------------------------------------------------------ API
    def act(self, observations: Mapping[str, Any]) -> dict[str, int]:
        check_observations(observations, self.possible_agents, "auction")
        view = self.planner.view(observations)
        ns = self.info.n_slots
        alive = self.central.alive(view.t)
        if alive:
            self._maintain(view)
            self._auction(view)
        out = {}
        plans = self.last_plans
        for r, a in enumerate(self.possible_agents):
            if a in observations:
                plans[r] = (self._execute(view, r) if alive else
                            self.central.fallback(view, r, plans[r], ns, observations[a]))
                out[a] = plan_action(view, r, plans[r], ns)
        return out

    # ------------------------------------------------------------------ bookkeeping
    def _maintain(self, view: TeamView) -> None:
        waiting = set(view.waiting)
        for r, q in enumerate(self.queues):
            if not view.active[r]:
                for j in q:
                    if j in waiting:
                        self.reauctioned.append((view.t, j, r))
                q.clear()
                self.going_home[r] = None
            else:
                q[:] = [j for j in q if j in waiting]

    def _auction(self, view: TeamView) -> None:
        sold = {j for q in self.queues for j in q}
        for j in view.waiting:
            if j in sold:
                continue
            best, winner = BIG, -1
            for r in range(len(self.queues)):
                if not view.active[r] or j not in view.slots[r]:
                    continue
                b = self.bid(view, r, j)
                if b < best:
                    best, winner = b, r
            if winner >= 0:
                self.queues[winner].append(j)
                self.sales.append((view.t, j, winner, best))

    def bid(self, view: TeamView, r: int, j: int) -> float:
        """Robot ``r``'s estimated completion time of ``j`` after its queue [s]
        (``BIG`` if infeasible)."""
        info = self.info
        plan = self.queues[r] + [j]
        pl = self.planner
        if not info.navigation:
            return float(sum(pl.remaining_work(view, r, q) for q in plan))
        pos = view.xy[r]
        load = float(view.load[r])
        cap, thr = float(view.capacity[r]), float(view.threshold[r])
        t = 0.0
        if view.busy[r]:
            t = float(view.busy_left[r])
            if view.loading[r]:
                load += float(view.task_amount[int(view.target_id[r])])
            else:
                load = 0.0
        elif self.going_home[r] is not None and load > 0:
            b = self.going_home[r]
            t += float(pl.travel(view, r, pos, view.base_xy[b])) + info.unload_time[r]
            pos, load = view.base_xy[b], 0.0
        for q in plan:
            amt = float(view.task_amount[q])
            if load + amt > cap + 1e-9:
                if load < thr - 1e-9:
                    return BIG
                b, tb = pl.nearest_base(view, r, pos)
                t += tb + info.unload_time[r]
                pos, load = view.base_xy[b], 0.0
            t += float(pl.travel(view, r, pos, view.task_xy[q])) + info.load_time[r]
            pos = view.task_xy[q]
            load += amt
        return t

    # ------------------------------------------------------------------ execution
    def _execute(self, view: TeamView, r: int) -> Plan:
        if not view.active[r]:
            return None
        ns, nav = self.info.n_slots, self.info.navigation
        if view.busy[r]:
            return None
        home = self.going_home[r]
        if home is not None:
            if view.base_ok(r, ns) and view.load[r] > 0:
                return ("base", home)
            self.going_home[r] = None
        for j in self.queues[r]:
            if j not in view.slots[r]:
                continue  # not in its slots (yet): the next queued one it knows
            if view.fits(r, j, nav) or not nav:
                return ("task", j)
            break  # the basket does not fit: unload first
        if nav and view.base_ok(r, ns) and (self.queues[r] or view.load[r] > 0):
            b, _ = self.planner.nearest_base(view, r, view.xy[r])
            self.going_home[r] = b
            return ("base", b)
        return None

    def record(self) -> dict[str, Any]:
        return {"policy": self.name, "information": "centralised-oracle",
                "n_sales": len(self.sales), "n_reauctioned": len(self.reauctioned),
                "central_node": self.central.record()}
