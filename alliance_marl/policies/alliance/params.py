"""Parameter provider of one ALLIANCE robot (:ref:`model §2.2 <model-2-2>`, names as in
Parker 1998).

Units: every time (``phi``, ``psi``, ``lam``, ``tau``, ``rho``) is in seconds;
the impatience rates ``delta_slow`` and ``delta_fast`` are in motivation units per
**second**. The controller adds ``rate * dt`` per env step (``dt`` from the env
config), so results do not change with ``dt`` except by quantisation.

Each time-varying parameter is either a number or a callable:

==============  ================================  =========================================
name            callable signature                meaning
==============  ================================  =========================================
``phi``         ``phi(k, key, t) -> s``           how long teammate k's claim on a task
                                                  slows this robot down
``delta_slow``  ``delta_slow(k, key, t) -> /s``   impatience rate while k works on it
``delta_fast``  ``delta_fast(key, t) -> /s``      impatience rate while nobody does
``psi``         ``psi(key, t) -> s``              active time before yielding to a teammate
``lam``         ``lam(key, t) -> s``              active time before giving up
==============  ================================  =========================================

``k`` is a teammate's robot index, ``key`` a task key ``(task type, id)`` (``id`` is
the base index for return tasks, see :data:`TaskKey`), ``t`` the sim time [s].
``theta`` (threshold), ``tau`` (silence after which a teammate counts as stopped)
and ``rho`` (broadcast period, informational: the env broadcasts) are numbers.

Learners change parameters between steps with :meth:`AllianceParams.set` (global)
or :meth:`AllianceParams.set_task` (per task key; overrides the global value), and
read monitored task attempts from :attr:`AllianceParams.attempts`.
Callable results are used as returned (not validated per call).
"""

from __future__ import annotations

import math
from typing import Any

from alliance_marl.policies.alliance.attempts import AttemptLog, TaskKey
from alliance_marl.policies.alliance.changes import CHANGES, counted

__all__ = ["AllianceParams", "DEFAULTS", "TIME_PARAMS", "TaskKey"]

DEFAULTS: dict[str, Any] = {
    "theta": 100.0,  # activation threshold [motivation]
    "delta_fast": 100.0,  # [1/s]: a free task activates on its theta/(delta_fast*dt)-th step
    "delta_slow": None,  # [1/s]; None = theta / phi(k, key, t) (L-ALLIANCE's rule)
    "phi": 90.0,  # [s] longer than a typical orchard collection (travel + load)
    "psi": 90.0,  # [s] = phi: the older robot yields when a teammate takes over after phi
    "lam": 300.0,  # [s] give up a task after 5 min active
    "tau": 2.0,  # [s] = 5 x the largest default broadcast period (0.4 s)
    "rho": None,  # [s] broadcast period; None = drawn by the env (recorded only)
}
"""Default parameter values (units in the comments)."""

TIME_PARAMS = ("phi", "delta_slow", "delta_fast", "psi", "lam")
"""Parameters that may be callables and may be overridden per task."""
_SCALARS = ("theta", "tau", "rho")
_RATES = ("delta_slow", "delta_fast")


def _check(name: str, value: Any) -> Any:
    """Validate one value; returns it as ``float`` (numbers), ``None`` or a callable."""
    if name in TIME_PARAMS and callable(value):
        return value
    if value is None and name in ("delta_slow", "rho"):
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(value)  # numpy scalars
        except (TypeError, ValueError):
            kind = "a number or a callable" if name in TIME_PARAMS else "a number"
            raise ValueError(f"ALLIANCE parameter {name} = {value!r}: expected {kind}") from None
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"ALLIANCE parameter {name} = {value!r}: expected a number, not NaN")
    if name in _RATES:
        if v < 0 or math.isinf(v):
            raise ValueError(f"ALLIANCE parameter {name} = {value!r}: expected a finite rate "
                             ">= 0 [motivation/s]")
    elif name == "theta":
        if v <= 0 or math.isinf(v):
            raise ValueError(f"ALLIANCE parameter theta = {value!r}: expected a finite number > 0")
    elif v <= 0:
        raise ValueError(f"ALLIANCE parameter {name} = {value!r}: expected a time > 0 [s] "
                         "(inf allowed)")
    return v


def _describe(v: Any) -> Any:
    if callable(v):
        return f"callable:{getattr(v, '__qualname__', type(v).__name__)}"
    return v


