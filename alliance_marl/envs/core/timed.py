"""The timed-task world (:ref:`model §5 <model-5>`): tasks that need ``work_time`` of
work, no navigation.

No gymnasium or pettingzoo here. State is struct-of-arrays over robots ``(R,)`` and
(robot, task) pairs ``(R, N)``, stepped by one kernel (below); the faults of step 1
fire in Python (:class:`Faults`, shared with the orchard) before it.

Step ``k`` (sim time ``t = k * dt``) given each robot's target task id (``-1`` idle):

1. faults and team changes fire (the shared :class:`Faults`); a failed or stalled
   robot drops its target;
2. the task board (radio node ``n_robots``) announces every task due by ``t``, and
   re-announces every outstanding task each ``radio.beacon_period``;
3. targets are applied for active robots (others are idle);
4. work accumulates (below); the first robot to reach the requirement completes the
   task, forgets it and broadcasts FINISHED; the task completes once. A robot that
   reaches it on a task already completed by a teammate (it had not heard the
   FINISHED) also forgets it and broadcasts FINISHED; this is a *redundant finish*,
   not a second completion. Several robots finishing on one step: the lowest index
   completes;
5. robots with a target broadcast ACTIVATED (task type TIMED) at their period ρ_i;
6. the radio delivers what is due: announcements make tasks known, FINISHED makes
   them forgotten (for good), robot messages go to the inbox.

One implementation: :meth:`TimedWorld.step` fires step 1's faults and applies their
side effects, then runs steps 2 to 6 and the env's observation arrays as one kernel
call (source ``kernels.timed_step_py``: the world kernel ``timed_advance_py``, then
the observation kernel), for every episode and any radio channel; ``kernels="python"``
runs the same functions uncompiled. The kernel sends into and delivers from the world
radio's ring buffer with the radio's own functions (inlined, with the loss and jitter
draws from the world's generator), and reads the robots' status arrays (``active``,
``can_radio``, ``speed``), which step 1 refreshes in place. ``inbox_rcv`` and
``inbox_msgs`` are the reset's (empty): the step's deliveries go straight into the
observation. The compiled batch step of :mod:`alliance_marl.envs.core.timed_batched`
calls the same two kernels per world; the vector env and, as a batch of one, the
single env run on it, and hand it the steps with a fault or team change due
(:meth:`TimedWorld.step` from Python: those steps, ``allow_fast = False``,
``kernels="python"`` and the batch's fallback).

Work models (``work_units[r, j]`` counts steps of work, scaled by the robot's
``slow`` fault factor; ``progress = work_units * dt`` [s]; the requirement is
``progress >= work_time[r]``, i.e. ``ceil(work_time / dt)`` steps at full rate):

``plain``
    One unit per step in which ``j`` is robot ``r``'s target and ``r`` is active.
``thesis`` (:ref:`model §5.1 <model-5-1>`)
    ``k0[r, j]`` = the env step at which ``r`` first targeted ``j``. From then on, on
    every step ``k`` the iteration index is ``c = k - k0 + thesis_first_iteration``
    (default 0 on the first activation), whatever ``r`` does (idle, another task,
    stalled). Cycle index
    ``p = c % thesis_period``: nobody in control for ``p < b1_start``,
    DefaultBehavior1 for ``b1_start <= p < b2_start``, DefaultBehavior2 above. Work
    (and the B1 iteration count ``b1_iters``) grows only on steps where ``j`` is the
    target, ``r`` is active and B1 is in control. The task finishes on such a step
    once ``b1_iters > thesis_min_b1_iterations`` and the work requirement holds.
    Sensory feedback (the task's ``action_mask`` entry, see
    :meth:`TimedWorld.window_closed`) is 0 for the steps whose ``p < b1_start``.
    With the defaults (50, 10, 40, 30, first 0; 5 s, 0.1 s) a robot that always
    targets the task finishes on ``c = 79``: 30 B1 steps at ``c = 10..39``, 20 at
    ``c = 60..79``, i.e. 80 steps after the first activation (70 with first 10).
"""

from __future__ import annotations

import math

import numpy as np

