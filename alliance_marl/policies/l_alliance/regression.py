"""Distance-aware L-ALLIANCE: a robot's task time predicted for *this* basket.

Parker's L-ALLIANCE monitors how long each robot takes on each task (type) and sets
φ, ψ and δ_fast from those times. In the orchard every basket is a new task, and the
class-based reading (:mod:`.learner`) pools baskets into distance bands from the
base. With ``estimator="regression"`` each robot instead fits, online, a model of its
own task time on features of the (robot, task) pair that it computes from its own
observation when it activates the task (:mod:`alliance_marl.policies.alliance.task_params`):

    time ≈ w0 + w1 · route + w2 · is_return + w3 · load       (least squares)

``route`` [m] is the lane-route length from the robot to the pickup (or base),
``is_return`` marks return-to-base tasks and ``load`` is the robot's load / capacity.
The fit uses the robot's last ``regression_window`` finished own attempts (activation
to finish; acquiesced, given-up and other unfinished attempts are left out) and is
refitted whenever one finishes. Its prediction plus the residual standard deviation
is the expected time ``tt(i, j)`` ("mean + one standard deviation", as in Parker)::

    phi_ij      = tt(i, j)                   (the same for every teammate)
    psi_ij      = tt(i, j)
    delta_fast  = theta / (min_delay + (tt(i, j) - low) * scale)
    low, high   = min, max of tt over the robot's own fitted trials and of the
                  teammates' task times as heard (mean + std of each teammate's last
                  ``regression_window`` finished attempts, first ACTIVATED to
                  FINISHED), as Parker's min / max over every robot k and task j
    scale       = (max_delay - min_delay) / (high - low)   (0 when high == low)

So a robot that is slower than its teammates (longer predicted times than anything
they take) gets delays near ``max_delay`` and leaves the baskets to them, while a
fast robot's near baskets get ``min_delay``.

A basket predicted outside ``[low, high]`` gets its delay clipped to ``[min_delay,
max_delay]`` (Parker's tasks all lie in the monitored range; new baskets need not).
φ is fixed the first time the robot weighs a teammate's claim, ψ when it activates
the task (:mod:`~alliance_marl.policies.alliance.task_params`), so both are total
times predicted from where the robot was then.

This is the **streaming reading** of the task ordering: every task is category 2,
shortest predicted first. Parker's category 1 (tasks the robot does better than
every teammate, longest first) would need each teammate's time on this basket, which
depends on where the teammate is; a robot does not know that, so the regression
estimator has no category 1. The literal, class-based reading stays the default
(``estimator="class"``).

Until the robot has ``min_trials`` finished attempts (at least :data:`MIN_FIT_TRIALS`,
one more than the model's coefficients), its sets use the constant
ALLIANCE parameters (the active-learning phase). The rates are then bounded like
every task parameter function's
(:class:`~alliance_marl.policies.alliance.task_params.TaskParamBounds`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import TYPE_RETURN
from alliance_marl.policies.alliance.attempts import TaskAttempt, TaskKey
from alliance_marl.policies.alliance.params import AllianceParams
from alliance_marl.policies.alliance.task_params import FEATURE_INDEX, TaskParamProvider
from alliance_marl.policies.l_alliance.settings import LAllianceSettings, fast_delay

__all__ = ["REG_FEATURES", "TaskTimeModel", "RegressionParams", "RegressionLearner"]

REG_FEATURES = ("route", "is_return", "load")
"""Features of the task-time model (after the intercept)."""
_COLS = [FEATURE_INDEX[f] for f in REG_FEATURES]
_RIDGE = 1e-6  # keeps the normal equations solvable with few or collinear trials
MIN_FIT_TRIALS = len(REG_FEATURES) + 2
"""Finished attempts the model needs at least (one more than its coefficients)."""


class TaskTimeModel:
    """Online least-squares model of one robot's task time [s] on :data:`REG_FEATURES`."""

    def __init__(self, window: int = 50, min_trials: int = 3) -> None:
        self.trials: deque[tuple[tuple[float, ...], float]] = deque(maxlen=int(window))
        self.min_trials = max(int(min_trials), MIN_FIT_TRIALS)
        self.w: np.ndarray | None = None
        self.sd = 0.0
        self.low = self.high = math.nan
        self.mates: dict[int, deque[float]] = {}
        self.version = 0
        self._bounds_at = -1
        self._bounds = (math.nan, math.nan)

    def add(self, x: Sequence[float], y: float) -> None:
        """One finished attempt: features ``x`` at activation, duration ``y`` [s]."""
        self.trials.append((tuple(float(v) for v in x), float(y)))
        self._fit()

    def load(self, trials: Sequence[Sequence[float]]) -> None:
        """Replace the trials (rows ``[*x, y]``) and refit."""
        self.trials.clear()
        for row in trials:
            self.trials.append((tuple(float(v) for v in row[:-1]), float(row[-1])))
        self._fit()

    def _fit(self) -> None:
        self.version += 1
        n = len(self.trials)
        if n < self.min_trials:
            self.w, self.sd, self.low, self.high = None, 0.0, math.nan, math.nan
            return
        X = np.array([(1.0, *x) for x, _ in self.trials])
        y = np.array([t for _, t in self.trials])
        reg = _RIDGE * max(1.0, float(np.trace(X.T @ X)) / X.shape[1]) * np.eye(X.shape[1])
        reg[0, 0] = 0.0
        self.w = np.linalg.solve(X.T @ X + reg, X.T @ y)
        pred = X @ self.w
        self.sd = float(np.sqrt(np.mean((y - pred) ** 2)))
        tt = np.maximum(pred, 0.0) + self.sd
        self.low, self.high = float(tt.min()), float(tt.max())

    @property
    def ready(self) -> bool:
        return self.w is not None

    def expected(self, x: Sequence[float]) -> float:
        """``tt``: the predicted time (floored at 0) plus the residual std [s]."""
        assert self.w is not None
        w = self.w.tolist()
        v = w[0]
        for wi, xi in zip(w[1:], x, strict=True):
            v += wi * xi
        return max(v, 0.0) + self.sd

    def add_teammate(self, k: int, y: float) -> None:
        """A teammate's finished attempt as heard, duration ``y`` [s]."""
        self.mates.setdefault(int(k), deque(maxlen=self.trials.maxlen)).append(float(y))
        self.version += 1

    def load_teammates(self, mates: Mapping[int, Sequence[float]]) -> None:
        self.mates = {int(k): deque((float(v) for v in ys), maxlen=self.trials.maxlen)
                      for k, ys in mates.items()}
        self.version += 1

    def bounds(self) -> tuple[float, float]:
        """``(low, high)``: over the own fitted trials' ``tt`` and the teammates' task
        times (mean + std of their heard durations)."""
        if self._bounds_at != self.version:
            lo, hi = self.low, self.high
            for ys in self.mates.values():
                if ys:
                    a = np.asarray(ys)
                    tt = float(a.mean() + a.std())
                    lo, hi = min(lo, tt), max(hi, tt)
            self._bounds, self._bounds_at = (lo, hi), self.version
        return self._bounds

    def as_dict(self) -> dict[str, Any]:
        return {"features": list(REG_FEATURES),
                "trials": [[*x, y] for x, y in self.trials],
                "teammate_trials": {str(k): list(ys) for k, ys in self.mates.items()},
                "weights": None if self.w is None else self.w.tolist(), "residual_std": self.sd}


