"""Greedy nearest-available dispatch — **decentralised**.

Information model: each robot's controller sees only its own observation (own GPS,
load, capacity, known-task slots, bases, action mask and the inbox of messages it
received) plus the field map from the public config. It never reads the env.

Rules of robot ``i`` (per step):

1. **Claims heard.** Every ACTIVATED message in the inbox updates a per-teammate
   memory: the subject the teammate last declared (task id, or a base), the sender
   timestamp of its first message about that subject, and when it was last heard.
   A teammate's claim on task ``j`` is *live* while ``j`` is its latest declared
   subject and it was heard within ``timeout`` seconds (default
   ``max(5 * rho_max, 1 s)``, a few broadcast periods). A claim not re-heard within
   the timeout is dead, so the tasks of silent (failed, stalled, radio-less)
   robots are reclaimed. A FINISHED message about ``j`` ends the claims on ``j``.
2. **Busy** (loading / unloading) or not active (failed, stalled, not deployed):
   idle action; an inactive robot drops its commitments (the env dropped its target).
3. **Committed to a task** ``j``: keep it while ``j`` is in its slots and the mask
   allows it (orchard: a masked-out task is dropped; timed tasks: idle this step and
   keep it, the thesis model closes feedback windows for a while). **Conflict rule**
   when a live teammate ``k`` also declares ``j``: the claim whose *first message
   timestamp* is earlier keeps the task; equal timestamps: the lower robot index keeps
   it. Robot ``i`` knows its own first timestamp from the echo of its own broadcast
   (a robot hears its own messages); before the echo arrives it yields only to a
   teammate whose first message is older than its own decision. Both robots compare
   the same two timestamps, so exactly one keeps the task (with loss-free links).
4. **Committed to a base**: keep going until the unload is done (the mask no longer
   allows the base).
5. **Idle**: claim the nearest (lane-route length, orchard; oldest id on ties and in
   the timed-task env, where every task is at distance 0) task that the mask allows
   and on which no teammate has a live claim. First come, first served: a robot
   never takes a task it has heard a teammate claim. None: go to the nearest
   allowed base (the mask allows bases at or above the threshold, or with any load
   after the end-of-work announcement ``S_WORK_OVER``), which covers "full" (no task
   fits) and "work over"; otherwise stay idle.

Robots do not share positions, so this is robot-side nearest-task dispatch (each idle
robot takes the nearest unclaimed task), the decentralised form of nearest-robot
first-come-first-served dispatch. Deterministic (no randomness).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import (
    ACTIVATED,
    B_DIST,
    B_DX,
    B_DY,
    FINISHED,
    S_X,
    S_Y,
    T_DX,
    T_DY,
    TYPE_RETURN,
)
from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.baselines.common import (
    EnvInfo,
    FieldMap,
    check_observations,
    env_info,
    inbox_rows,
    is_active,
    is_busy,
    slot_ids,
)

__all__ = ["GreedyController", "GreedyPolicy"]


class GreedyController:
    """Greedy dispatch for robot ``index``; :meth:`act` takes only that robot's
    observation dict and returns its target (``int``)."""

    def __init__(self, index: int, *, n_slots: int, n_bases: int, timeout: float,
                 field: FieldMap | None = None) -> None:
        if not timeout > 0:
            raise ValueError(f"greedy: timeout = {timeout!r}: expected a positive time [s]")
        self.index = int(index)
        self.n_slots = int(n_slots)
        self.n_bases = int(n_bases)
        self.timeout = float(timeout)
        self.field = field
        self.reset()

    def reset(self) -> None:
        # teammate -> [subject, first stamp, last stamp, last arrival]; subject is
        # ("task", id) or ("base", b)
        self.heard: dict[int, list[Any]] = {}
        self.my_task: int | None = None
        self.my_since = 0.0  # time the robot took its current task [s]
        self.my_stamp: float | None = None  # own first broadcast about it (echo)
        self.my_base: int | None = None
        self.claims_made: list[tuple[float, int]] = []  # (time, task) for diagnostics
        self.yields: list[tuple[float, int, int]] = []  # (time, task, to whom)

    # ------------------------------------------------------------------ memory
    def _hear(self, t: float, inbox: np.ndarray) -> None:
        me = self.index
        for stamp, sender, task, ttype, kind in inbox_rows(inbox):
            subject = ("base", task) if ttype == TYPE_RETURN else ("task", task)
            if sender == me:
                if (kind == ACTIVATED and self.my_stamp is None and subject[0] == "task"
                        and task == self.my_task and stamp >= self.my_since - 1e-6):
                    self.my_stamp = stamp
                continue
            rec = self.heard.get(sender)
            if kind == FINISHED:
                if rec is not None and rec[0] == subject:
                    del self.heard[sender]
                if subject[0] == "task":  # the task is done: nobody holds it any more
                    for k in [k for k, r in self.heard.items() if r[0] == subject]:
                        del self.heard[k]
                continue
            if rec is None or (rec[0] != subject and stamp >= rec[2]):
                self.heard[sender] = [subject, stamp, stamp, t]
            elif rec[0] == subject:
                rec[2] = max(rec[2], stamp)
                rec[3] = t
            # an older message about a previous subject (jitter) is ignored

    def live_claims(self, t: float) -> dict[int, list[tuple[float, int]]]:
        """``{task: [(first stamp, teammate), ...]}`` of the live teammate claims."""
        out: dict[int, list[tuple[float, int]]] = {}
        for k, (subject, first, _last, arrival) in self.heard.items():
            if subject[0] == "task" and t - arrival <= self.timeout + 1e-9:
                out.setdefault(subject[1], []).append((first, k))
        return out

    # ------------------------------------------------------------------ acting
    def act(self, obs: Mapping[str, np.ndarray]) -> int:
        t = float(obs["time"][0])
        me = obs["self"]
        self._hear(t, obs["inbox"])
        if not is_active(me):
            self.my_task = self.my_base = None
            return 0
        if is_busy(me):
            return 0
        mask = obs["action_mask"]
        slots = slot_ids(obs["tasks"])
        claims = self.live_claims(t)
        ns = self.n_slots
        # ---- committed to a base
        if self.my_base is not None:
            a = 1 + ns + self.my_base
            if mask[a]:
                return a
            self.my_base = None
        # ---- committed to a task
        if self.my_task is not None:
            j = self.my_task
            k = slots.get(j)
            if k is None or (self.n_bases and not mask[1 + k]):
                self.my_task = None
            elif self._loses(j, claims.get(j, ())):
                self.my_task = None
            elif mask[1 + k]:
                return 1 + k
            else:
                return 0  # timed tasks: feedback window closed for now; keep the claim
        # ---- idle: nearest unclaimed task the mask allows
        tasks = obs["tasks"]
        cand = [(j, k) for j, k in slots.items() if mask[1 + k] and j not in claims]
        if cand:
            if self.field is not None and len(cand) > 1:
                pos = np.array([me[S_X], me[S_Y]], dtype=np.float64)
                ks = [k for _, k in cand]
                goal = pos + tasks[ks][:, [T_DX, T_DY]].astype(np.float64)
                d = self.field.route_length(pos[None, :], goal)
                order = sorted(range(len(cand)), key=lambda i: (round(float(d[i]), 6),
                                                                 cand[i][0]))
                j, k = cand[order[0]]
            else:
                j, k = min(cand)
            self.my_task, self.my_since, self.my_stamp = j, t, None
            self.claims_made.append((t, j))
            return 1 + k
        # ---- nothing to collect: return to the nearest allowed base, else idle
        bases = [b for b in range(self.n_bases) if mask[1 + ns + b]]
        if bases:
            self.my_base = self._nearest_base(me, obs["bases"], bases)
            return 1 + ns + self.my_base
        return 0

    def _loses(self, j: int, rivals: Any) -> bool:
        """Does a live teammate's claim on ``j`` beat this robot's (see module doc)?"""
        for first, k in rivals:
            if self.my_stamp is not None:
                if (first, k) < (self.my_stamp, self.index):
                    self.yields.append((self.my_since, j, k))
                    return True
            elif first < self.my_since - 1e-6:
                self.yields.append((self.my_since, j, k))
                return True
        return False

    def _nearest_base(self, me: np.ndarray, bases: np.ndarray, allowed: list[int]) -> int:
        if self.field is None or len(allowed) == 1:
            return min(allowed, key=lambda b: (float(bases[b, B_DIST]), b))
        pos = np.array([me[S_X], me[S_Y]], dtype=np.float64)
        goal = pos + bases[allowed][:, [B_DX, B_DY]].astype(np.float64)
        d = self.field.route_length(pos[None, :], goal)
        return allowed[int(np.argmin(d))]


class GreedyPolicy(TeamPolicy):
    """Greedy nearest-available dispatch for a team — **decentralised**: one
    :class:`GreedyController` per agent, each given only its own observation."""

    name = "greedy"
    centralised = False

    def __init__(self, controllers: Mapping[str, GreedyController],
                 info: EnvInfo | None = None) -> None:
        self.controllers = dict(controllers)
        self.possible_agents = list(self.controllers)
        self._info = info
        self.reset()

    @classmethod
    def from_env(cls, env: Any, *, timeout: float | None = None,
                 seed: int | None = None) -> GreedyPolicy:
        """Build from ``possible_agents``, the spaces and ``unwrapped.config`` only.
        ``timeout`` [s]: a teammate's claim not re-heard for this long is dead
        (default ``max(5 * broadcast_period_max, 1 s)``). ``seed`` is accepted for a
        uniform interface (greedy is deterministic). Task mode only (``ValueError``
        otherwise)."""
        info = env_info(env, "greedy")
        if timeout is None:
            timeout = max(5.0 * info.rho_max, 1.0, 2.0 * info.dt)
        ctrls = {a: GreedyController(i, n_slots=info.n_slots, n_bases=info.n_bases,
                                     timeout=float(timeout), field=info.field)
                 for a, i in zip(info.agents, info.index, strict=True)}
        return cls(ctrls, info)

    def reset(self, seed: int | None = None) -> None:
        for c in self.controllers.values():
            c.reset()

    def act(self, observations: Mapping[str, Any]) -> dict[str, int]:
        check_observations(observations, self.controllers, "greedy")
        ctrl = self.controllers
        return {a: ctrl[a].act(o) for a, o in observations.items()}

    def record(self) -> dict[str, Any]:
        first = next(iter(self.controllers.values()))
        return {"policy": self.name, "information": "decentralised",
                "timeout": first.timeout}