class AllianceParams:
    """Parameters of one robot: constants by default, any of them replaceable by a
    callable, with optional per-task overrides, plus the robot's attempt log.

    >>> p = AllianceParams(phi=30.0)
    >>> p.delta_slow(1, (2, 7), 0.0)  # theta / phi
    3.3333333333333335
    """

    def __init__(self, attempts: AttemptLog | None = None, **values: Any) -> None:
        self._task: dict[TaskKey, dict[str, Any]] = {}
        self._attempts = attempts if attempts is not None else AttemptLog()
        init = dict(DEFAULTS)
        init.update(values)
        self.set(**init)

    # ------------------------------------------------------------------ setting
    def set(self, **values: Any) -> AllianceParams:
        """Set global values by name (numbers or, for :data:`TIME_PARAMS`, callables).

        Raises ``ValueError`` naming the parameter for bad values and unknown names.
        """
        for name in values:
            if name not in DEFAULTS:
                raise ValueError(f"unknown ALLIANCE parameter {name!r}; valid names: "
                                 f"{sorted(DEFAULTS)}")
        for name, value in values.items():
            setattr(self, "_" + name, _check(name, value))
        self._refresh_constants()
        return self

    def _refresh_constants(self) -> None:
        """``const_<name>``: the value if it is one number for every teammate, task
        and time (no callable, no per-task override), else None. Hot-path shortcut."""
        over = set().union(*self._task.values()) if self._task else set()
        for name in TIME_PARAMS:
            v = getattr(self, "_" + name)
            const = None if (callable(v) or name in over) else v
            setattr(self, "const_" + name, const)
        if self._delta_slow is None and "delta_slow" not in over:
            self.const_delta_slow = (self._theta / self.const_phi
                                     if self.const_phi is not None else None)
        self._uniform_fast = self.const_delta_fast is not None
        self.version = getattr(self, "version", -1) + 1
        """Incremented whenever a value changes (``set``, ``set_task``, ``clear_task``)."""
        CHANGES.bump()

    def constant(self, name: str) -> float | None:
        """The value of a time parameter if it is the same number for every teammate,
        task and time, else None."""
        if name not in TIME_PARAMS:
            raise ValueError(f"constant(): {name!r} is not one of {TIME_PARAMS}")
        return getattr(self, "const_" + name)

    def set_task(self, key: TaskKey, **values: Any) -> AllianceParams:
        """Override :data:`TIME_PARAMS` for one task key (``(type, id)``)."""
        bad = set(values) - set(TIME_PARAMS)
        if bad:
            raise ValueError(f"per-task override of {sorted(bad)} is not supported; "
                             f"per-task parameters: {list(TIME_PARAMS)}")
        over = self._task.setdefault(_norm_key(key), {})
        for name, value in values.items():
            over[name] = _check(name, value)
        self.set()
        return self

    def clear_task(self, key: TaskKey | None = None) -> None:
        """Drop the overrides of ``key`` (all overrides if ``key`` is None)."""
        if key is None:
            self._task.clear()
        else:
            self._task.pop(_norm_key(key), None)
        self.set()

    def get(self, name: str) -> Any:
        """The global value of ``name`` as set (number, callable or None)."""
        if name not in DEFAULTS:
            raise ValueError(f"unknown ALLIANCE parameter {name!r}; valid: {sorted(DEFAULTS)}")
        return getattr(self, "_" + name)

    def copy(self) -> AllianceParams:
        """A copy with its own (empty) attempt log."""
        new = AllianceParams(**{n: self.get(n) for n in DEFAULTS})
        for key, over in self._task.items():
            new.set_task(key, **over)
        return new

    attempts = counted("_attempts", "Task attempts monitored by this robot (its own and "
                       "its teammates'; an :class:`AttemptLog`, settable).")

    # ------------------------------------------------------------------ scalars
    @property
    def theta(self) -> float:
        """Activation threshold θ [motivation units]."""
        return self._theta

    @property
    def tau(self) -> float:
        """τ [s]: a teammate silent this long counts as no longer on the task."""
        return self._tau

    @property
    def rho(self) -> float | None:
        """ρ [s]: this robot's broadcast period (set by the env; recorded here)."""
        return self._rho

    @property
    def uniform_fast(self) -> bool:
        """True when ``delta_fast`` is one number for every task (fast path)."""
        return self._uniform_fast

    # ------------------------------------------------------------------ lookups
    def _value(self, name: str, key: TaskKey) -> Any:
        if self._task:
            over = self._task.get(key)
            if over is not None and name in over:
                return over[name]
        return getattr(self, "_" + name)

    def phi(self, k: int, key: TaskKey, t: float) -> float:
        """φ_ij(k, t) [s]."""
        v = self._value("phi", key)
        return v(k, key, t) if callable(v) else v

    def delta_slow(self, k: int, key: TaskKey, t: float) -> float:
        """δ_slow_ij(k, t) [motivation/s]; default θ / φ_ij(k, t)."""
        v = self._value("delta_slow", key)
        if v is None:
            return self._theta / self.phi(k, key, t)
        return v(k, key, t) if callable(v) else v

    def delta_fast(self, key: TaskKey, t: float) -> float:
        """δ_fast_ij(t) [motivation/s]."""
        v = self._value("delta_fast", key)
        return v(key, t) if callable(v) else v

    def psi(self, key: TaskKey, t: float) -> float:
        """ψ_ij(t) [s]."""
        v = self._value("psi", key)
        return v(key, t) if callable(v) else v

    def lam(self, key: TaskKey, t: float) -> float:
        """λ_ij(t) [s]."""
        v = self._value("lam", key)
        return v(key, t) if callable(v) else v

    # ------------------------------------------------------------------ record
    def as_dict(self) -> dict[str, Any]:
        """A YAML-safe record: numbers as set, callables as ``"callable:<name>"``."""
        out: dict[str, Any] = {n: _describe(self.get(n)) for n in DEFAULTS}
        out["units"] = {"rates": "motivation/s", "times": "s"}
        if self._task:
            out["task_overrides"] = {f"{k[0]}:{k[1]}": {n: _describe(v) for n, v in o.items()}
                                     for k, o in self._task.items()}
        return out

    def __repr__(self) -> str:
        return f"AllianceParams({', '.join(f'{k}={v!r}' for k, v in self.as_dict().items())})"


def _norm_key(key: Any) -> TaskKey:
    try:
        a, b = key
        return (int(a), int(b))
    except (TypeError, ValueError):
        raise ValueError(f"task key {key!r}: expected (task type, id) such as (0, 12)") from None

