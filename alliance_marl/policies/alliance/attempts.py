"""Monitored task attempts of one robot (input for L-ALLIANCE, :ref:`model §3 <model-3>`).

A :class:`TaskAttempt` is one contiguous period during which a robot worked on a
task (its behaviour set for the task was active). The log of robot ``i`` holds

- its **own** attempts, exact: ``start`` = the step the set activated, ``end`` = the
  step it stopped or, for ``"finished"``, the completion time stamped on the robot's
  own FINISHED message;
- its **teammates'** attempts as heard over the radio: ``start`` = sender timestamp
  of the first ACTIVATED message of a run, ``end`` = sender timestamp of the
  FINISHED message, or of the last ACTIVATED message when the teammate has been
  silent on that task for τ (``"silent"``).

Outcomes: ``"finished"``; ``"acquiesced"`` (ψ: yielded to a teammate); ``"gave_up"``
(λ); ``"reset"`` (a teammate's first message while active); ``"infeasible"`` (own
sensory feedback went to 0); ``"gone"`` (the task left the robot's task list without
its own FINISHED); ``"silent"`` (teammates only).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from alliance_marl.policies.alliance.changes import CHANGES

__all__ = ["TaskKey", "TaskAttempt", "AttemptLog", "OUTCOMES"]

TaskKey = tuple[int, int]
"""``(task type, id)``: ``(TYPE_COLLECTION | TYPE_TIMED, task id)`` or
``(TYPE_RETURN, base index)`` (type values from ``obs_layout``)."""

OUTCOMES = ("finished", "acquiesced", "gave_up", "reset", "infeasible", "gone", "silent")


@dataclass
class TaskAttempt:
    """One attempt of ``robot`` on task ``key``; times in seconds of sim time."""

    robot: int
    key: TaskKey
    start: float
    end: float | None = None
    outcome: str | None = None

    @property
    def duration(self) -> float:
        """``end - start`` [s] (NaN while open)."""
        return float("nan") if self.end is None else self.end - self.start


class AttemptLog:
    """Open and closed attempts, with listeners called on every close."""

    def __init__(self) -> None:
        self.attempts: list[TaskAttempt] = []
        """Closed attempts in closing order."""
        self._open: dict[tuple[int, TaskKey], TaskAttempt] = {}
        self._listeners: list[Callable[[TaskAttempt], None]] = []

    def subscribe(self, listener: Callable[[TaskAttempt], None]) -> None:
        """Call ``listener(attempt)`` whenever an attempt closes."""
        self._listeners.append(listener)
        CHANGES.bump()

    def unsubscribe(self, listener: Callable[[TaskAttempt], None]) -> None:
        self._listeners.remove(listener)
        CHANGES.bump()

    @property
    def has_listeners(self) -> bool:
        return bool(self._listeners)

    def open(self, robot: int, key: TaskKey, t: float) -> TaskAttempt:
        """Open an attempt (returns the already open one if there is one)."""
        a = self._open.get((robot, key))
        if a is None:
            a = self._open[(robot, key)] = TaskAttempt(robot, key, t)
        return a

    def close(self, robot: int, key: TaskKey, t: float, outcome: str) -> TaskAttempt | None:
        """Close the open attempt of ``robot`` on ``key`` (no-op if none is open)."""
        a = self._open.pop((robot, key), None)
        if a is None:
            return None
        if outcome not in OUTCOMES:
            raise ValueError(f"attempt outcome {outcome!r}: expected one of {OUTCOMES}")
        a.end = max(t, a.start)
        a.outcome = outcome
        self.attempts.append(a)
        for fn in self._listeners:
            fn(a)
        return a

    def is_open(self, robot: int, key: TaskKey) -> bool:
        return (robot, key) in self._open

    def open_attempts(self) -> list[TaskAttempt]:
        return list(self._open.values())

    def closed(self, robot: int | None = None, key: TaskKey | None = None,
               outcome: str | None = None) -> list[TaskAttempt]:
        """Closed attempts filtered by robot, key and outcome (None = any)."""
        return [a for a in self.attempts
                if (robot is None or a.robot == robot) and (key is None or a.key == key)
                and (outcome is None or a.outcome == outcome)]

    def durations(self, robot: int | None = None, key: TaskKey | None = None,
                  outcome: str | None = "finished") -> np.ndarray:
        """Durations [s] of the matching closed attempts, shape ``(n,)``."""
        return np.array([a.duration for a in self.closed(robot, key, outcome)], dtype=float)

    def clear(self) -> None:
        """Forget all attempts (listeners stay)."""
        self.attempts.clear()
        self._open.clear()
