"""Fake observations and a tiny radio loop for the policy tests (obs_layout only)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from alliance_marl.envs.obs_layout import (
    ACTIVATED,
    B_DIST,
    B_DX,
    B_DY,
    FINISHED,
    I_KIND,
    I_SENDER,
    I_SEQ,
    I_TASK,
    I_TIME,
    I_TYPE,
    I_VALID,
    N_BASE,
    N_INBOX,
    N_SELF,
    N_TASK,
    PHASE_INITIAL,
    S_HEADING,
    S_PHASE,
    S_STATUS,
    STATUS_ACTIVE,
    T_DIST,
    T_DX,
    T_DY,
    T_ID,
    T_VALID,
    TYPE_TIMED,
)

DT = 0.1


@dataclass
class Msg:
    """One inbox row: ``sender`` talks about ``task`` (id, or base index)."""

    sender: int
    task: int
    kind: int = ACTIVATED
    type: int = TYPE_TIMED
    sent: float | None = None  # sender timestamp (default: arrival - dt)


@dataclass
class Task:
    id: int
    dx: float = 0.0
    dy: float = 0.0
    slot: int | None = None  # default: next free slot


def make_obs(t: float, tasks: Sequence[int | Task] = (), *, n_slots: int = 4, n_bases: int = 0,
             inbox: Sequence[Msg] = (), mask: Sequence[int] | None = None,
             phase: int = PHASE_INITIAL, status: int = STATUS_ACTIVE, inbox_size: int = 8,
             heading: float = 0.0, proximity: Sequence[float] | None = None,
             bases: Sequence[tuple[float, float]] | None = None) -> dict[str, np.ndarray]:
    """A single robot's observation dict, as the envs lay it out."""
    obs_self = np.zeros(N_SELF, np.float32)
    obs_self[S_PHASE] = phase
    obs_self[S_STATUS] = status
    obs_self[S_HEADING] = heading
    arr = np.zeros((n_slots, N_TASK), np.float32)
    free = 0
    for item in tasks:
        task = item if isinstance(item, Task) else Task(int(item))
        k = task.slot if task.slot is not None else free
        free = max(free, k + 1)
        arr[k, T_VALID] = 1
        arr[k, T_ID] = task.id
        arr[k, T_DX], arr[k, T_DY] = task.dx, task.dy
        arr[k, T_DIST] = np.hypot(task.dx, task.dy)
    box = np.zeros((inbox_size, N_INBOX), np.float32)
    for r, msg in enumerate(inbox):
        box[r, I_VALID] = 1
        box[r, I_SEQ] = r
        box[r, I_TIME] = t - DT if msg.sent is None else msg.sent
        box[r, I_SENDER] = msg.sender
        box[r, I_TASK] = msg.task
        box[r, I_TYPE] = msg.type
        box[r, I_KIND] = msg.kind
    n_targets = 1 + n_slots + n_bases
    if mask is None:
        m = np.zeros(n_targets, np.int8)
        m[0] = 1
        m[1:1 + n_slots] = arr[:, T_VALID]
        m[1 + n_slots:] = 1
    else:
        m = np.asarray(mask, np.int8)
        assert m.shape == (n_targets,)
    obs = {"self": obs_self, "tasks": arr, "inbox": box,
           "time": np.array([t], np.float32), "action_mask": m}
    if n_bases:
        b = np.zeros((n_bases, N_BASE), np.float32)
        for i, (dx, dy) in enumerate(bases or [(10.0, 0.0)] * n_bases):
            b[i, B_DX], b[i, B_DY], b[i, B_DIST] = dx, dy, np.hypot(dx, dy)
        obs["bases"] = b
        obs["proximity"] = np.asarray(proximity if proximity is not None else [3.0] * 5,
                                      np.float32)
    return obs


def times(n_steps: int, start: int = 0) -> list[float]:
    return [round((start + k) * DT, 10) for k in range(n_steps)]


@dataclass
class TinyRadio:
    """Two or more controllers on one timed task, messages delivered next step.

    Broadcasting like the env: robot i has a free-running timer of period
    ``rho[i]`` and phase ``phase[i]`` [s]; when it fires and the robot declares the
    task, it sends ACTIVATED. ``immediate=True`` instead sends on the first step of
    every activation, then every ``rho`` (the worst case for symmetry). The robot that
    accumulates ``work_time`` of work completes the task and sends FINISHED.
    """

    controllers: list
    rho: list[float]
    phase: list[float] | None = None
    immediate: bool = False
    work_time: float = 5.0
    task_id: int = 0
    progress: list[float] = field(default_factory=list)
    log: list = field(default_factory=list)

    def run(self, t_max: float = 120.0) -> tuple[float | None, int | None]:
        """Returns ``(completion time, completing robot)`` or ``(None, None)``."""
        n = len(self.controllers)
        self.progress = [0.0] * n
        next_b = list(self.phase) if self.phase is not None else [0.0] * n
        was_active = [False] * n
        outbox: list[Msg] = []
        done_by = None
        t_done = None
        for step in range(int(round(t_max / DT))):
            t = round(step * DT, 10)
            inbox, outbox = outbox, []
            targets = []
            for c in self.controllers:
                tasks = [] if done_by is not None else [self.task_id]
                obs = make_obs(t, tasks, n_slots=1, inbox=inbox)
                targets.append(c.act(obs))
            self.log.append((t, targets))
            if done_by is not None:
                return t_done, done_by
            for i, a in enumerate(targets):
                active = a == 1
                if self.immediate:
                    if active and (not was_active[i] or t >= next_b[i] - 1e-9):
                        outbox.append(Msg(i, self.task_id, ACTIVATED, sent=t))
                        next_b[i] = t + self.rho[i]
                else:
                    if t >= next_b[i] - 1e-9:
                        next_b[i] += self.rho[i] * max(1, int((t - next_b[i]) // self.rho[i]) + 1)
                        if active:
                            outbox.append(Msg(i, self.task_id, ACTIVATED, sent=t))
                was_active[i] = active
                if active:
                    self.progress[i] += DT
                    if self.progress[i] >= self.work_time - 1e-9 and done_by is None:
                        done_by, t_done = i, t
                        outbox.append(Msg(i, self.task_id, FINISHED, sent=t))
        return None, None


def make_controller(index: int = 0, *, n_slots: int = 4, n_bases: int = 0, seed: int = 0,
                    trace: bool = True, action_mode: str = "task", **kw):
    """An AllianceController with parameters/options from ``kw``."""
    from alliance_marl.policies.alliance import (
        AllianceController,
        AllianceOptions,
        AllianceParams,
    )
    from alliance_marl.policies.alliance.params import DEFAULTS

    params = AllianceParams(**{k: v for k, v in kw.items() if k in DEFAULTS})
    options = AllianceOptions(**{k: v for k, v in kw.items() if k not in DEFAULTS})
    return AllianceController(index, n_task_slots=n_slots, n_bases=n_bases, dt=DT,
                              action_mode=action_mode, params=params, options=options,
                              rng=np.random.default_rng(seed), trace=trace)
