"""Decision-period features of the parameter policies (one robot's own view).

A :class:`RobotFeatures` tracker belongs to one robot. It is fed that robot's
observation at every env step (:meth:`RobotFeatures.observe`) and, at the end of a
decision period, turns what it saw into a fixed-size float32 vector
(:meth:`RobotFeatures.vector`). It reads nothing but the observation dict (plus a
few public config constants given at construction), so a policy acting on it is
decentralised. The same tracker is used by the tuning env during training and by
the ``rl-params`` team policy at evaluation, so both see identical features.

Features (:data:`ROBOT_FEATURES`; every value is clipped to ``[0, FEATURE_HIGH]``):

===================  ==========================================================
name                 meaning (units normalised as stated)
===================  ==========================================================
``time_frac``        sim time / ``max_time``
``active``           1 if the robot's status is ACTIVE
``on_task``          1 if its declared target is a task
``on_base``          1 if its declared target is a base (returning)
``busy``             1 while loading or unloading
``load_frac``        load / capacity (0 in timed tasks)
``above_threshold``  1 if load >= return threshold (orchard)
``queue``            known outstanding tasks / task slots (queue length)
``age_mean``         mean age of the known tasks / ``age_scale`` (task ages)
``age_max``          oldest known task's age / ``age_scale``
``nearest_dist``     distance to the nearest known task / ``dist_scale``
``target_dist``      distance to the current target task / ``dist_scale``
``claimed_frac``     share of known tasks a teammate claimed within ``tau``
``teammates_heard``  teammates heard during the period / (n_robots - 1)
``msg_rate``         teammates' ACTIVATED messages heard per second x ρ̄ / (n - 1)
                     (heard-message rate; ≈ 1 when every busy teammate is heard,
                     lower with loss or idle teammates)
``completion_rate``  FINISHED messages about tasks heard in the period (own
                     included) per minute / n_robots (recent completion rate)
``active_time``      time on the current target / ``age_scale``
``work_over``        1 once the robot heard that all work is published and done
===================  ==========================================================

The team scope aggregates these over robots (:func:`team_vector`): the mean and
the max of each feature, which needs every robot's observation, i.e. it is
**centralised**.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from alliance_marl.envs import obs_layout as L

__all__ = ["ROBOT_FEATURES", "FEATURE_HIGH", "RobotFeatures", "FeatureScales",
           "team_vector", "scales_from_env"]

ROBOT_FEATURES: tuple[str, ...] = (
    "time_frac", "active", "on_task", "on_base", "busy", "load_frac", "above_threshold",
    "queue", "age_mean", "age_max", "nearest_dist", "target_dist", "claimed_frac",
    "teammates_heard", "msg_rate", "completion_rate", "active_time", "work_over",
)
N_ROBOT = len(ROBOT_FEATURES)
FEATURE_HIGH = 5.0
"""Upper clip of every feature (the observation Box is ``[0, FEATURE_HIGH]``)."""

_IDX = {n: i for i, n in enumerate(ROBOT_FEATURES)}
_TASK_TYPES = (L.TYPE_COLLECTION, L.TYPE_TIMED)


class FeatureScales:
    """Normalisation constants read from the public config of the env."""

    def __init__(self, n_robots: int, max_time: float, dist_scale: float = 1.0,
                 rho_mean: float = 0.3, tau: float = 2.0, age_scale: float = 60.0,
                 dt: float = 0.1) -> None:
        self.n_robots = int(n_robots)
        self.max_time = float(max_time)
        self.dist_scale = float(dist_scale) if dist_scale > 0 else 1.0
        self.rho_mean = float(rho_mean)
        self.tau = float(tau)
        self.age_scale = float(age_scale)
        self.dt = float(dt)

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def scales_from_env(env: Any, age_scale: float = 60.0, tau: float = 2.0) -> FeatureScales:
    """:class:`FeatureScales` from ``env.unwrapped.config`` (public config only)."""
    cfg = env.unwrapped.config
    n = len(env.possible_agents)
    fs = getattr(cfg, "field_size", None)
    dist = math.hypot(*fs) if fs is not None else 1.0
    bp = getattr(cfg, "broadcast_period", None)
    if bp is None:
        rho = 0.5 * (float(cfg.broadcast_period_min) + float(cfg.broadcast_period_max))
    else:
        rho = float(np.mean(np.atleast_1d(np.asarray(bp, dtype=float))))
    return FeatureScales(n, float(cfg.max_time), dist, rho, tau, age_scale, float(cfg.dt))


class RobotFeatures:
    """Per-period features of robot ``index`` from its own observations."""

    def __init__(self, index: int, scales: FeatureScales) -> None:
        self.index = int(index)
        self.s = scales
        self.reset()

    def reset(self) -> None:
        """New episode."""
        self._claims: dict[int, float] = {}  # task id -> last teammate ACTIVATED arrival [s]
        self._target: tuple[int, int] = (L.TARGET_NONE, -1)
        self._target_since = 0.0
        self._last: dict[str, np.ndarray] | None = None
        self.start_period()

    def start_period(self) -> None:
        """Start counting messages for a new decision period."""
        self._t0: float | None = None
        self._t = 0.0
        self._n_act = 0
        self._n_fin = 0
        self._heard: set[int] = set()

    def observe(self, obs: dict[str, np.ndarray]) -> None:
        """Feed one env step's observation of this robot."""
        t = float(obs["time"][0])
        if self._t0 is None:
            self._t0 = t
        self._t = t
        s = obs["self"]
        tgt = (int(s[L.S_TARGET_KIND]), int(s[L.S_TARGET_ID]))
        if tgt != self._target:
            self._target, self._target_since = tgt, t
        inbox = obs["inbox"]
        valid = inbox[:, L.I_VALID] > 0.5
        if valid.any():
            rows = inbox[valid]
            kind = rows[:, L.I_KIND]
            typ = rows[:, L.I_TYPE]
            task_msg = (typ == L.TYPE_COLLECTION) | (typ == L.TYPE_TIMED)
            fin = (kind == L.FINISHED) & task_msg
            self._n_fin += int(fin.sum())
            mate = (rows[:, L.I_SENDER] != self.index) & (kind == L.ACTIVATED)
            if mate.any():
                self._n_act += int(mate.sum())
                self._heard.update(rows[mate, L.I_SENDER].astype(int).tolist())
                claim = mate & task_msg
                for tid in rows[claim, L.I_TASK].astype(int).tolist():
                    self._claims[tid] = t
            if fin.any():
                for tid in rows[fin, L.I_TASK].astype(int).tolist():
                    self._claims.pop(tid, None)
        self._last = obs

    def vector(self) -> np.ndarray:
        """The features (:data:`ROBOT_FEATURES`) of the period so far, float32."""
        f = np.zeros(N_ROBOT, dtype=np.float32)
        obs = self._last
        if obs is None:
            return f
        sc, t = self.s, self._t
        s = obs["self"]
        f[_IDX["time_frac"]] = t / sc.max_time
        f[_IDX["active"]] = float(int(s[L.S_STATUS]) == L.STATUS_ACTIVE)
        kind = int(s[L.S_TARGET_KIND])
        f[_IDX["on_task"]] = float(kind == L.TARGET_TASK)
        f[_IDX["on_base"]] = float(kind == L.TARGET_BASE)
        f[_IDX["busy"]] = float(int(s[L.S_PHASE]) in (L.PHASE_LOADING, L.PHASE_UNLOADING))
        cap = float(s[L.S_CAPACITY])
        if cap > 0:
            f[_IDX["load_frac"]] = float(s[L.S_LOAD]) / cap
            f[_IDX["above_threshold"]] = float(s[L.S_LOAD] >= s[L.S_THRESHOLD])
        tasks = obs["tasks"]
        v = tasks[:, L.T_VALID] > 0.5
        nk = int(v.sum())
        f[_IDX["queue"]] = nk / max(len(tasks), 1)
        if nk:
            ages = tasks[v, L.T_AGE]
            f[_IDX["age_mean"]] = float(ages.mean()) / sc.age_scale
            f[_IDX["age_max"]] = float(ages.max()) / sc.age_scale
            d = tasks[v, L.T_DIST]
            f[_IDX["nearest_dist"]] = float(d.min()) / sc.dist_scale
            ids = tasks[v, L.T_ID].astype(int).tolist()
            live = t - sc.tau
            claimed = sum(1 for j in ids if self._claims.get(j, -math.inf) > live)
            f[_IDX["claimed_frac"]] = claimed / nk
            if kind == L.TARGET_TASK:
                hit = np.flatnonzero(tasks[v, L.T_ID] == s[L.S_TARGET_ID])
                if len(hit):
                    f[_IDX["target_dist"]] = float(d[hit[0]]) / sc.dist_scale
        mates = max(sc.n_robots - 1, 1)
        dur = max(t - (self._t0 if self._t0 is not None else t) + sc.dt, sc.dt)
        f[_IDX["teammates_heard"]] = len(self._heard) / mates
        f[_IDX["msg_rate"]] = self._n_act / dur * sc.rho_mean / mates
        f[_IDX["completion_rate"]] = self._n_fin / dur * 60.0 / max(sc.n_robots, 1)
        if kind != L.TARGET_NONE:
            f[_IDX["active_time"]] = (t - self._target_since) / sc.age_scale
        f[_IDX["work_over"]] = float(s[L.S_WORK_OVER] > 0.5)
        np.clip(f, 0.0, FEATURE_HIGH, out=f)
        return f


def team_vector(robot_vectors: Sequence[np.ndarray]) -> np.ndarray:
    """Team summary: mean then max over robots of each robot feature, float32
    ``(2 * len(ROBOT_FEATURES),)``."""
    m = np.asarray(robot_vectors, dtype=np.float32).reshape(len(robot_vectors), N_ROBOT)
    return np.concatenate([m.mean(axis=0), m.max(axis=0)]).astype(np.float32)


def team_feature_names() -> tuple[str, ...]:
    return tuple(f"mean_{n}" for n in ROBOT_FEATURES) + tuple(f"max_{n}" for n in ROBOT_FEATURES)
