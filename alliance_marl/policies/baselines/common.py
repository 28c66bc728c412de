"""Shared pieces of the classical baselines: env checks, the field map, observation views.

Nothing here imports the env core; everything is derived from the public config
(the field map every robot knows) and the observation layout of
:mod:`alliance_marl.envs.obs_layout`.

Routing estimates come from :class:`alliance_marl.policies.field_map.FieldMap` (the
lane map every robot knows), shared with ALLIANCE's task features.
"""

from __future__ import annotations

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
from alliance_marl.policies.field_map import FieldMap
from alliance_marl.policies.field_map import field_map as _field_map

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