from alliance_marl.envs.config import per_robot
from alliance_marl.envs.core import kernels
from alliance_marl.envs.core import radio as rd
from alliance_marl.envs.core.faults import Faults
from alliance_marl.envs.core.kernels import (
    WF_FIRST_WORK,
    WF_NEXT_BEACON,
    WF_T,
    WI_ACTIVATIONS,
    WI_DEPLOYED,
    WI_DROPPED,
    WI_IDLE,
    WI_INVALID,
    WI_K,
    WI_NCOMP,
    WI_NPUB,
    WI_REDUNDANT,
    WI_SWITCHES,
)
from alliance_marl.envs.core.metrics import episode_metrics, recovery_times
from alliance_marl.envs.core.rows import scalar_property
from alliance_marl.envs.timed_config import TimedTasksConfig

EPS = 1e-9


def publish_times(cfg: TimedTasksConfig, rng: np.random.Generator) -> np.ndarray:
    """Publication times ``(n_tasks,)`` [s], non-decreasing (see ``cfg.schedule``)."""
    n = cfg.n_tasks
    if cfg.schedule == "list":
        return np.sort(np.asarray(cfg.publish_times, dtype=np.float64), kind="stable")
    gaps = rng.uniform(0.0, cfg.max_gap, n - 1)
    if cfg.schedule == "groups":
        first = np.arange(1, n) % cfg.group_size == 0  # gap before a group's first task
        gaps[first] = cfg.group_pause
    return np.concatenate([[0.0], np.cumsum(gaps)])


