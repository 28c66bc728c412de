"""Per-(robot, task) ALLIANCE parameters computed from the robot's own observation.

Parker's parameters are indexed by robot *and* task: robot i's impatience for task j
(``delta_fast_ij``), how long it tolerates a teammate's claim on j (``phi_ij``) and how
long it keeps j before yielding (``psi_ij``). In the orchard every basket is a new
task, so these cannot come from a per-task history; they come from features of the
pair (robot i, task j) that robot i can compute from what it senses and hears. With
constants, every robot is equally impatient for every task and which robot claims a
new basket is decided by whose rate reaches θ first, whatever the distance. A task
parameter function lets the nearer robot be the more impatient one.

Features
--------
:class:`TaskFeatures` turns one observation into a matrix ``F (n_sets, N_FEATURES)``,
one row per behaviour set in the controller's target order (valid task slots, then
one return set per base). Columns (:data:`TASK_FEATURES`):

=============  ========  ============================================================
name           unit      meaning
=============  ========  ============================================================
``route``      m         lane-route length from the robot to the pickup point (or to
                         the base, for return sets): drive out of the alley, along the
                         headland, into the goal's alley (the navigator's route). In
                         an env without lanes (timed tasks) the straight distance.
``eta``        s         ``route`` / the robot's current speed limit
                         (``S_SPEED_LIMIT``; capped at ``ETA_MAX`` when it is 0)
``fit``        1         basket size / free capacity (0 for return sets and for
                         robots without a capacity, as in timed tasks; > 1 means it
                         does not fit, and then the action mask forbids it anyway;
                         ``ETA_MAX`` when the robot is full)
``age``        s         time since the robot first heard of the task (0 for bases)
``claimed``    0/1       a teammate's ACTIVATED message about it arrived within τ
``load``       1         the robot's own load / capacity (same on every row)
``base``       m         distance from the robot to its nearest base (same on every
                         row)
``is_return``  0/1       1 on return-to-base rows
=============  ========  ============================================================

Everything is read from the observation (own GPS, own load and capacity, the task
slots, the bases, the inbox) plus the public field map of the config (tree rows are
walls; every robot knows the orchard's layout). Nothing about teammates is read
except the messages the robot received, so the policy stays decentralised.

Parameter functions
-------------------
A task parameter function maps ``F`` to per-set arrays, by output name:

- ``"delay"`` [s]: the activation delay of a free task, ``delay_ij = θ / delta_fast_ij``
  (the time a set needs to reach θ at its fast rate);
- ``"phi"`` [s]: ``phi_ij`` (the same for every teammate k);
- ``"psi"`` [s]: ``psi_ij``.

An output the function does not give keeps the robot's constant value; a function
that has no value yet (a model still learning) may return None, and the robot's
constants are then used, within the same bounds.
:class:`LinearTaskParams` is ``bias + F @ w`` per output; any callable
``fn(F) -> {name: array (n_sets,)}`` with an ``outputs`` attribute works. A
function may also give one set at a time: ``eval_row(row) -> {name: float}``, or
``eval_key(key, row)`` when its values also depend on which set it is (a value
chosen for that task earlier, as the learned parameter policy of
:mod:`alliance_marl.train.task_rl` does); the provider prefers ``eval_key``, then
``eval_row``.

Bounds (:class:`TaskParamBounds`) are applied to whatever the function returns:
``delta_fast_ij`` is clipped to ``[delta_min, delta_max]`` (via the delay), ``phi`` and
``psi`` to ``[phi_min, phi_max]`` and ``[psi_min, psi_max]``; NaN becomes the
upper delay / time bound. ``delta_min > 0`` and finite ``phi_max`` keep every
impatience rate (``delta_fast`` and ``delta_slow = θ / phi``) strictly positive and
bounded, which is what Parker's termination argument needs: with every task
covered by some robot, every rate > 0 and θ finite, a motivation that is not reset
reaches θ in finite time, so a robot that can do a task eventually takes it.

How it plugs in
---------------
:class:`TaskParamProvider` belongs to one controller. At every step, after the
behaviour sets are known, the controller calls :meth:`TaskParamProvider.update` with
the observation; the provider evaluates the function and installs, once, callables
``delta_fast(key, t)``, ``phi(k, key, t)`` and ``psi(key, t)`` in the robot's
:class:`~alliance_marl.policies.alliance.params.AllianceParams` that look the current
values up by task key. The motivation update then uses them exactly as it uses any
other callable parameter (rates still get the robot's ``rate_jitter`` factor).
Because the parameters are callables, the compiled controller step hands the
episode to the Python code (see :mod:`.controller`), with the same decisions.

When values are taken: the activation delay is evaluated at every step on the
current observation (a motivation integrates its rate, so the rate may change as the
robot moves). ψ_ij is compared with the time since robot i activated j, so it is
fixed at activation, from the features then. φ_ij(k) is compared with the time since
teammate k's first claim on j, so it is fixed the first time robot i weighs that
claim (the step the claim arrives, while j is listed). Evaluating them again from a
later position would compare a remaining time with an elapsed one.

A function whose outputs are the robot's constants (zero weights, biases equal to
``theta / delta_fast``, ``phi`` and ``psi``) gives the hand-set trajectory bit for bit
(``tests/policies/test_task_params.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import (
    ACTIVATED,
    B_DIST,
    B_DX,
    B_DY,
    I_KIND,
    I_SENDER,
    I_TASK,
    I_TYPE,
    I_VALID,
    S_CAPACITY,
    S_LOAD,
    S_SPEED_LIMIT,
    S_X,
    S_Y,
    T_AGE,
    T_AMOUNT,
    T_DIST,
    T_DX,
    T_DY,
    T_ID,
    TYPE_RETURN,
)
from alliance_marl.policies.alliance.params import AllianceParams, TaskKey

__all__ = ["TASK_FEATURES", "N_FEATURES", "OUTPUTS", "ETA_MAX", "TaskParamBounds",
           "TaskFeatures", "LinearTaskParams", "TaskParamProvider", "eta_rule"]

TASK_FEATURES: tuple[str, ...] = ("route", "eta", "fit", "age", "claimed", "load", "base",
                                  "is_return")
"""Columns of the feature matrix (see the module docstring)."""
N_FEATURES = len(TASK_FEATURES)
FEATURE_INDEX = {n: i for i, n in enumerate(TASK_FEATURES)}
OUTPUTS = ("delay", "phi", "psi")
"""Names a task parameter function may return (all in seconds)."""
ETA_MAX = 1e4
"""ETA of a robot whose speed limit is 0 [s]."""


@dataclass(frozen=True)
class TaskParamBounds:
    """Bounds applied to every task parameter function's outputs (units in names)."""

    delta_min: float = 1.0 / 3.0
    """Lowest ``delta_fast`` [motivation/s] (θ = 100: a delay of at most 300 s)."""
    delta_max: float = 1000.0
    """Highest ``delta_fast`` [motivation/s] (θ = 100: a delay of at least 0.1 s)."""
    phi_min: float = 1.0
    phi_max: float = 3600.0
    psi_min: float = 1.0
    psi_max: float = 3600.0

    def __post_init__(self) -> None:
        for name, v in asdict(self).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"TaskParamBounds.{name} = {v!r}: expected a finite number")
        if not 0 < self.delta_min <= self.delta_max:
            raise ValueError(f"TaskParamBounds: delta_min = {self.delta_min!r}, delta_max = "
                             f"{self.delta_max!r}: expected 0 < delta_min <= delta_max "
                             "(every impatience rate must stay > 0)")
        for lo, hi in (("phi_min", "phi_max"), ("psi_min", "psi_max")):
            if not 0 < getattr(self, lo) <= getattr(self, hi):
                raise ValueError(f"TaskParamBounds: {lo} = {getattr(self, lo)!r}, {hi} = "
                                 f"{getattr(self, hi)!r}: expected 0 < {lo} <= {hi}")

    def delay_range(self, theta: float) -> tuple[float, float]:
        """``(lowest, highest)`` activation delay [s] for threshold ``theta``."""
        return theta / self.delta_max, theta / self.delta_min

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


