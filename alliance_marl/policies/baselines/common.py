"""Shared pieces of the classical baselines: env checks, the field map, observation views.

Nothing here imports the env core; everything is derived from the public config
(the field map every robot knows) and the observation layout of
:mod:`alliance_marl.envs.obs_layout`.

Routing estimate (:meth:`FieldMap.route_length`): tree rows are walls, so a robot in
an alley that must reach another alley drives out along its alley to a headland
travel line, along the headland, and into the goal's alley — the same lane route the
built-in navigator takes. The estimate is the Manhattan length of that route (the
cheaper headland side is taken); inside one alley, or between two points on the same
headland, it is the Manhattan / straight distance. Robot-to-robot interference,
turning and the keep-right lane offset are ignored.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from alliance_marl.envs.obs_layout import (
    I_KIND,
    I_SENDER,
    I_TASK,
    I_TIME,
    I_TYPE,
    I_VALID,
    PHASE_LOADING,
    PHASE_UNLOADING,
    S_PHASE,
    S_STATUS,
    STATUS_ACTIVE,
    T_ID,
    T_VALID,
)

__all__ = ["EnvInfo", "FieldMap", "env_info", "robot_index", "per_robot", "is_busy",
           "slot_ids", "inbox_rows", "BIG"]

BIG = 1e9
"""Cost of an infeasible option in the centralised solvers."""

_AGENT_RE = re.compile(r"^robot_(\d+)$")


def robot_index(agent: str, position: int) -> int:
    """Robot index of ``"robot_<i>"`` (as in inbox ``I_SENDER``); else list position."""
    m = _AGENT_RE.match(agent)
    return int(m.group(1)) if m else position


def per_robot(value: Any, n: int, default: float = 0.0) -> np.ndarray:
    """A scalar-or-sequence per-robot config field as a float array ``(n,)``."""
    if value is None:
        return np.full(n, float(default))
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"per-robot value {value!r}: expected a number or {n} entries")
    return arr.copy()


@dataclass(frozen=True)
class FieldMap:
    """The orchard's lane geometry (from the public config) for route estimates [m]."""

    y0: float  # y of the first tree row
    row_spacing: float
    n_rows: int
    band: tuple[float, float]  # x range in which a robot is between tree rows
    headland_x: tuple[float, float]  # x of the left / right headland travel lines

    @staticmethod
    def from_config(cfg: Any) -> FieldMap | None:
        """The lane map of an orchard config; ``None`` for envs without navigation."""
        return _field_map(cfg)

    def alley(self, y: np.ndarray) -> np.ndarray:
        a = np.floor((np.asarray(y, dtype=np.float64) - self.y0) / self.row_spacing) + 1
        return np.clip(a, 0, self.n_rows)

    def route_length(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Lane-route length estimate from points ``p (..., 2)`` to ``q (..., 2)``
        (broadcast against each other) [m]."""
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        px, py, qx, qy = p[..., 0], p[..., 1], q[..., 0], q[..., 1]
        lo, hi = self.band
        xl, xr = self.headland_x
        p_in, q_in = (lo < px) & (px < hi), (lo < qx) & (qx < hi)
        dy = np.abs(py - qy)
        manhattan = np.abs(px - qx) + dy
        via = np.minimum(np.abs(px - xl) + np.abs(qx - xl),
                         np.abs(px - xr) + np.abs(qx - xr)) + dy
        same_alley = p_in & q_in & (self.alley(py) == self.alley(qy))
        here = np.where(np.abs(px - xl) <= np.abs(px - xr), xl, xr)
        from_headland = np.abs(px - here) + np.abs(here - qx) + dy
        return np.where(p_in, np.where(same_alley, manhattan, via),
                        np.where(q_in, from_headland, manhattan))


    def route(self, px: float, py: float, qx: float, qy: float) -> float:
        """:meth:`route_length` of one pair of points, in plain Python floats [m]
        (for per-step use on a handful of points, where numpy's call overhead
        dominates; ``tests/policies/test_task_params.py`` checks both agree)."""
        lo, hi = self.band
        xl, xr = self.headland_x
        dy = abs(py - qy)
        p_in = lo < px < hi
        if p_in:
            q_in = lo < qx < hi
            if q_in and self._alley1(py) == self._alley1(qy):
                return abs(px - qx) + dy
            return min(abs(px - xl) + abs(qx - xl), abs(px - xr) + abs(qx - xr)) + dy
        if lo < qx < hi:
            here = xl if abs(px - xl) <= abs(px - xr) else xr
            return abs(px - here) + abs(here - qx) + dy
        return abs(px - qx) + dy

    def _alley1(self, y: float) -> float:
        a = math.floor((y - self.y0) / self.row_spacing) + 1
        return min(max(a, 0), self.n_rows)


def _field_map(cfg: Any) -> FieldMap | None:
    """The lane map of an orchard config, ``None`` for envs without navigation."""
    need = ("n_rows", "trees_per_row", "tree_spacing", "row_spacing", "headland",
            "tree_radius", "robot_radius")
    if not all(hasattr(cfg, k) for k in need):
        return None
    w = 2 * cfg.headland + (cfg.trees_per_row - 1) * cfg.tree_spacing
    margin = cfg.tree_radius + cfg.robot_radius + 0.2
    hl_in = min(cfg.headland / 2, cfg.tree_radius + cfg.robot_radius + 0.75)
    x_last = cfg.headland + (cfg.trees_per_row - 1) * cfg.tree_spacing
    return FieldMap(y0=float(cfg.headland), row_spacing=float(cfg.row_spacing),
                    n_rows=int(cfg.n_rows),
                    band=(float(cfg.headland - margin), float(x_last + margin)),
                    headland_x=(float(cfg.headland - hl_in), float(w - cfg.headland + hl_in)))


@dataclass(frozen=True)
class EnvInfo:
    """What a baseline reads from an env's public surface (``possible_agents``, the
    spaces, ``unwrapped.config``)."""

    agents: tuple[str, ...]
    index: tuple[int, ...]  # robot index per agent
    n_slots: int
    n_bases: int
    dt: float
    field: FieldMap | None  # None: no navigation (timed tasks)
    v_max: np.ndarray  # (R,) [m/s]
    load_time: np.ndarray  # (R,) [s]
    unload_time: np.ndarray  # (R,) [s]
    work_time: np.ndarray  # (R,) [s] (timed tasks; 0 in the orchard)
    rho_max: float  # largest broadcast period [s]

    @property
    def navigation(self) -> bool:
        return self.field is not None


def env_info(env: Any, who: str) -> EnvInfo:
    """Read and check an env's public surface. Raises ``ValueError`` for velocity mode
    (the baselines choose targets and leave driving to the env's navigator) or for an
    action space that does not match ``1 + n_task_slots + n_bases`` targets."""
    agents = tuple(env.possible_agents)
    if not agents:
        raise ValueError(f"{who}: the env has no agents")
    cfg = env.unwrapped.config
    n = len(agents)
    n_bases = int(getattr(cfg, "n_bases", 0) or 0)
    mode = getattr(cfg, "action_mode", "task")
    n_slots = None
    for a in agents:
        asp, osp = env.action_space(a), env.observation_space(a)
        if mode != "task" or not isinstance(asp, spaces.Discrete):
            raise ValueError(
                f"{who}: supports task mode only (Discrete targets, the env's navigator "
                f"drives); {a} has action_mode={mode!r} and action space {asp!r}. Build "
                "the env with action_mode='task'.")
        try:
            k = int(osp["tasks"].shape[0])
        except (KeyError, TypeError, AttributeError):
            raise ValueError(f"{who}: {a}: observation space has no 'tasks' array") from None
        if int(asp.n) != 1 + k + n_bases:
            raise ValueError(f"{who}: {a}: {asp.n} targets, expected 1 idle + {k} task slots "
                             f"+ {n_bases} bases")
        if n_slots is not None and k != n_slots:
            raise ValueError(f"{who}: agents have different numbers of task slots")
        n_slots = k
    rho = getattr(cfg, "broadcast_period", None)
    rho_max = float(np.max(per_robot(rho, n))) if rho is not None else float(
        getattr(cfg, "broadcast_period_max", 0.4))
    return EnvInfo(
        agents=agents, index=tuple(robot_index(a, i) for i, a in enumerate(agents)),
        n_slots=int(n_slots), n_bases=n_bases, dt=float(cfg.dt), field=_field_map(cfg),
        v_max=per_robot(getattr(cfg, "v_max", 1.0), n),
        load_time=per_robot(getattr(cfg, "load_time", 0.0), n),
        unload_time=per_robot(getattr(cfg, "unload_time", 0.0), n),
        work_time=per_robot(getattr(cfg, "work_time", 0.0), n),
        rho_max=rho_max)


# --------------------------------------------------------------------- observation views


def is_busy(obs_self: np.ndarray) -> bool:
    """Loading or unloading (the env ignores the action meanwhile)."""
    ph = int(obs_self[S_PHASE])
    return ph == PHASE_LOADING or ph == PHASE_UNLOADING


def is_active(obs_self: np.ndarray) -> bool:
    return int(obs_self[S_STATUS]) == STATUS_ACTIVE


def slot_ids(tasks: np.ndarray) -> dict[int, int]:
    """``{task id: slot}`` of the valid slots of a ``tasks (n_slots, N_TASK)`` array."""
    col = tasks[:, T_VALID]
    if not col.any():
        return {}
    ids = tasks[:, T_ID].tolist()
    return {int(ids[k]): k for k, v in enumerate(col.tolist()) if v > 0.5}


def inbox_rows(inbox: np.ndarray) -> list[tuple[float, int, int, int, int]]:
    """Valid inbox rows as ``(sender time, sender, task, type, kind)`` tuples."""
    col = inbox[:, I_VALID]
    if not col.any():
        return []
    rows = inbox[col > 0.5][:, [I_TIME, I_SENDER, I_TASK, I_TYPE, I_KIND]].tolist()
    return [(t, int(s), int(j), int(ty), int(k)) for t, s, j, ty, k in rows]


def check_observations(observations: Mapping[str, Any], known: Sequence[str],
                       who: str) -> None:
    unknown = set(observations) - set(known)
    if unknown:
        raise KeyError(f"{who}: observations for unknown agent(s) {sorted(unknown)}; "
                       f"agents are {list(known)}")
