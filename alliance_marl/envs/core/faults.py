"""Faults and team changes (:ref:`model §1.3 <model-1-3>`), shared by every env. Numpy only.

:class:`Faults` owns each robot's status (not deployed / active / failed / stalled),
radio health and speed factor. Each env step it fires the scheduled events whose
trigger is met (sim time ``at``, or ``after_tasks`` completed tasks) and the random
failures drawn from MTTF/MTTR, and returns what happened so the env can apply the
side effects (stranded loads, reopened tasks, joiners placed at a base).

:attr:`Faults.next_t` and :attr:`Faults.next_after` hold when :meth:`Faults.step` has
something to do next (the earliest time, the fewest completed tasks); a step before
both returns at once, and the orchard's compiled batch step reads them to know when a
world needs its Python step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from alliance_marl.envs.config import FaultConfig, FaultEvent
from alliance_marl.envs.core.obs_layout import (
    STATUS_ACTIVE,
    STATUS_FAILED,
    STATUS_NOT_DEPLOYED,
    STATUS_STALLED,
)

NO_AFTER = np.iinfo(np.int64).max
""":attr:`Faults.next_after` when no scheduled event waits for a task count."""


@dataclass(frozen=True)
class FaultRecord:
    """One fault or team change that took effect."""

    time: float
    kind: str  # fail | radio | radio_restored | stall | stall_end | slow | join
    robot: int
    source: str  # "schedule" or "random"

    def as_dict(self) -> dict:
        return {"time": self.time, "kind": self.kind, "robot": self.robot,
                "source": self.source}


class Faults:
    """Robot status under scheduled and random faults."""

    def __init__(self, cfg: FaultConfig, n_robots: int, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.n = n_robots
        self.rng = rng
        self.status = np.full(n_robots, STATUS_ACTIVE, dtype=np.int64)
        self.radio_ok = np.ones(n_robots, dtype=bool)
        self.radio_until = np.full(n_robots, math.inf)
        self.stall_until = np.full(n_robots, math.inf)
        self.speed_factor = np.ones(n_robots)
        self.pending: list[FaultEvent] = list(cfg.events)
        self.join_base = np.zeros(n_robots, dtype=np.int64)
        for ev in cfg.events:
            if ev.kind == "join":
                self.status[ev.robot] = STATUS_NOT_DEPLOYED
                self.join_base[ev.robot] = ev.base
        self.next_random = np.full(n_robots, math.inf)
        if math.isfinite(cfg.mttf):
            deployed = self.status == STATUS_ACTIVE
            self.next_random[deployed] = rng.exponential(cfg.mttf, int(deployed.sum()))
        self.log: list[FaultRecord] = []
        self.any_fault = bool(cfg.events) or math.isfinite(cfg.mttf)
        # with no faults the status never changes: the queries return constant arrays
        self._all = np.ones(n_robots, dtype=bool)
        self._none = np.zeros(n_robots, dtype=bool)
        self._all.setflags(write=False)
        self._none.setflags(write=False)
        self._schedule_next()

    def _schedule_next(self) -> None:
        """:attr:`next_t`, the earliest time at which :meth:`step` has something to do (a
        scheduled event, a stall or radio fault ending, a random failure), and
        :attr:`next_after`, the fewest completed tasks that trigger a scheduled event."""
        nxt, after = math.inf, NO_AFTER
        for ev in self.pending:
            if ev.at is not None:
                nxt = min(nxt, ev.at)
            if ev.after_tasks is not None:
                after = min(after, ev.after_tasks)
        stalled = self.status == STATUS_STALLED
        for until in (self.stall_until[stalled], self.radio_until[~self.radio_ok],
                      self.next_random):
            if len(until):
                nxt = min(nxt, float(until.min()))
        self.next_t, self.next_after = nxt, after

    # ------------------------------------------------------------------ queries
    @property
    def active(self) -> np.ndarray:
        """(R,) bool: deployed and neither failed nor stalled (can act)."""
        if not self.any_fault:
            return self._all
        return self.status == STATUS_ACTIVE

    @property
    def present(self) -> np.ndarray:
        """(R,) bool: deployed (failed robots included: they stay in the field)."""
        if not self.any_fault:
            return self._all
        return self.status != STATUS_NOT_DEPLOYED

    @property
    def can_move(self) -> np.ndarray:
        return self.active

    @property
    def can_radio(self) -> np.ndarray:
        """(R,) bool: can send and receive (deployed, not failed, radio working)."""
        if not self.any_fault:
            return self._all
        return self.radio_ok & ((self.status == STATUS_ACTIVE) | (self.status == STATUS_STALLED))

    # ------------------------------------------------------------------ stepping
    def step(self, t: float, tasks_completed: int) -> list[FaultRecord]:
        """Fire everything due at sim time ``t``; returns the records, in order."""
        if not self.any_fault or (t + 1e-9 < self.next_t and tasks_completed < self.next_after):
            return []
        out: list[FaultRecord] = []
        # recoveries first
        for r in np.flatnonzero((self.status == STATUS_STALLED) & (self.stall_until <= t + 1e-9)):
            self.status[r] = STATUS_ACTIVE
            self.stall_until[r] = math.inf
            out.append(FaultRecord(t, "stall_end", int(r), "schedule"))
            if math.isfinite(self.cfg.mttf):
                self.next_random[r] = t + self.rng.exponential(self.cfg.mttf)
        for r in np.flatnonzero(~self.radio_ok & (self.radio_until <= t + 1e-9)):
            self.radio_ok[r] = True
            self.radio_until[r] = math.inf
            out.append(FaultRecord(t, "radio_restored", int(r), "schedule"))
        keep: list[FaultEvent] = []
        for ev in self.pending:
            due = (ev.at is not None and ev.at <= t + 1e-9) or (
                ev.after_tasks is not None and tasks_completed >= ev.after_tasks)
            if not due:
                keep.append(ev)
                continue
            rec = self._apply(ev, t)
            if rec is not None:
                out.append(rec)
        self.pending = keep
        for r in np.flatnonzero(self.next_random <= t + 1e-9):
            self.next_random[r] = math.inf
            if self.status[r] != STATUS_ACTIVE:
                continue
            if math.isfinite(self.cfg.mttr):
                self.status[r] = STATUS_STALLED
                self.stall_until[r] = t + self.rng.exponential(self.cfg.mttr)
                out.append(FaultRecord(t, "stall", int(r), "random"))
            else:
                self.status[r] = STATUS_FAILED
                out.append(FaultRecord(t, "fail", int(r), "random"))
        self.log.extend(out)
        self._schedule_next()
        return out

    def _apply(self, ev: FaultEvent, t: float) -> FaultRecord | None:
        r = ev.robot
        st = self.status[r]
        if ev.kind == "join":
            if st != STATUS_NOT_DEPLOYED:
                return None
            self.status[r] = STATUS_ACTIVE
            if math.isfinite(self.cfg.mttf):
                self.next_random[r] = t + self.rng.exponential(self.cfg.mttf)
        elif st in (STATUS_FAILED, STATUS_NOT_DEPLOYED):
            return None  # a failed or absent robot cannot fault again
        elif ev.kind == "fail":
            self.status[r] = STATUS_FAILED
        elif ev.kind == "radio":
            self.radio_ok[r] = False
            self.radio_until[r] = t + ev.duration
        elif ev.kind == "stall":
            self.status[r] = STATUS_STALLED
            self.stall_until[r] = t + ev.duration
        elif ev.kind == "slow":
            self.speed_factor[r] *= ev.factor
        return FaultRecord(t, ev.kind, int(r), "schedule")

    @property
    def failed(self) -> np.ndarray:
        if not self.any_fault:
            return self._none
        return self.status == STATUS_FAILED
