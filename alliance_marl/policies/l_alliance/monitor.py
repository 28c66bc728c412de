"""Performance monitors of one L-ALLIANCE robot (:ref:`model §3.1 <model-3-1>`).

Robot ``i`` keeps, per (robot ``k``, task class ``c``) — ``k = i`` for itself, any
teammate it hears — a window of the last ``mu`` trial times [s] and

    task_time_i(k, c) = mean(window) + std(window)          (one standard deviation)

(``std_ddof`` = 0: population std of the window, defined for a single trial; 1:
sample std, 0 for a single trial). No trial → no task time (None).

How attempts count (``censored``):

=================================== ==================================================
attempt outcome                     counted as
=================================== ==================================================
``finished``                        a trial (own: activation → own FINISHED stamp;
                                    teammate: first ACTIVATED → FINISHED, as heard)
own ``acquiesced``, ``gave_up``,    **censored**: the robot had not finished after the
``reset``, ``gone``; teammate       attempt's duration d, so its time on the task
``silent``                          exceeds d (a lower bound). ``"lower_bound"``
                                    (default): d enters the window as a trial iff the
                                    window already holds a trial and d > its mean, so
                                    a lower bound can raise the estimate but never
                                    lower it, and never creates one (a 0.1 s attempt
                                    cut short by a teammate's claim says nothing);
                                    ``"exclude"``: never enters.
own ``infeasible``                  **excluded**: the robot's own sensing withdrew the
                                    task (e.g. the basket no longer fits)
=================================== ==================================================

Counters per entry: ``finished``, ``censored_used``, ``censored_ignored``, ``excluded``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator, Sequence
from typing import Any

__all__ = ["PerformanceMonitor", "task_time", "CENSOR_MODES", "COUNT_KEYS", "OWN_CENSORED",
           "HEARD_CENSORED"]

CENSOR_MODES = ("lower_bound", "exclude")
COUNT_KEYS = ("finished", "censored_used", "censored_ignored", "excluded")
OWN_CENSORED = frozenset(("acquiesced", "gave_up", "reset", "gone"))
"""Own outcomes that are censored observations (the robot did not finish in time)."""
HEARD_CENSORED = frozenset(("silent",))
"""Teammate outcomes that are censored observations."""


def _stats(trials: Sequence[float], ddof: int) -> tuple[float, float]:
    n = len(trials)
    mean = math.fsum(trials) / n
    if n - ddof <= 0:
        return mean, 0.0
    var = math.fsum((x - mean) ** 2 for x in trials) / (n - ddof)
    return mean, math.sqrt(var)


def task_time(trials: Sequence[float], ddof: int = 0) -> float | None:
    """Mean of ``trials`` plus one standard deviation [s]; None without trials."""
    if len(trials) == 0:
        return None
    m, s = _stats(trials, ddof)
    return m + s


class PerformanceMonitor:
    """Task-time windows per ``(robot index, class name)`` (see the module docstring).

    ``version`` increases on every change (for caches built on the statistics).
    """

    def __init__(self, mu: int = 10, censored: str = "lower_bound", std_ddof: int = 0) -> None:
        if isinstance(mu, bool) or not isinstance(mu, int) or mu < 1:
            raise ValueError(f"PerformanceMonitor: mu = {mu!r}: expected an integer >= 1 "
                             "(trials per window)")
        if censored not in CENSOR_MODES:
            raise ValueError(f"PerformanceMonitor: censored = {censored!r}: expected one of "
                             f"{CENSOR_MODES}")
        if std_ddof not in (0, 1) or isinstance(std_ddof, bool):
            raise ValueError(f"PerformanceMonitor: std_ddof = {std_ddof!r}: expected 0 or 1")
        self.mu = mu
        self.censored = censored
        self.std_ddof = std_ddof
        self._win: dict[tuple[int, str], deque[float]] = {}
        self._counts: dict[tuple[int, str], dict[str, int]] = {}
        self._tt: dict[tuple[int, str], float] = {}
        self.version = 0

    # ------------------------------------------------------------------ recording
    def record(self, robot: int, cls: str, value: float, kind: str) -> str:
        """Record one attempt of ``robot`` in class ``cls`` lasting ``value`` [s]
        (normalised units if the learner normalises). ``kind``: ``"finished"``,
        ``"censored"`` or ``"excluded"``. Returns the counter it went to."""
        if kind not in ("finished", "censored", "excluded"):
            raise ValueError(f"record(): kind = {kind!r}: expected finished, censored or "
                             "excluded")
        v = float(value)
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"record(): robot {robot}, class {cls!r}: value = {value!r}: "
                             "expected a finite time >= 0")
        k = (int(robot), str(cls))
        counts = self._counts.setdefault(k, dict.fromkeys(COUNT_KEYS, 0))
        win = self._win.get(k)
        if kind == "excluded":
            out = "excluded"
        elif kind == "finished":
            out = "finished"
        elif self.censored == "lower_bound" and win and v > math.fsum(win) / len(win):
            out = "censored_used"
        else:
            out = "censored_ignored"
        counts[out] += 1
        if out in ("finished", "censored_used"):
            if win is None:
                win = self._win[k] = deque(maxlen=self.mu)
            win.append(v)
            self._tt[k] = task_time(win, self.std_ddof)  # type: ignore[assignment]
        self.version += 1
        return out

    def clear(self) -> None:
        """Forget everything."""
        self._win.clear()
        self._counts.clear()
        self._tt.clear()
        self.version += 1

    # ------------------------------------------------------------------ queries
    def task_time(self, robot: int, cls: str) -> float | None:
        """``task_time_i(robot, cls)`` [s] = mean + std of the last ``mu`` trials."""
        return self._tt.get((robot, cls))

    def n_trials(self, robot: int, cls: str) -> int:
        """Trials in the window (at most ``mu``)."""
        w = self._win.get((robot, cls))
        return 0 if w is None else len(w)

    def trials(self, robot: int, cls: str) -> list[float]:
        """The window, oldest first."""
        return list(self._win.get((robot, cls), ()))

    def counts(self, robot: int, cls: str) -> dict[str, int]:
        return dict(self._counts.get((robot, cls), dict.fromkeys(COUNT_KEYS, 0)))

    def classes(self) -> list[tuple[int, str]]:
        """Every ``(robot, class)`` with a recorded attempt (with or without trials)."""
        return sorted(set(self._counts) | set(self._win))

    def entries(self) -> Iterator[tuple[int, str]]:
        """``(robot, class)`` pairs that have a task time."""
        return iter(self._tt)

    def task_times(self) -> dict[tuple[int, str], float]:
        """Every defined ``task_time`` by ``(robot, class)``."""
        return dict(self._tt)

    # ------------------------------------------------------------------ plain data
    def entry_dict(self, robot: int, cls: str) -> dict[str, Any]:
        w = self.trials(robot, cls)
        out: dict[str, Any] = {"trials": w, "counts": self.counts(robot, cls), "n": len(w),
                               "mean": None, "std": None, "task_time": None}
        if w:
            m, s = _stats(w, self.std_ddof)
            out.update(mean=m, std=s, task_time=self._tt[(robot, cls)])
        return out

    def to_dict(self) -> dict[str, dict[str, dict[str, Any]]]:
        """``{str(robot): {class: {trials, counts, n, mean, std, task_time}}}``."""
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for r, c in sorted(set(self._win) | set(self._counts)):
            out.setdefault(str(r), {})[c] = self.entry_dict(r, c)
        return out

    def load_entry(self, robot: int, cls: str, trials: Sequence[float],
                   counts: dict[str, int]) -> None:
        """Set one entry (already validated); keeps the last ``mu`` trials."""
        k = (int(robot), str(cls))
        self._counts[k] = {n: int(counts.get(n, 0)) for n in COUNT_KEYS}
        if trials:
            self._win[k] = deque((float(x) for x in trials), maxlen=self.mu)
            self._tt[k] = task_time(self._win[k], self.std_ddof)  # type: ignore[assignment]
        else:
            self._win.pop(k, None)
            self._tt.pop(k, None)
        self.version += 1
