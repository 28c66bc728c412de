"""The orchard world: one step function over struct-of-arrays state (:ref:`model §1 <model-1>`).

No gymnasium or pettingzoo here. :meth:`OrchardWorld.step` takes each robot's target
(``kind``, ``id``) and, in velocity mode, a twist, and advances the world by ``dt``:

1. faults and team changes fire;
2. pickers fill baskets; full baskets are published and announced on the radio;
   outstanding tasks are re-announced every ``beacon_period``;
3. targets are applied (ignored for robots that are busy or not active);
4. the navigator (task mode) or the twist (velocity mode) drives; the backend moves
   the bodies, preventing and counting collisions;
5. a claimant within ``pickup_radius`` of its task starts loading the whole basket
   (if it is still waiting and fits); a robot that finds its task gone forgets it;
   a robot with a load at its target base starts unloading;
6. loading / unloading timers run; completions broadcast FINISHED;
7. robots with an activity broadcast ACTIVATED at their period ρ_i;
8. the radio delivers what is due; announcements update each robot's known tasks.

State lives in numpy arrays over robots ``(R,)`` and (robot, task) pairs. Steps 3
to 6 are the kernels of :mod:`alliance_marl.envs.core.kernels` (targets, commands,
motion, arrivals, timers, phases: one call with the kinematic backend, two around the
pybullet step); the radio's sends and deliveries are the compiled functions of
:mod:`alliance_marl.envs.core.radio`. Steps 2 (the beacons and the end of work) and 7
are this module's step pieces, :func:`announce_py` and :func:`broadcast_py`, and step 8
is the radio's :func:`~alliance_marl.envs.core.radio.deliver_py` (the timed tasks' too):
the same functions run in the Python step (one compiled call each,
:func:`piece`) and inlined in the vector env's batch step
(:mod:`alliance_marl.envs.core.batched`); with ``kernels="python"`` they run as plain
Python. The rest of the step (faults, publications, completions) is Python, with scalar
element access, which costs less than numpy's per-call overhead for teams of up to tens
of robots.

The scalars the step advances (time, step, counters, the next beacon) live in two rows,
``OrchardWorld.wi`` and ``wf`` (``WI_*`` / ``WF_*`` positions), which the compiled
pieces read and write in place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from alliance_marl.envs.backends.factory import make_backend
from alliance_marl.envs.config import OrchardConfig, per_robot
from alliance_marl.envs.core import kernels
from alliance_marl.envs.core import radio as rd
from alliance_marl.envs.core.faults import Faults
from alliance_marl.envs.core.layout import Layout
from alliance_marl.envs.core.metrics import episode_metrics, recovery_times
from alliance_marl.envs.core.navigation import Navigator
from alliance_marl.envs.core.obs_layout import (
    PHASE_INITIAL,
    PHASE_LOAD_DONE,
    PHASE_LOADING,
    PHASE_UNLOAD_DONE,
    TARGET_BASE,
    TARGET_NONE,
    TARGET_TASK,
)
from alliance_marl.envs.core.rows import scalar_property
from alliance_marl.envs.core.tasks import WAITING, Pickers, TaskTable

END_OF_WORK = rd.END_OF_WORK  # task id of the "every basket collected" announcement

# The world's scalars, in two rows (``OrchardWorld.wi``, int64, and ``wf``, float64;
# one row per world of the vector env's batch, :mod:`alliance_marl.envs.core.batched`).
# ``wi`` starts with the world radio's row (``radio.RI_*``: counters, ring head and
# tail, error bits).
(WI_K, WI_NPUB, WI_NCOMP, WI_INVALID, WI_DROPPED, WI_WORK_DONE, WI_EOW_SENT, WI_NSTARTS,
 WI_PYTHON, WI_HITS, WI_FAULT_AFTER) = range(rd.N_RI, rd.N_RI + 11)
N_WI = rd.N_RI + 11
WF_T, WF_NEXT_BEACON, WF_NEXT_FULL, WF_MAX_TIME, WF_NEXT_FAULT = range(5)
N_WF = 5
_EPS = 1e-9


def announce_py(ring, chan, ge, wi, wf, pose, tasks, base_xy, beacon_period, rngs, b, k,
                t):
    """Step 2's announcements after the step's publications (``wi[WI_NPUB]`` tasks
    published, ``wi[WI_WORK_DONE]`` whether the work is done): every ``beacon_period``
    the waiting tasks are announced again (and the end of work once it is done); the end
    of work is announced as soon as it is done. ``tasks``: the task table's ``(state,
    source, pickup)``; ``rngs[b]`` the world's generator (the radio's draws)."""
    n = pose.shape[0]
    if t + _EPS >= wf[WF_NEXT_BEACON]:
        wf[WF_NEXT_BEACON] += beacon_period
        state, source, pickup = tasks
        first = wi[rd.RI_TAIL]
        for j in range(wi[WI_NPUB]):
            if state[j] == WAITING:
                rd.ring_send_py(ring, chan, wi, pose, rngs, b, k, t, n + max(source[j], 0),
                                j, rd.COLLECTION, rd.ANNOUNCE, pickup[j, 0], pickup[j, 1])
        rd.sent_py(ring, chan, ge, wi, rngs, b, k, first)
        if wi[WI_WORK_DONE]:
            eow_send_py(ring, chan, ge, wi, pose, base_xy, rngs, b, k, t)
    elif wi[WI_WORK_DONE] and not wi[WI_EOW_SENT]:
        eow_send_py(ring, chan, ge, wi, pose, base_xy, rngs, b, k, t)


def eow_send_py(ring, chan, ge, wi, pose, base_xy, rngs, b, k, t):
    """The end-of-work announcement (from the first base)."""
    first = wi[rd.RI_TAIL]
    rd.ring_send_py(ring, chan, wi, pose, rngs, b, k, t, pose.shape[0], END_OF_WORK,
                    rd.COLLECTION, rd.ANNOUNCE, base_xy[0, 0], base_xy[0, 1])
    rd.sent_py(ring, chan, ge, wi, rngs, b, k, first)
    wi[WI_EOW_SENT] = 1


def broadcast_py(ring, chan, ge, wi, pose, robots, radio, rngs, b, k, t):
    """Step 7: robots with a target send ACTIVATED at their period ρ_i, in robot order,
    one send call. ``robots``: ``(target_kind, target_id, next_tx, period)``;
    ``radio``: whose radio works."""
    lim = t + _EPS
    tkind, tid, next_tx, period = robots
    first = wi[rd.RI_TAIL]
    for r in range(tkind.shape[0]):
        if tkind[r] != TARGET_NONE and next_tx[r] <= lim and radio[r]:
            next_tx[r] = t + period[r]
            typ = rd.RETURN if tkind[r] == TARGET_BASE else rd.COLLECTION
            rd.ring_send_py(ring, chan, wi, pose, rngs, b, k, t, r, tid[r], typ,
                            rd.ACTIVATED, pose[r, 0], pose[r, 1])
    rd.sent_py(ring, chan, ge, wi, rngs, b, k, first)


_PIECES = ("eow_send_py", "announce_py", "broadcast_py")
_python = {name: globals()[name] for name in _PIECES}
_compiled: dict[str, object] = {}


def compile_pieces() -> None:
    """Point this module's step pieces (:data:`_PIECES`) at their compiled versions,
    inlined into what calls them (the orchard's batch step calls them through this
    module); the radio's pieces are compiled first. Compiled, or loaded from numba's
    cache, once."""
    if _compiled:
        return
    import numba

    rd.compile_pieces()
    g = globals()
    jit = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")
    for name in _PIECES:
        g[name] = _compiled[name] = jit(_python[name])


def piece(name: str, compiled: bool = True):
    """The step piece ``name`` (``"announce"``, ``"broadcast"``, or the radio's
    ``"deliver"``): compiled, or the plain Python function (``compiled=False``,
    ``kernels="python"``)."""
    key = f"{name}_py"
    if name == "deliver":
        if not compiled:
            return rd._python_pieces[key]
        rd.compile_pieces()
        return getattr(rd, key)
    if not compiled:
        return _python[key]
    compile_pieces()
    return _compiled[key]


class OrchardWorld:
    """Core simulation state and step. Create once per env; call :meth:`reset`.

    The scalars that the step advances live in two rows, :attr:`wi` (int64, ``WI_*``;
    it starts with the radio's ``RI_*`` row: :meth:`Radio.bind <alliance_marl.envs.core.
    radio.Radio.bind>`) and :attr:`wf` (float64, ``WF_*``); the attributes below are
    properties over them. The vector env's fast path makes these rows views of its
    batch arrays (``FastPath.attach``), so the world object is current whichever side
    ran its step."""

    t = scalar_property("t", "wf", WF_T, float)
    next_beacon = scalar_property("next_beacon", "wf", WF_NEXT_BEACON, float)
    k = scalar_property("k", "wi", WI_K, int)
    invalid_actions = scalar_property("invalid_actions", "wi", WI_INVALID, int)
    dropped_inbox = scalar_property("dropped_inbox", "wi", WI_DROPPED, int)
    _eow_sent = scalar_property("_eow_sent", "wi", WI_EOW_SENT, bool)

    def __init__(self, cfg: OrchardConfig) -> None:
        self.cfg = cfg
        self.layout = Layout.from_config(cfg)
        self.backend = make_backend(cfg, self.layout)
        n = cfg.n_robots
        self.n = n
        self.capacity = per_robot(cfg.capacity, n)
        self.threshold = per_robot(cfg.threshold, n)
        self.v_max0 = per_robot(cfg.v_max, n)
        self.w_max0 = per_robot(cfg.w_max, n)
        self.load_time = per_robot(cfg.load_time, n)
        self.unload_time = per_robot(cfg.unload_time, n)
        self.n_tasks_total = len(cfg.schedule) if cfg.schedule else (
            cfg.n_pickers * cfg.baskets_per_picker)
        self.ray_offsets = self.backend.ray_offsets if hasattr(self.backend, "ray_offsets") \
            else np.zeros(cfg.n_rays)
        self.stop_task = np.full(n, 0.5 * cfg.pickup_radius)
        self.stop_base = np.full(n, 0.5 * cfg.base_radius)
        self.nav = Navigator(self.layout, n, self.ray_offsets, cfg.dt)
        compiled = kernels.use_compiled(cfg)
        # the kinematic backend: steps 3 to 6 run as one kernel
        self._fused = cfg.physics == "kinematic"
        self._k_drive = kernels.kernel("world_drive" if self._fused else "drive_begin", compiled)
        self._k_end = None if self._fused else kernels.kernel("drive_end", compiled)
        self._k_finish = kernels.kernel("drive_finish", compiled)
        self._k_announce = piece("announce", compiled)
        self._k_broadcast = piece("broadcast", compiled)
        self._k_deliver = piece("deliver", compiled)
        self.wi = np.zeros(N_WI, dtype=np.int64)
        self.wf = np.zeros(N_WF)
        self._no_twist = np.zeros((n, 2))
        self._free = np.zeros(n, dtype=bool)
        self._phase_before = np.zeros(n, dtype=np.int64)
        self._starts = np.zeros((n, 2), dtype=np.int64)
        self._done = np.zeros(n, dtype=np.int64)

    # ------------------------------------------------------------------ reset
    def reset(self, rng: np.random.Generator) -> None:
        cfg, n = self.cfg, self.n
        self.rng = rng
        self.wi[:] = 0  # in place: the fast path's batch rows stay bound
        self.wf[:] = 0.0
        self.tasks = TaskTable(self.n_tasks_total)
        self.pickers = Pickers(cfg, self.layout, rng)
        self.schedule = sorted(cfg.schedule, key=lambda s: s[0])
        self.sched_i = 0
        n_sources = max(1, self.pickers.n)
        self.radio = rd.Radio(cfg.radio, n, n_sources, cfg.dt, rng,
                              compiled=kernels.use_compiled(cfg))
        self.radio.bind(self.wi)
        self.faults = Faults(cfg.faults, n, rng)
        if cfg.broadcast_period is None:
            self.period = rng.uniform(cfg.broadcast_period_min, cfg.broadcast_period_max, n)
        else:
            self.period = per_robot(cfg.broadcast_period, n)
        self.next_tx = np.zeros(n)
        self.next_beacon = cfg.radio.beacon_period
        self.nav.reset()
        pose = self._start_poses()
        self.backend.reset(pose, self.pickers.xy)
        self.load = np.zeros(n)
        self.delivered = 0
        self.phase = np.full(n, PHASE_INITIAL, dtype=np.int64)
        self.busy_left = np.zeros(n)
        self.busy_task = np.full(n, -1, dtype=np.int64)
        self.target_kind = np.zeros(n, dtype=np.int64)
        self.target_id = np.full(n, -1, dtype=np.int64)
        self.odometry = np.zeros(n)
        self.v_ach = np.zeros(n)
        self.w_ach = np.zeros(n)
        cap = self.tasks.capacity
        self.known = np.zeros((n, cap), dtype=bool)
        self.heard_done = np.zeros((n, cap), dtype=bool)
        self.first_heard = np.full((n, cap), np.nan)
        self.last_heard = np.full((n, cap), np.nan)
        self.work_over = np.zeros(n, dtype=bool)
        self.collisions = np.zeros((3, n), dtype=np.int64)  # tree, robot, picker
        self.idle_time = np.zeros(n)
        self.deployed_time = np.zeros(n)
        self.inbox_rcv, self.inbox_msgs = rd._EMPTY_R, rd._EMPTY_M
        self.fault_tasks: dict[int, tuple[float, list[int]]] = {}
        self.taken: dict[int, float] = {}
        self.step_events: dict[str, float] = {}
        self.fault_records: list = []
        self._robots = (self.target_kind, self.target_id, self.next_tx, self.period)
        self._news = (self.known, self.heard_done, self.work_over, self.first_heard,
                      self.last_heard)  # what deliveries change (deliver_py)
        # the drive kernels' arguments that are the same all episode
        tasks, cfg = self.tasks, self.cfg
        self._world_args = (
            self.phase, self.target_kind, self.target_id, self.load, self.capacity,
            self.busy_left, self.busy_task, self.load_time, self.unload_time, self.known,
            self.v_max0, self.w_max0, self.faults.speed_factor, tasks.pickup,
            self.layout.base_xy, self.stop_task, self.stop_base, self.v_ach, self.w_ach,
            self.odometry, self.collisions, self.deployed_time, self.idle_time,
            self.nav.kernel_state, cfg.dt)
        self._task_args = (tasks.state, tasks.amount, tasks.loader, tasks.t_load_start,
                           cfg.pickup_radius ** 2, cfg.base_radius ** 2, cfg.base_radius)
        self._out_args = (self._free, self._phase_before, self._starts, self._done)
        if self._fused:
            be = self.backend
            self._drive_args = (*self._world_args, be.kernel_motion, be.prev_hit,
                                *self._task_args, *self._out_args)
            """world_drive's last argument, ``drive`` (also used by the vector env)."""

    def _start_poses(self) -> np.ndarray:
        """Configured poses, or free grid cells nearest to the first base (facing +x)."""
        cfg, n, lay = self.cfg, self.n, self.layout
        if cfg.start_poses is not None:
            return np.asarray(cfg.start_poses, dtype=np.float64)
        r = cfg.robot_radius
        gap = 2 * r + 0.3
        xs = np.arange(r + 0.1, lay.width - r, gap)
        ys = np.arange(r + 0.1, lay.height - r, gap)
        gx, gy = np.meshgrid(xs, ys)
        cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
        tc = lay.tree_xy[lay.nearest_tree(cells)]
        ok = np.hypot(*(cells - tc).T) > lay.tree_radius + r + 0.15
        if len(self.pickers.xy):
            dp = np.linalg.norm(cells[:, None] - self.pickers.xy[None], axis=2)
            ok &= (dp > cfg.picker_radius + r + 0.15).all(axis=1)
        cells = cells[ok]
        d = np.hypot(*(cells - lay.base_xy[0]).T)
        cells = cells[np.argsort(d, kind="stable")[:n]]
        if len(cells) < n:
            raise ValueError(f"orchard.n_robots = {n}: the field has room for {len(cells)}")
        return np.concatenate([cells, np.zeros((n, 1))], axis=1)

    # ------------------------------------------------------------------ queries
    @property
    def tasks_capacity(self) -> int:
        return max(1, self.n_tasks_total)

    @property
    def present(self) -> np.ndarray:
        """(R,) bool: physically in the field (deployed; failed robots stay as obstacles)."""
        return self.faults.present

    def sensed_pose(self) -> np.ndarray:
        p = self.backend.pose.copy()
        if self.cfg.gps_noise > 0:
            p[:, :2] += self.rng.normal(0.0, self.cfg.gps_noise, (self.n, 2))
        if self.cfg.compass_noise > 0:
            p[:, 2] += self.rng.normal(0.0, self.cfg.compass_noise, self.n)
        return p

    # ------------------------------------------------------------------ step
    def step(self, kind: Sequence[int], tid: Sequence[int], twist: np.ndarray | None,
             valid: Sequence[bool], pose: np.ndarray, prox: np.ndarray) -> dict[str, float]:
        """Advance ``dt``. ``kind, tid (R,)`` targets; ``valid (R,)`` False where the
        chosen target was masked out (treated as idle); ``twist (R, 2)`` normalised
        (v, ω) in velocity mode; ``pose``/``prox`` what the robots sensed (the last
        observation). Returns this step's reward terms."""
        dt = self.cfg.dt
        self.t = round(self.t + dt, 9)
        self.k += 1
        t = self.t
        ev = {"task_completed": 0.0, "apples_delivered": 0.0, "picker_wait": 0.0,
              "collision": 0.0}
        self.step_events = ev
        # this step's completed tasks, delivered apples and collisions per robot (3, R)
        per_robot_ev = np.zeros((3, self.n))
        self.per_robot_events = per_robot_ev
        self._fault_step(t)
        self._publish(t)

        self._drive(t, dt, kind, tid, twist, valid, pose, prox)
        ev["picker_wait"] = (self.tasks.n - self.tasks.n_completed) * dt  # baskets waiting

        self._broadcast(t)
        self._deliver(t)
        return ev

    def _drive(self, t: float, dt: float, kind: Sequence[int], tid: Sequence[int],
               twist: np.ndarray | None, valid: Sequence[bool], pose: np.ndarray,
               prox: np.ndarray) -> None:
        """Steps 3 to 6 (module docstring) and the deployed / idle bookkeeping, as the
        drive kernels (``kernels.world_drive_py``, or ``drive_begin_py`` and
        ``drive_end_py`` around the pybullet step). Completions (rare) return to
        Python."""
        be, f = self.backend, self.faults
        use_twist = twist is not None
        present = self.present
        dep = (present & ~f.failed) if f.any_fault else present
        kind = np.asarray(kind, dtype=np.int64)
        tid = np.asarray(tid, dtype=np.int64)
        valid = np.asarray(valid, dtype=np.bool_)
        twist = twist if use_twist else self._no_twist
        robot_hits = self.per_robot_events[2]
        if self._fused:
            new, invalid, hits, n_starts, n_done = self._k_drive(
                kind, tid, valid, twist, use_twist, f.active, present, dep, pose, prox,
                be.pose, be.picker_xy, robot_hits, t, self._drive_args)
            be.pose = new
        else:
            (ph, tk, ti, load, cap, busy, busy_task, lt, ut, known, v0, w0, sf, pickup,
             base_xy, stop_t, stop_b, v_ach, w_ach, odo, coll, dep_t, idle_t, nav,
             _) = self._world_args
            invalid, v, w = self._k_drive(
                kind, tid, valid, twist, use_twist, f.active, pose, prox, ph, tk, ti, v0, w0,
                sf, pickup, base_xy, stop_t, stop_b, v_ach, nav, self._free,
                self._phase_before)
            res = be.step(v, w, present, dt)
            rising = np.stack([res.hit_tree, res.hit_robot, res.hit_picker])
            new = be.pose
            hits, n_starts, n_done = self._k_end(
                new, np.asarray(res.v, dtype=float), np.asarray(res.w, dtype=float),
                np.asarray(res.distance, dtype=float), rising, robot_hits, t, f.active, dep,
                self._free, ph, self._phase_before,
                (tk, ti, load, cap, busy, busy_task, lt, ut, known, pickup, base_xy, v_ach,
                 w_ach, odo, coll, dep_t, idle_t, dt), self._task_args, self._starts,
                self._done)
        self.invalid_actions += invalid
        if hits:
            self.step_events["collision"] += float(hits)
        if n_starts:
            for j in self._starts[:n_starts, 1].tolist():
                self.taken.setdefault(j, t)
        if n_done:
            self._complete(t, self._done[:n_done].tolist())
            self._k_finish(new, self._free, self.phase, self._phase_before, self.target_kind,
                           self.target_id, self.layout.base_xy, self.cfg.base_radius, dep,
                           self.deployed_time, self.idle_time, dt)

    def _complete(self, t: float, done: list[int]) -> None:
        """Finish the loads and unloads of robots ``done`` (in robot order)."""
        for r in done:
            j = int(self.busy_task[r])
            if self.phase[r] == PHASE_LOADING:
                self.load[r] += self.tasks.amount[j]
                self.tasks.complete(j, t)
                self.step_events["task_completed"] += 1
                self.per_robot_events[0, r] += 1
                self.known[r, j] = False
                self.heard_done[r, j] = True
                p = self.tasks.source[j]
                if p >= 0:
                    self.pickers.basket_collected(int(p))
                    self.backend.move_pickers(self.pickers.xy)
                self._send_one(t, r, j, rd.COLLECTION, rd.FINISHED)
                self.phase[r] = PHASE_LOAD_DONE
            else:
                amount = self.load[r]
                self.delivered += amount
                self.step_events["apples_delivered"] += amount
                self.per_robot_events[1, r] += amount
                self.load[r] = 0.0
                self._send_one(t, r, j, rd.RETURN, rd.FINISHED)
                self.phase[r] = PHASE_UNLOAD_DONE
            self.busy_left[r] = 0.0
            self.busy_task[r] = -1
            self.target_kind[r], self.target_id[r] = TARGET_NONE, -1

    # ------------------------------------------------------------------ tasks
    def _publish(self, t: float) -> None:
        tasks, pk, r = self.tasks, self.pickers, self.n
        full = pk.step(t)
        if len(full):
            ids = tasks.publish(t, pk.pickup_xy[full], pk.draw_amounts(len(full)), full)
            pk.basket_published(full, ids)
            self._announce(t, r + full, pk.pickup_xy[full], ids)
        while self.sched_i < len(self.schedule) and self.schedule[self.sched_i][0] <= t + 1e-9:
            ts, x, y, a = self.schedule[self.sched_i]
            ids = tasks.publish(t, np.array([[x, y]]), np.array([a]), np.array([-1]))
            self._announce(t, np.array([r]), np.array([[x, y]]), ids)
            self.sched_i += 1
        wi = self.wi
        done = self.work_done
        if t + _EPS < self.wf.item(WF_NEXT_BEACON) and (wi.item(WI_EOW_SENT) or not done):
            return  # neither a beacon nor the end of work (announce_py does nothing)
        wi[WI_NPUB], wi[WI_WORK_DONE] = tasks.n, done
        rad = self.radio
        rad.reserve(wi.item(rd.RI_TAIL) - wi.item(rd.RI_HEAD) + tasks.n + 1)
        self._k_announce(rad.ring, rad.chan, rad.ge, wi, self.wf, self.backend.pose,
                         (tasks.state, tasks.source, tasks.pickup), self.layout.base_xy,
                         self.cfg.radio.beacon_period, rad.rng_list(), 0, self.k, t)

    def _announce(self, t: float, src: np.ndarray, xy: np.ndarray, ids: np.ndarray) -> None:
        self.radio.send(self.k, t, src, xy, ids, rd.COLLECTION, rd.ANNOUNCE,
                        self.backend.pose[:, :2])

    @property
    def work_done(self) -> bool:
        """Every basket has been published and collected."""
        return (self.tasks.n_completed >= self.tasks.n and self.tasks.n == self.n_tasks_total
                and self.sched_i >= len(self.schedule) and self.pickers.finished)

    # ------------------------------------------------------------------ radio
    def _send_one(self, t: float, r: int, task: int, ttype: int, kind: int) -> None:
        if self.faults.can_radio[r]:
            self.radio.send(self.k, t, np.array([r]), self.backend.pose[r:r + 1, :2],
                            np.array([task]), ttype, kind, self.backend.pose[:, :2])

    def _broadcast(self, t: float) -> None:
        """Step 7 (:func:`broadcast_py`); no call when no robot's period is due (the
        piece would send nothing and draw nothing)."""
        if self.next_tx.min() > t + _EPS:
            return
        rad, wi = self.radio, self.wi
        rad.reserve(wi.item(rd.RI_TAIL) - wi.item(rd.RI_HEAD) + self.n)
        ok = self.faults.can_radio if self.faults.any_fault else rad._ones
        self._k_broadcast(rad.ring, rad.chan, rad.ge, wi, self.backend.pose,
                          self._robots, ok, rad.rng_list(), 0, self.k, t)

    def _deliver(self, t: float) -> None:
        rad = self.radio
        if rad.nothing_due(self.k):
            self.inbox_rcv, self.inbox_msgs = rd._EMPTY_R, rd._EMPTY_M
            return
        ok = self.faults.can_radio if self.faults.any_fault else rad._ones
        self.inbox_rcv, self.inbox_msgs = self._k_deliver(
            rad.ring, rad.wi, self._news, ok, self.cfg.radio.task_expiry, False,
            rad.jittered, self.k, t)

    # ------------------------------------------------------------------ faults
    def _fault_step(self, t: float) -> None:
        recs = self.faults.step(t, self.tasks.n_completed)
        self.fault_records = recs
        for rec in recs:
            r = rec.robot
            if rec.kind == "fail":
                held = []
                if self.target_kind[r] == TARGET_TASK:
                    held.append(int(self.target_id[r]))
                if self.phase[r] == PHASE_LOADING:
                    j = int(self.busy_task[r])
                    self.tasks.reopen(j)
                    self.taken.pop(j, None)
                    held.append(j)
                self.fault_tasks[r] = (t, sorted(set(held)))
                for j in set(held):
                    self.taken.pop(j, None)
                self.phase[r] = PHASE_INITIAL
                self.busy_left[r], self.busy_task[r] = 0.0, -1
                self.target_kind[r], self.target_id[r] = TARGET_NONE, -1
            elif rec.kind == "join":
                b = self.faults.join_base[r]
                bx, by = self.layout.base_xy[b]
                off = self.cfg.base_radius + self.cfg.robot_radius + 0.2
                self.backend.place(r, np.array([bx + off, by, 0.0]))

    # ------------------------------------------------------------------ metrics
    def metrics(self) -> dict[str, float]:
        tasks, n = self.tasks, self.tasks.n
        failed = self.faults.failed
        rec = recovery_times(self.fault_tasks, self.taken)
        extra = {
            "apples_published": int(tasks.amount[:n].sum()),
            "apples_waiting": tasks.apples_waiting(),
            "apples_on_board": float(self.load[~failed].sum()),
            "apples_delivered": float(self.delivered),
            "apples_stranded": float(self.load[failed].sum()),
            "collisions": int(self.collisions.sum()),
            "collisions_tree": int(self.collisions[0].sum()),
            "collisions_robot": int(self.collisions[1].sum()),
            "collisions_picker": int(self.collisions[2].sum()),
            "distance_total": float(self.odometry.sum()),
            "distance_mean": float(self.odometry.mean()),
            "idle_share": float(self.idle_time.sum() / max(self.deployed_time.sum(), 1e-9)),
            "messages_dropped_inbox": self.dropped_inbox,
            "invalid_actions": self.invalid_actions,
            "faults": len(self.faults.log),
            "recovery_time_mean": float(np.mean(rec)) if rec else math.nan,
        }
        return episode_metrics(t_now=self.t, t_publish=tasks.t_publish[:n],
                               t_complete=tasks.t_complete[:n],
                               completions=tasks.completions[:n],
                               radio_counts=self.radio.counts, extra=extra)

    @property
    def finished(self) -> bool:
        """Scheduled work done and every apple on a working robot delivered, or no
        robot can ever act again."""
        if self.work_done and self.load[~self.faults.failed].sum() == 0:
            return True
        return bool(self.faults.failed.all())