class TaskFeatures:
    """Feature rows (:data:`TASK_FEATURES`) of one robot's behaviour sets.

    ``field`` is the orchard's lane map (:class:`~alliance_marl.policies.field_map.FieldMap`,
    from the public config) or None (straight distances); ``tau`` [s] the window of the
    ``claimed`` flag; ``index`` the robot's own index (its own messages are not claims).
    """

    def __init__(self, index: int, field: Any = None, tau: float = 2.0) -> None:
        self.index = int(index)
        self.field = field
        self.tau = float(tau)
        self.reset()

    def reset(self) -> None:
        self._heard: dict[int, float] = {}  # task id -> latest teammate ACTIVATED arrival

    def hear(self, obs: Mapping[str, np.ndarray], t: float) -> None:
        """Note the teammates' claims in this step's inbox (call once per step)."""
        inbox = obs["inbox"]
        col = inbox[:, I_VALID]
        if not col.any():
            return
        for typ, sender, task, kind in inbox[col > 0.5][:, [I_TYPE, I_SENDER, I_TASK,
                                                             I_KIND]].tolist():
            if int(typ) == TYPE_RETURN or int(sender) == self.index:
                continue
            if int(kind) == ACTIVATED:
                self._heard[int(task)] = t
            else:
                self._heard.pop(int(task), None)

    def begin(self, obs: Mapping[str, np.ndarray], t: float) -> None:
        """Start a step: note the inbox's claims and the observation :meth:`row` reads."""
        self.hear(obs, t)
        self._obs = obs
        self._t = t
        self._ctx: tuple | None = None

    def _context(self) -> tuple:
        s = self._obs["self"]
        cap, load = float(s[S_CAPACITY]), float(s[S_LOAD])
        bases = self._obs.get("bases")
        base_d = float(bases[:, B_DIST].min()) if bases is not None and len(bases) else 0.0
        self._ctx = (float(s[S_X]), float(s[S_Y]), float(s[S_SPEED_LIMIT]), cap - load,
                     load / cap if cap > 0 else 0.0, base_d, cap)
        return self._ctx

    def row(self, where: int) -> list[float]:
        """The feature row of task slot ``where`` (>= 0) or base ``-1 - where`` in the
        observation given to :meth:`begin`. Plain Python: a robot has a handful of
        sets, where numpy's per-call cost would dominate."""
        px, py, vmax, free, load_frac, base_d, cap = self._ctx or self._context()
        field = self.field
        if where >= 0:
            r = self._obs["tasks"][where].tolist()
            route = (field.route(px, py, px + r[T_DX], py + r[T_DY]) if field is not None
                     else r[T_DIST])
            amount = r[T_AMOUNT]
            fit = amount / free if free > 0 else (ETA_MAX if amount > 0 and cap > 0 else 0.0)
            last = self._heard.get(int(r[T_ID]), -math.inf)
            claimed = 1.0 if last > self._t - self.tau else 0.0
            age, is_return = r[T_AGE], 0.0
        else:
            r = self._obs["bases"][-1 - where].tolist()
            route = (field.route(px, py, px + r[B_DX], py + r[B_DY]) if field is not None
                     else r[B_DIST])
            fit = age = claimed = 0.0
            is_return = 1.0
        eta = min(route / vmax, ETA_MAX) if vmax > 0 else ETA_MAX
        return [route, eta, fit, age, claimed, load_frac, base_d, is_return]

    def matrix(self, obs: Mapping[str, np.ndarray], slots: Sequence[int], n_bases: int,
               t: float) -> np.ndarray:
        """``F (len(slots) + n_bases, N_FEATURES)`` float64: rows for the task slots
        ``slots`` (in order), then one per base (calls :meth:`begin`)."""
        self.begin(obs, t)
        rows = [self.row(k) for k in slots] + [self.row(-1 - b) for b in range(n_bases)]
        return np.array(rows, dtype=np.float64).reshape(-1, N_FEATURES)


