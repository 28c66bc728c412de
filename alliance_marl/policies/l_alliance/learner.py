"""The L-ALLIANCE parameter learner of one robot (:ref:`model §3.2 <model-3-2>`, Parker 1997/2000).

A :class:`RobotLearner` is the parameter provider of one ALLIANCE controller: it
installs callables for ``phi``, ``psi`` and ``delta_fast`` in the robot's
:class:`~alliance_marl.policies.alliance.params.AllianceParams` (``delta_slow``
stays ``None``, i.e. ``theta / phi``; ``lam`` keeps its constant) and feeds its
:class:`~alliance_marl.policies.l_alliance.monitor.PerformanceMonitor` from the
robot's attempt log (own attempts and teammates' attempts as heard).

For a task key ``j`` of class ``c`` (``tt(k, j) = task_time_i(k, c)``, times the
task's distance when normalising)::

    phi_ij(k, t)   = tt(i, j)                 (phi_source="own", as printed)
                   = tt(k, j) if known, else tt(i, j)   (phi_source="teammate")
    delta_slow_ij  = theta / phi_ij(k, t)
    psi_ij(t)      = tt(i, j)
    low, high      = min, max of tt(k, c') over every (robot k, class c') with a time
                     (normalising: over k and the robot's current tasks j')
    scale          = (max_delay - min_delay) / (high - low);  0 if high == low (guard)
    delta_fast_ij  = theta / (min_delay + (tt(i, j) - low) * scale)   category 2
                   = theta / (max_delay - (tt(i, j) - low) * scale)   category 1
    lam            = the constant given (no published update rule)

Category 1: ``tt(i, j) < tt(k, j)`` for every teammate k with a time for the class
(at least one), and no teammate is on ``j`` now (an open, heard attempt of a
teammate on ``j``; a return task is never someone else's). Category 1 tasks are
thus taken longest first, category 2 (everything else, in particular every task
when nothing is known about teammates) shortest first.

Phases (per robot). **Active learning** while some class the robot expects (the
classifier's bands and its return tasks) has fewer than ``min_trials`` own trials
and the robot has finished fewer than ``active_budget`` own attempts in all (across
missions): tasks of a class it has learned use the formulas, the others the
constant ALLIANCE parameters (``delta_fast`` then typically ``theta / min_delay``,
so the robot readily tries what it has not learned). **Adaptive** afterwards: the
formulas for every task, monitors still updated (window of the last ``mu``
trials); a class still without ``min_trials`` own trials gets a pessimistic own
time: the slowest teammate's time on that class, or ``high`` if no teammate has
one (the robot assumes it is the slowest: category 2, long delay, φ and ψ). The
budget ends the active phase for a robot that never gets a class's tasks because
faster teammates take them over (after their own, shorter φ) — exactly the robot
that should not do them.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from alliance_marl.envs.obs_layout import (
    B_DIST,
    B_DX,
    B_DY,
    T_AMOUNT,
    T_DIST,
    T_DX,
    T_DY,
    T_ID,
    T_VALID,
    TYPE_RETURN,
    TYPE_TIMED,
)
from alliance_marl.policies.alliance.attempts import TaskAttempt, TaskKey
from alliance_marl.policies.alliance.params import AllianceParams
from alliance_marl.policies.l_alliance.classes import Classifier, TaskInfo
from alliance_marl.policies.l_alliance.monitor import (
    HEARD_CENSORED,
    OWN_CENSORED,
    PerformanceMonitor,
)
from alliance_marl.policies.l_alliance.settings import (
    NORMALISE_MODES,
    PHI_SOURCES,
    LAllianceSettings,
    delta_fast_rate,
    fast_delay,
)

__all__ = ["LAllianceSettings", "RobotLearner", "fast_delay", "delta_fast_rate",
           "NORMALISE_MODES", "PHI_SOURCES"]  # settings names re-exported


class _Entry(NamedTuple):
    cls: str
    learned: bool  # False: the pessimistic own time (adaptive phase, class not learned)
    own: float  # tt(i, j) [s]
    mates: dict[int, float]  # tt(k, j) [s] of teammates with a time
    cat1: bool  # category 1 if nobody is on the task
    fast1: float
    fast2: float


# ---------------------------------------------------------------------- learner
class RobotLearner:
    """L-ALLIANCE for robot ``index``: parameter callables plus monitors.

    ``teammates``: robot indices of the others. ``slot_type``: task type of the
    robot's task slots (``TYPE_COLLECTION`` or ``TYPE_TIMED``). Call
    :meth:`observe` with the robot's observation before its controller acts and
    :meth:`after_act` afterwards; :meth:`new_mission` at every episode start.
    """

    def __init__(self, index: int, params: AllianceParams, *, teammates: list[int],
                 settings: LAllianceSettings, classifier: Classifier, slot_type: int,
                 n_bases: int, monitor: PerformanceMonitor | None = None) -> None:
        if params.get("delta_slow") is not None:
            raise ValueError("L-ALLIANCE derives delta_slow = theta / phi; leave delta_slow "
                             f"unset (got {params.get('delta_slow')!r})")
        self.index = int(index)
        self.params = params
        self.settings = settings
        self.classifier = classifier
        self.teammates = tuple(sorted({int(k) for k in teammates} - {self.index}))
        self.slot_type = int(slot_type)
        self.n_bases = int(n_bases)
        self.monitor = monitor if monitor is not None else PerformanceMonitor(
            settings.mu, settings.censored, settings.std_ddof)
        self.dynamic = bool(getattr(classifier, "dynamic", False)) or (
            settings.normalise == "robot_distance")
        self.theta = params.theta
        self._base = {n: params.get(n) for n in ("phi", "psi", "delta_fast")}
        """The constant (ALLIANCE) parameters, used during active learning."""
        params.set(phi=self.phi, psi=self.psi, delta_fast=self.delta_fast)
        params.attempts.subscribe(self.on_attempt)
        self._returns = {(TYPE_RETURN, b): TaskInfo((TYPE_RETURN, b), "return", base=b)
                         for b in range(self.n_bases)}
        self.unclassified = 0
        """Attempts that could not be classified (task never seen by this robot)."""
        self._sets_version = 0
        self.new_mission()

    # ------------------------------------------------------------------ mission
    def new_mission(self) -> None:
        """Forget per-mission knowledge (task ids restart); keep the statistics."""
        self._seen: dict[TaskKey, TaskInfo] = dict(self._returns)
        self._cur: dict[TaskKey, TaskInfo] = dict(self._returns)
        self._start: dict[TaskKey, TaskInfo] = {}
        self._sig: bytes | None = None
        self._active_prev: TaskKey | None = None
        self._sets_version += 1
        self._tver: tuple[int, int] | None = None
        self._table: dict[TaskKey, _Entry] = {}

    # ------------------------------------------------------------------ inputs
    def observe(self, obs: dict[str, np.ndarray]) -> None:
        """Update task information from the robot's own observation."""
        tasks = obs["tasks"]
        sig = tasks[:, T_VALID:T_ID + 1].tobytes()
        if sig == self._sig and not self.dynamic:
            return
        self._sig = sig
        bases = obs.get("bases")
        kind = "timed" if self.slot_type == TYPE_TIMED else "collection"
        cur: dict[TaskKey, TaskInfo] = {}
        rows = np.flatnonzero(tasks[:, T_VALID] > 0.5)
        if len(rows):
            tv = tasks[rows].astype(np.float64)
            bd = bb = None
            if kind == "collection" and bases is not None and len(bases):
                off = tv[:, None, T_DX:T_DY + 1] - bases[None, :, B_DX:B_DY + 1]
                dist = np.hypot(off[..., 0], off[..., 1])
                bb = dist.argmin(axis=1)
                bd = dist[np.arange(len(rows)), bb]
            for n, row in enumerate(tv):
                key = (self.slot_type, int(row[T_ID]))
                info = TaskInfo(key, kind,
                                base_distance=None if bd is None else float(bd[n]),
                                robot_distance=float(row[T_DIST]) if kind != "timed" else None,
                                base=None if bb is None else int(bb[n]),
                                amount=float(row[T_AMOUNT]))
                cur[key] = info
                if key not in self._seen:
                    self._seen[key] = info
        for key, info in self._returns.items():
            if self.dynamic and bases is not None:
                info = TaskInfo(key, "return", robot_distance=float(bases[key[1], B_DIST]),
                                base=key[1])
            cur[key] = info
        self._cur = cur
        self._sets_version += 1

    def after_act(self, active_key: TaskKey | None) -> None:
        """Remember what the robot knew about a task when it activated it."""
        if active_key != self._active_prev:
            self._active_prev = active_key
            if active_key is not None and active_key in self._cur:
                self._start[active_key] = self._cur[active_key]

    def on_attempt(self, a: TaskAttempt) -> None:
        """Attempt-log listener: record a closed attempt in the monitor."""
        own = a.robot == self.index
        start = self._start.pop(a.key, None) if own else None
        if not self.settings.learn:
            return
        info = start if start is not None else self._seen.get(a.key)
        if info is None:
            self.unclassified += 1
            return
        if not own:
            info = info.heard()
        cls = self.classifier(info)
        if cls is None:
            return
        if not isinstance(cls, str):
            raise TypeError(f"L-ALLIANCE classifier {self.classifier!r} returned {cls!r} for "
                            f"{info}: expected a class name (str) or None")
        if a.outcome == "finished":
            kind = "finished"
        elif a.outcome in (OWN_CENSORED if own else HEARD_CENSORED):
            kind = "censored"
        else:
            kind = "excluded"
        self.monitor.record(a.robot, cls, a.duration / self._scale(info), kind)

    # ------------------------------------------------------------------ tables
    def _scale(self, info: TaskInfo) -> float:
        """Distance [m] that normalises this task's time (1 without normalisation)."""
        s = self.settings
        if s.normalise is None or info.kind != "collection":
            return 1.0
        d = info.robot_distance if s.normalise == "robot_distance" else None
        if d is None:
            d = info.base_distance
        return 1.0 if d is None else max(float(d), s.min_distance)

    def _ensure(self) -> None:
        v = (self.monitor.version, self._sets_version)
        if v != self._tver:
            self._tver = v
            self._table = self._build(self._cur)

    def _learned(self, c: str | None) -> bool:
        return c is not None and self.monitor.n_trials(self.index, c) >= self.settings.min_trials

    def _build(self, tasks: dict[TaskKey, TaskInfo]) -> dict[TaskKey, _Entry]:
        s, i = self.settings, self.index
        tts = self.monitor.task_times()
        if not tts:
            return {}
        adaptive = self.phase == "adaptive"
        pre = {}
        for key, info in tasks.items():
            c = self.classifier(info)
            if c is not None and (adaptive or self._learned(c)):
                pre[key] = (c, self._scale(info))
        if not pre:
            return {}
        if s.normalise is None:
            vals = list(tts.values())
        else:
            robots = (i,) + self.teammates
            vals = []
            for info in tasks.values():
                c = self.classifier(info)
                sc = self._scale(info)
                vals.extend(tts[(k, c)] * sc for k in robots if (k, c) in tts)
        low, high = min(vals), max(vals)
        return {key: self._entry(c, sc, tts, low, high) for key, (c, sc) in pre.items()}

    def _entry(self, c: str, sc: float, tts: dict, low: float, high: float) -> _Entry:
        """Parameters of a task of class ``c`` (scale ``sc``); an own class that is not
        learned gets a pessimistic own time: the slowest teammate's on ``c``, else
        ``high``."""
        s = self.settings
        learned = self._learned(c)
        mates = {k: tts[(k, c)] * sc for k in self.teammates if (k, c) in tts}
        if learned:
            own = tts[(self.index, c)] * sc
        else:
            own = max(mates.values()) if mates else high
        cat1 = s.categories and bool(mates) and own < min(mates.values())
        args = (self.theta, own, low, high, s.min_delay, s.max_delay)
        return _Entry(c, learned, own, mates, cat1, delta_fast_rate(*args, 1),
                      delta_fast_rate(*args, 2))

    def _someone_on(self, key: TaskKey) -> bool:
        if key[0] == TYPE_RETURN:
            return False
        is_open = self.params.attempts.is_open
        return any(is_open(k, key) for k in self.teammates)

    def _base_value(self, name: str, *args: Any) -> float:
        v = self._base[name]
        return v(*args) if callable(v) else v

    # ------------------------------------------------------------------ callables
    def phi(self, k: int, key: TaskKey, t: float) -> float:
        """φ_ij(k, t) [s]."""
        self._ensure()
        e = self._table.get(key)
        if e is None:
            return self._base_value("phi", k, key, t)
        if self.settings.phi_source == "teammate":
            return e.mates.get(k, e.own)
        return e.own

    def psi(self, key: TaskKey, t: float) -> float:
        """ψ_ij(t) [s]."""
        self._ensure()
        e = self._table.get(key)
        return self._base_value("psi", key, t) if e is None else e.own

    def delta_fast(self, key: TaskKey, t: float) -> float:
        """δ_fast_ij(t) [motivation/s]."""
        self._ensure()
        e = self._table.get(key)
        if e is None:
            return self._base_value("delta_fast", key, t)
        return e.fast1 if e.cat1 and not self._someone_on(key) else e.fast2

    def category(self, key: TaskKey) -> int | None:
        """Task category (1 or 2) of a current task, None while its class is learning."""
        self._ensure()
        e = self._table.get(key)
        if e is None:
            return None
        return 1 if e.cat1 and not self._someone_on(key) else 2

    # ------------------------------------------------------------------ reports
    def expected_classes(self) -> list[str]:
        """Classes the robot must learn to leave the active phase."""
        if self.slot_type == TYPE_TIMED:
            return ["timed"]
        names = list(getattr(self.classifier, "names", None) or ["collection"])
        return names + [f"return:{b}" for b in range(self.n_bases)]

    def own_finished(self) -> int:
        """Own finished attempts recorded (all classes, across missions)."""
        return sum(self.monitor.counts(self.index, c)["finished"]
                   for r, c in self.monitor.classes() if r == self.index)

    @property
    def phase(self) -> str:
        """``"active"`` (learning) or ``"adaptive"`` (see the module docstring)."""
        if all(self._learned(c) for c in self.expected_classes()):
            return "adaptive"
        return "adaptive" if self.own_finished() >= self.settings.active_budget else "active"

    def class_parameters(self) -> dict[str, dict[str, Any]]:
        """Per class (own, heard or expected): task times, whether the class is
        learned, and the parameters a free task of that class gets now (category as
        if nobody were on it; None = the constant ALLIANCE parameters, active
        learning). With normalisation, times are per metre and the parameters are
        for a 1 m task."""
        tts = self.monitor.task_times()
        classes = sorted({c for _, c in tts} | set(self.expected_classes()))
        adaptive = self.phase == "adaptive"
        low = min(tts.values()) if tts else None
        high = max(tts.values()) if tts else None
        out: dict[str, dict[str, Any]] = {}
        for c in classes:
            learned = self._learned(c)
            row: dict[str, Any] = {
                "own_task_time": tts.get((self.index, c)),
                "own_trials": self.monitor.n_trials(self.index, c), "learned": learned,
                "teammate_task_time": {str(k): tts[(k, c)] for k in self.teammates
                                       if (k, c) in tts}}
            if tts and (learned or adaptive):
                e = self._entry(c, 1.0, tts, low, high)  # type: ignore[arg-type]
                fast = e.fast1 if e.cat1 else e.fast2
                row.update(category=1 if e.cat1 else 2, phi=e.own, psi=e.own,
                           delta_slow=self.theta / e.own if e.own > 0 else math.inf,
                           delta_fast=fast, delay=self.theta / fast)
            else:
                row.update(category=None, phi=None, psi=None, delta_slow=None,
                           delta_fast=None, delay=None)
            out[c] = row
        return out

    def current_parameters(self) -> dict[str, dict[str, Any]]:
        """Parameters of the robot's current behaviour sets now, by ``"type:id"``."""
        self._ensure()
        out = {}
        for key in self._cur:
            e = self._table.get(key)
            out[f"{key[0]}:{key[1]}"] = (
                {"class": self.classifier(self._cur[key]), "learned": False,
                 "category": None} if e is None else
                {"class": e.cls, "learned": e.learned, "category": self.category(key),
                 "phi": e.own, "psi": e.own, "delta_fast": self.delta_fast(key, 0.0)})
        return out