class RegressionParams:
    """The task parameter function of one robot (outputs delay, φ, ψ; see the module
    docstring). None until the model is ready: the controller then uses the robot's
    constant ALLIANCE parameters."""

    outputs = ("delay", "phi", "psi")

    def __init__(self, model: TaskTimeModel, settings: LAllianceSettings) -> None:
        self.model = model
        self.settings = settings

    def eval_row(self, row: list[float]) -> dict[str, float] | None:
        m = self.model
        if not m.ready:
            return None
        tt = m.expected([row[i] for i in _COLS])
        s = self.settings
        low, high = m.bounds()
        delay = fast_delay(tt, low, high, s.min_delay, s.max_delay, 2)
        return {"delay": min(max(delay, s.min_delay), s.max_delay), "phi": tt, "psi": tt}

    def __call__(self, F: np.ndarray) -> dict[str, np.ndarray] | None:
        if not self.model.ready:
            return None
        rows = [self.eval_row(r) for r in np.asarray(F, dtype=np.float64).tolist()]
        return {o: np.array([r[o] for r in rows]) for o in self.outputs}

    def as_dict(self) -> dict[str, Any]:
        return {"kind": "l-alliance-regression", "model": self.model.as_dict()}


class RegressionLearner:
    """Feeds one robot's :class:`TaskTimeModel` from its attempt log: the feature row
    of a task when the robot activates it, the duration when the attempt finishes."""

    def __init__(self, index: int, params: AllianceParams, provider: TaskParamProvider,
                 model: TaskTimeModel, settings: LAllianceSettings) -> None:
        self.index = int(index)
        self.provider = provider
        self.model = model
        self.settings = settings
        params.attempts.subscribe(self.on_attempt)
        self.new_mission()

    def new_mission(self) -> None:
        self._start: dict[TaskKey, list[float]] = {}
        self._active_prev: TaskKey | None = None

    def observe(self, obs: Mapping[str, np.ndarray]) -> None:
        """Nothing to do: the features come from the controller's provider."""

    def after_act(self, active_key: TaskKey | None) -> None:
        if active_key != self._active_prev:
            self._active_prev = active_key
            if active_key is not None:
                row = self.provider.row_for(active_key)
                if row is not None:
                    self._start[active_key] = [row[i] for i in _COLS]

    def on_attempt(self, a: TaskAttempt) -> None:
        if a.robot != self.index:
            if self.settings.learn and a.outcome == "finished":
                self.model.add_teammate(a.robot, a.duration)
            return
        x = self._start.pop(a.key, None)
        if x is None or not self.settings.learn or a.outcome != "finished":
            return
        if a.key[0] == TYPE_RETURN and x[1] != 1.0:
            return
        self.model.add(x, a.duration)

    @property
    def phase(self) -> str:
        return "adaptive" if self.model.ready else "active"