class LinearTaskParams:
    """``out = bias[out] + F @ w[out]`` per output (seconds), before the bounds.

    ``weights``: ``{output: {feature: weight}}`` (missing features weigh 0);
    ``bias``: ``{output: seconds}``. Outputs are the keys of ``bias``.

    >>> fn = LinearTaskParams(bias={"delay": 0.2}, weights={"delay": {"route": 0.1}})
    >>> fn(np.array([[10.0, 0, 0, 0, 0, 0, 0, 0]]))["delay"].tolist()
    [1.2]
    """

    def __init__(self, bias: Mapping[str, float],
                 weights: Mapping[str, Mapping[str, float]] | None = None) -> None:
        weights = dict(weights or {})
        bad = (set(bias) | set(weights)) - set(OUTPUTS)
        if bad:
            raise ValueError(f"LinearTaskParams: unknown output(s) {sorted(bad)}; outputs: "
                             f"{list(OUTPUTS)}")
        missing = set(weights) - set(bias)
        if missing:
            raise ValueError(f"LinearTaskParams: output(s) {sorted(missing)} have weights but "
                             "no bias")
        self.outputs = tuple(o for o in OUTPUTS if o in bias)
        self.bias = {o: _finite(f"bias[{o!r}]", bias[o]) for o in self.outputs}
        self.weights: dict[str, dict[str, float]] = {}
        self._terms: dict[str, list[tuple[int, float]]] = {}
        for o in self.outputs:
            w = dict(weights.get(o, {}))
            unknown = set(w) - set(TASK_FEATURES)
            if unknown:
                raise ValueError(f"LinearTaskParams: weights[{o!r}] has unknown feature(s) "
                                 f"{sorted(unknown)}; features: {list(TASK_FEATURES)}")
            self.weights[o] = {f: _finite(f"weights[{o!r}][{f!r}]", v) for f, v in w.items()}
            self._terms[o] = sorted((FEATURE_INDEX[f], v) for f, v in self.weights[o].items()
                                    if v != 0.0)

    def __call__(self, F: np.ndarray) -> dict[str, np.ndarray]:
        """Outputs for feature rows ``F (n, N_FEATURES)``: ``{output: (n,) seconds}``."""
        F = np.asarray(F, dtype=np.float64)
        out = {}
        for o in self.outputs:
            v = np.full(len(F), self.bias[o])
            for i, w in self._terms[o]:  # term by term, as eval_row
                v = v + w * F[:, i]
            out[o] = v
        return out

    def eval_row(self, row: list[float]) -> dict[str, float]:
        """:meth:`__call__` on one plain-Python feature row (the per-step path; the
        same sum, term by term in feature order)."""
        out = {}
        for o in self.outputs:
            v = self.bias[o]
            for i, w in self._terms[o]:
                v += w * row[i]
            out[o] = v
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"kind": "linear", "bias": dict(self.bias),
                "weights": {o: dict(w) for o, w in self.weights.items() if w}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LinearTaskParams:
        if not isinstance(d, Mapping) or d.get("kind", "linear") != "linear":
            raise ValueError(f"task parameter function {d!r}: expected a mapping with "
                             "kind 'linear', 'bias' and 'weights'")
        bias, weights = d.get("bias"), d.get("weights", {})
        if not isinstance(bias, Mapping) or not isinstance(weights, Mapping) or not all(
                isinstance(w, Mapping) for w in weights.values()):
            raise ValueError("task parameter function: 'bias' must map outputs to seconds and "
                             "'weights' outputs to {feature: weight}")
        return cls(bias=bias, weights=weights)