class TimedWorld:
    """Core state and step of ``timed_tasks_v0``. Create once; call :meth:`reset`.

    The scalars the step kernel advances live in its two rows, ``_wi`` (int64,
    ``kernels.WI_*``) and ``_wf`` (float64, ``kernels.WF_*``); the attributes below are
    properties over them, and :attr:`segments` takes in the kernel's new segment rows
    when read. The vector env's fast path makes the rows views of its batch rows
    (``TimedFastPath.attach``), so the world is current whichever side ran its step."""

    t = scalar_property("t", "_wf", WF_T, float)
    k = scalar_property("k", "_wi", WI_K, int)
    n_published = scalar_property("n_published", "_wi", WI_NPUB, int)
    n_completed = scalar_property("n_completed", "_wi", WI_NCOMP, int)
    activations = scalar_property("activations", "_wi", WI_ACTIVATIONS, int)
    work_switches = scalar_property("work_switches", "_wi", WI_SWITCHES, int)
    redundant_finishes = scalar_property("redundant_finishes", "_wi", WI_REDUNDANT, int)
    idle_steps = scalar_property("idle_steps", "_wi", WI_IDLE, int)
    deployed_steps = scalar_property("deployed_steps", "_wi", WI_DEPLOYED, int)
    invalid_actions = scalar_property("invalid_actions", "_wi", WI_INVALID, int)
    dropped_inbox = scalar_property("dropped_inbox", "_wi", WI_DROPPED, int)
    next_beacon = scalar_property("next_beacon", "_wf", WF_NEXT_BEACON, float)
    first_work_t = scalar_property("first_work_t", "_wf", WF_FIRST_WORK, float)

    def __init__(self, cfg: TimedTasksConfig, compiled: bool = True) -> None:
        self.cfg = cfg
        self.compiled = compiled
        """Whether the kernels run compiled (``kernels="python"``: False)."""
        self._k_step = kernels.kernel("timed_step", compiled)
        self._k_set_targets = kernels.kernel("timed_set_targets", compiled)
        self._wi = np.zeros(kernels.N_WI, dtype=np.int64)
        self._wf = np.zeros(kernels.N_WF)
        n = cfg.n_robots
        self.n = n
        self.n_tasks = cfg.n_tasks
        self.thesis = cfg.work_model == "thesis"
        self.work_time = per_robot(cfg.work_time, n)
        self.req_units = self.work_time / cfg.dt - EPS  # work_units needed, per robot
        self.robot_xy = (np.asarray(cfg.robot_positions, dtype=np.float64)
                         if cfg.robot_positions is not None
                         else np.tile(np.asarray(cfg.board_position, dtype=np.float64), (n, 1)))
        self.node_xy = np.vstack([self.robot_xy, [cfg.board_position]])
        p = np.arange(cfg.thesis_period)
        self._b1_on = (p >= cfg.thesis_b1_start) & (p < cfg.thesis_b2_start)

    # ------------------------------------------------------------------ reset
    def reset(self, rng: np.random.Generator) -> None:
        cfg, n, nt = self.cfg, self.n, self.n_tasks
        self.rng = rng
        self._wi[:] = 0  # in place: the fast path's batch rows stay bound
        self._wf[:] = 0.0
        self._wf[kernels.WF_NEXT_DUE] = math.inf
        if cfg.broadcast_period is None:
            self.period = rng.uniform(cfg.broadcast_period_min, cfg.broadcast_period_max, n)
        else:
            self.period = per_robot(cfg.broadcast_period, n)
        self.publish_at = publish_times(cfg, rng)
        self.radio = rd.Radio(cfg.radio, n, 1, cfg.dt, rng, compiled=self.compiled)
        self.faults = Faults(cfg.faults, n, rng)
        # tasks (N,)
        self.t_publish = np.full(nt, np.nan)
        self.t_complete = np.full(nt, np.nan)
        self.completions = np.zeros(nt, dtype=np.int64)
        self.completer = np.full(nt, -1, dtype=np.int64)
        self.taken_t = np.full(nt, np.nan)  # first time a robot took it up (since a fault)
        # (robot, task)
        self.known = np.zeros((n, nt), dtype=bool)
        self.heard_done = np.zeros((n, nt), dtype=bool)
        self.first_heard = np.full((n, nt), np.nan)
        self.last_heard = np.full((n, nt), np.nan)
        self.work_units = np.zeros((n, nt))
        self.b1_iters = np.zeros((n, nt), dtype=np.int64)
        self.k0 = np.full((n, nt), -1, dtype=np.int64)
        # robots (R,); the status arrays are refreshed in place (the kernel holds them)
        self.target = np.full(n, -1, dtype=np.int64)
        self.last_task = np.full(n, -1, dtype=np.int64)
        self.seg_start = np.full(n, np.nan)
        self.next_tx = np.zeros(n)  # next ACTIVATED broadcast time per robot [s]
        self.active = np.ones(n, dtype=bool)
        self.can_radio = np.ones(n, dtype=bool)
        self.speed = np.ones(n)
        # the delivery step's end-of-work flags (radio.deliver_py; the orchard's): the
        # task board never announces the end of work, so they stay False
        self._no_end_of_work = np.zeros(n, dtype=bool)
        self.next_beacon = cfg.radio.beacon_period
        self._segs: list[tuple[int, int, float, float]] = []  # (robot, task, t0, t1)
        self._seg_done = 0  # segment rows already in self._segs
        self.per_robot_completed = np.zeros(n, dtype=np.int64)
        self.first_work_t = math.nan
        self.fault_tasks: dict[int, tuple[float, list[int]]] = {}
        self.step_events = {"task_completed": 0.0, "task_wait": 0.0}
        self.step_completers: list[int] = []  # robots that completed a task this step
        self.fault_records_step: list = []
        self.inbox_rcv, self.inbox_msgs = rd._EMPTY_R, rd._EMPTY_M  # at reset: none
        self._refresh_status()
        self._seg = np.zeros((4 * n + 16, 4))
        self._completers = np.zeros(n, dtype=np.int64)
        rad = self.radio  # room for the longest delay's sends (at most 2 N + 2 R a step)
        rad.reserve((rad.span + 1) * (2 * nt + 2 * n))
        self._publish_at_reset()
        self._next_fault()
        self._radio_args = (rad.ring, rad.chan, rad.ge, rad.wi, self.node_xy, self.robot_xy)
        self._args = (  # the step kernel's arrays (kernels.A_* name some positions)
            self.known, self.heard_done, self.first_heard, self.last_heard, self.work_units,
            self.b1_iters, self.k0, self.publish_at, self.t_publish, self.t_complete,
            self.completions, self.completer, self.taken_t, self.target, self.last_task,
            self.seg_start, self.next_tx, self.period, self.per_robot_completed, self.speed,
            self.req_units, self.can_radio, self.faults.status, self.active,
            self._no_end_of_work)
        self._tail = (  # typed once, so every config reuses the same compiled kernel
            float(cfg.dt), bool(self.thesis), self._b1_on, int(cfg.thesis_first_iteration),
            int(cfg.thesis_min_b1_iterations), float(cfg.radio.task_expiry),
            float(cfg.radio.beacon_period), int(cfg.thesis_period),
            int(cfg.thesis_b1_start), bool(cfg.thesis_feedback_gaps))

    def _publish_at_reset(self) -> None:
        """The tasks published at time 0, announced by the task board (radio node
        ``n_robots``) in one send."""
        ids = np.arange(int(np.searchsorted(self.publish_at, EPS, side="right")))
        if not len(ids):
            return
        self.t_publish[ids] = 0.0
        self.n_published = len(ids)
        radio, n = self.radio, len(ids)
        pos = radio.needs_positions
        radio.send(0, 0.0, np.full(n, self.n), self.node_xy[np.full(n, self.n)] if pos else None,
                   ids, rd.TIMED, rd.ANNOUNCE, self.robot_xy if pos else None)

    @property
    def segments(self) -> list[tuple[int, int, float, float]]:
        """The work segments ``(robot, task, t0, t1)`` so far."""
        self._sync_segments()
        return self._segs

    @segments.setter
    def segments(self, value: list) -> None:
        self._segs = list(value)
        self._seg_done = int(self._wi[kernels.WI_NSEG])

    def _sync_segments(self) -> None:
        """The kernel's segment rows not yet in :attr:`segments`, appended."""
        n, d = int(self._wi[kernels.WI_NSEG]), self._seg_done
        if n > d:
            self._seg_done = n
            self._segs.extend(
                (int(r), int(j), t0, t1) for r, j, t0, t1 in self._seg[d:n].tolist())

    def segment_room(self) -> bool:
        """Make room in the kernel's segment buffer for one step's segments (at most
        two per robot); returns whether the buffer was replaced by a larger one."""
        if int(self._wi[kernels.WI_NSEG]) + 2 * self.n <= len(self._seg):
            return False
        self._seg = np.concatenate([self._seg, np.zeros_like(self._seg)])
        return True

    # ------------------------------------------------------------------ step
    def step(self, tid: np.ndarray, n_slots: int, inbox_size: int):
        """Advance ``dt`` and build the env's observation arrays: step 1 (faults) here,
        steps 2 to 6 and the observation in one kernel call (``kernels.timed_step``).
        ``tid`` int64 ``(R,)``: each robot's target task id or -1 for idle (the API
        layer has already turned masked-out choices into -1; targets of robots that are
        not active are ignored). Returns ``(reward terms, (self, tasks, inbox,
        action_mask, slot ids, inbox overflow))``; the terms are ``task_completed``
        (count) and ``task_wait`` (task-seconds of waiting during the step)."""
        dt = self.cfg.dt
        wi, wf = self._wi, self._wf
        wf[WF_T] = t = round(wf.item(WF_T) + dt, 9)
        wi[WI_K] += 1
        if self.faults.any_fault:
            recs = self.fault_records_step = self.faults.step(t, self.n_completed)
            if recs:
                self._apply_faults(t, recs)
            self._next_fault()
        self.segment_room()
        out = self._k_step(
            tid, wi, wf, self._args, self._seg, self._completers, self._radio_args,
            self.radio.rng_list(), 0, self._tail, n_slots, inbox_size, self.n_deployed)
        if wi.item(kernels.WI_ERROR):
            raise RuntimeError(f"timed step: error bits {wi.item(kernels.WI_ERROR)}")
        ev = self.step_events = {"task_completed": wf.item(kernels.WF_COMPLETED),
                                 "task_wait": wf.item(kernels.WF_WAIT)}
        n_comp = wi.item(kernels.WI_NCOMPLETERS)
        self.step_completers = self._completers[:n_comp].tolist() if n_comp else []
        return ev, out

    @property
    def finished(self) -> bool:
        """Every task published and completed, or every robot failed."""
        return self.n_completed >= self.n_tasks or self.all_failed

    # ------------------------------------------------------------------ faults
    def _next_fault(self) -> None:
        """When the faults have something to do next (``Faults.next_t``, ``next_after``),
        in the step rows: the batch step leaves such a step to the Python step."""
        self._wf[kernels.WF_NEXT_FAULT] = self.faults.next_t
        self._wi[kernels.WI_FAULT_AFTER] = self.faults.next_after

    def _refresh_status(self) -> None:
        f = self.faults
        self.active[:] = f.active
        self.can_radio[:] = f.can_radio
        self.speed[:] = f.speed_factor
        self.all_failed = bool(f.failed.all())
        self.n_deployed = int((f.status != 0).sum() - f.failed.sum())

    def _apply_faults(self, t: float, recs: list) -> None:
        """Step 1's side effects: a failed or stalled robot drops its target (its
        segment ends at the previous step); a failed robot's task is orphaned."""
        for rec in recs:
            r = rec.robot
            if rec.kind not in ("fail", "stall"):
                continue
            j = int(self.target[r])
            if j >= 0:
                self.segments.append((r, j, float(self.seg_start[r]), t - self.cfg.dt))
                self.target[r] = -1
                self._k_set_targets(self.target, self.next_tx, self._wf)
            if rec.kind == "fail":
                held = [j] if j >= 0 else []
                self.fault_tasks[r] = (t, held)
                if j >= 0:  # orphaned: taken up again when another robot targets it
                    self.taken_t[j] = t if (self.target == j).any() else math.nan
        self._refresh_status()

    # ------------------------------------------------------------------ queries
    def window_closed(self, k_next: int, k0: np.ndarray) -> np.ndarray:
        """Thesis model: True where the feedback of a task first activated at step
        ``k0`` (-1 = never, array of any shape) is 0 at step ``k_next`` (never with
        ``thesis_feedback_gaps=False``)."""
        cfg = self.cfg
        p = (k_next + cfg.thesis_first_iteration - k0) % cfg.thesis_period
        closed = (k0 >= 0) & (p < cfg.thesis_b1_start)
        return closed if cfg.thesis_feedback_gaps else np.zeros_like(closed)

    def behaviour(self) -> np.ndarray:
        """Thesis model: behaviour in control of each robot's target on the last step,
        ``(R,)``: 0 none (idle, or cycle index below ``b1_start``), 1 DefaultBehavior1,
        2 DefaultBehavior2. Plain model: 1 while the robot has a target."""
        out = np.zeros(self.n, dtype=np.int64)
        w = np.flatnonzero(self.target >= 0)
        if not self.thesis:
            out[w] = 1
            return out
        cfg = self.cfg
        c = self.k + cfg.thesis_first_iteration - self.k0[w, self.target[w]]
        p = c % cfg.thesis_period
        out[w] = np.where(p >= cfg.thesis_b2_start, 2, np.where(p >= cfg.thesis_b1_start, 1, 0))
        return out

    def iterations(self) -> np.ndarray:
        """Thesis iteration index each (robot, task) will have on the next step,
        ``(R, N)`` (``k + 1 - k0``), -1 where the robot never activated the task."""
        c = self.k + 1 + self.cfg.thesis_first_iteration - self.k0
        return np.where(self.k0 >= 0, c, -1)

    # ------------------------------------------------------------------ metrics
    def metrics(self) -> dict[str, float]:
        n = self.n_published
        taken = {int(j): float(v) for j, v in enumerate(self.taken_t) if not math.isnan(v)}
        rec = recovery_times(self.fault_tasks, taken)
        dt = self.cfg.dt
        work = self.work_units * dt
        done = self.completer >= 0
        own = work[self.completer[done], np.flatnonzero(done)].sum()
        t0 = np.nanmin(self.t_publish) if n else math.nan
        extra = {
            "collisions": 0, "collisions_tree": 0, "collisions_robot": 0,
            "collisions_picker": 0, "distance_total": 0.0, "distance_mean": 0.0,
            "idle_share": float(self.idle_steps / max(self.deployed_steps, 1)),
            "messages_dropped_inbox": self.dropped_inbox,
            "invalid_actions": self.invalid_actions,
            "faults": len(self.faults.log),
            "recovery_time_mean": float(np.mean(rec)) if rec else math.nan,
            "activations": self.activations,
            "work_switches": self.work_switches,
            "redundant_finishes": self.redundant_finishes,
            "work_total": float(work.sum()),
            "work_wasted": float(work[:, done].sum() - own),
            "first_work_delay": float(self.first_work_t - t0),
            "tasks_per_robot_max": int(self.per_robot_completed.max()),
            "tasks_per_robot_min": int(self.per_robot_completed.min()),
        }
        return episode_metrics(t_now=self.t, t_publish=self.t_publish[:n],
                               t_complete=self.t_complete[:n],
                               completions=self.completions[:n],
                               radio_counts=self.radio.counts, extra=extra)