def eta_rule(base_delay: float = 0.2, per_metre: float = 0.1) -> LinearTaskParams:
    """The distance rule: activation delay ``base_delay + per_metre * route`` [s]."""
    return LinearTaskParams(bias={"delay": base_delay},
                            weights={"delay": {"route": per_metre}})


def _clip(v: float, lo: float, hi: float) -> float:
    """``v`` within ``[lo, hi]``; NaN becomes ``hi`` (the slow end of every bound)."""
    return hi if v != v else lo if v < lo else hi if v > hi else v


def _finite(name: str, v: Any) -> float:
    if isinstance(v, bool):
        raise ValueError(f"LinearTaskParams: {name} = {v!r}: expected a finite number")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"LinearTaskParams: {name} = {v!r}: expected a finite number"
                         ) from None
    if not math.isfinite(x):
        raise ValueError(f"LinearTaskParams: {name} = {v!r}: expected a finite number")
    return x


class TaskParamProvider:
    """Per-step task parameters of one controller (see the module docstring)."""

    def __init__(self, fn: Callable[[np.ndarray], Mapping[str, np.ndarray]],
                 features: TaskFeatures, bounds: TaskParamBounds | None = None) -> None:
        outputs = tuple(getattr(fn, "outputs", ()))
        bad = [o for o in outputs if o not in OUTPUTS]
        if not outputs or bad:
            raise ValueError(f"task parameter function {fn!r}: its 'outputs' {outputs!r} must "
                             f"be a non-empty subset of {OUTPUTS}")
        self.fn = fn
        self.outputs = outputs
        self.features = features
        self.bounds = bounds if bounds is not None else TaskParamBounds()
        self._params: AllianceParams | None = None
        self.reset()

    def reset(self) -> None:
        self.features.reset()
        self._keys: Sequence[TaskKey] | None = None
        self._where_of: Sequence[int] | None = None
        self._where: dict[TaskKey, int] = {}
        self._cache: dict[TaskKey, dict[str, float]] = {}
        self._phi_at: dict[tuple[int, TaskKey], float] = {}
        self._psi_at: tuple[TaskKey, float] | None = None

    def install(self, params: AllianceParams) -> None:
        """Put the look-up callables in ``params``; its constants stay the values of
        sets the function is not asked about (a set that left the observation)."""
        if params is self._params:
            return
        const = {n: params.get(n) for n in ("delta_fast", "phi", "psi")}
        if any(callable(v) for v in const.values()):
            raise ValueError("task parameters replace delta_fast / phi / psi; the robot's "
                             "base values must be numbers, not callables")
        self._params = params
        self._theta = params.theta
        self._const = {"delay": const["delta_fast"], "phi": const["phi"], "psi": const["psi"]}
        fast = const["delta_fast"]
        self._const_raw = {"delay": self._theta / fast if fast else math.inf,
                           "phi": const["phi"], "psi": const["psi"]}
        look = self.value
        kw: dict[str, Any] = {}
        if "delay" in self.outputs:
            kw["delta_fast"] = lambda key, t: look("delay", key)
        if "phi" in self.outputs:
            phi = self.phi
            kw["phi"] = lambda k, key, t: phi(k, key)
        if "psi" in self.outputs:
            kw["psi"] = lambda key, t: look("psi", key)
        params.set(**kw)

    def update(self, obs: Mapping[str, np.ndarray], keys: Sequence[TaskKey],
               where: Sequence[int], t: float) -> None:
        """A new step: the sets ``keys`` (target order) and where each is in the
        observation (task slot, or ``-1 - b`` for base b). Values are computed when
        the motivation update first asks for a set's parameters this step."""
        self.features.begin(obs, t)
        if keys is not self._keys or where is not self._where_of:
            self._keys, self._where_of = keys, where
            self._where = dict(zip(keys, where, strict=True))
            if self._phi_at:
                self._phi_at = {p: v for p, v in self._phi_at.items() if p[1] in self._where}
        self._cache.clear()

    def on_activate(self, key: TaskKey | None) -> None:
        """The controller activated ``key`` this step (None: it is idle): fix its ψ."""
        self._psi_at = None
        if key is not None and "psi" in self.outputs and key in self._where:
            self._psi_at = (key, self.value("psi", key, live=True))

    def row_for(self, key: TaskKey) -> list[float] | None:
        """The feature row of set ``key`` in this step's observation (None if the set
        is not listed)."""
        where = self._where.get(key)
        return None if where is None else self.features.row(where)

    def value(self, output: str, key: TaskKey, live: bool = False) -> float:
        """The bounded value of ``output`` for set ``key`` (``"delay"`` is returned as
        the rate ``delta_fast = theta / delay`` [motivation/s]): this step's, or for
        ``"psi"`` the one fixed at activation (``live=True``: this step's)."""
        if output == "psi" and not live and self._psi_at is not None and \
                self._psi_at[0] == key:
            return self._psi_at[1]
        vals = self._cache.get(key)
        if vals is None:
            where = self._where.get(key)
            if where is None:
                return self._const[output]
            vals = self._cache[key] = self._evaluate(self.features.row(where), key)
        return vals[output]

    def phi(self, k: int, key: TaskKey) -> float:
        """φ_ij(k): fixed the first time it is asked for (the step teammate k's first
        claim on ``key`` is weighed), until the set leaves the observation."""
        v = self._phi_at.get((k, key))
        if v is None:
            v = self.value("phi", key)
            if key in self._where:
                self._phi_at[(k, key)] = v
        return v

    def _evaluate(self, row: list[float], key: TaskKey | None = None) -> dict[str, float]:
        fn = self.fn
        if key is not None and hasattr(fn, "eval_key"):
            raw = fn.eval_key(key, row)
        elif hasattr(fn, "eval_row"):
            raw = fn.eval_row(row)
        else:
            got = fn(np.array([row], dtype=np.float64))
            raw = None if got is None else {
                o: float(np.asarray(got[o], dtype=np.float64).reshape(-1)[0])
                for o in self.outputs}
        if raw is None:  # the function has no value yet: the robot's constants
            raw = self._const_raw
        b = self.bounds
        out = {}
        for o in self.outputs:
            if o == "delay":
                out[o] = self._theta / _clip(raw[o], *b.delay_range(self._theta))
            elif o == "phi":
                out[o] = _clip(raw[o], b.phi_min, b.phi_max)
            else:
                out[o] = _clip(raw[o], b.psi_min, b.psi_max)
        return out

    def record(self) -> dict[str, Any]:
        fn = self.fn
        desc = fn.as_dict() if hasattr(fn, "as_dict") else getattr(
            fn, "__qualname__", type(fn).__name__)
        return {"function": desc, "bounds": self.bounds.as_dict()}
