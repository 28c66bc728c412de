"""The orchard vector env's fast path: every world of a batch advanced by one compiled
call per step (:class:`FastPath`; used by :mod:`alliance_marl.envs.vector`).

A world's step is the single env's ``OrchardEnv._advance``: the action parse and the
mask check, ``OrchardWorld.step`` and the observation. For a world in scope (see
:func:`out_of_scope`) most steps have no event that needs the numpy random generator
or the task table's bookkeeping, and :func:`batch_step_py` runs them for all worlds at
once, calling the same compiled kernels as the single env (``world_drive``,
``proximity``, ``observe_into``, the body of ``observe``) and replacing the Python
rest of the step by small compiled functions with the same operations in the same
order (inlined into :func:`step_world_py`):

- :func:`python_due_py`: whether the step has a rare event; the world is then left
  untouched and :meth:`FastPath.python_step` runs the single env's own Python step for
  it (a fault or team change is due; a basket becomes full: publishing draws its
  amount; or a loading / unloading timer runs out: the completion draws the picker's
  next fill time);
- :func:`parse_actions_py`: ``OrchardEnv._advance``'s action parse and mask check;
- the world's own step pieces (:mod:`alliance_marl.envs.core.world`, the functions the
  Python step calls too): :func:`~alliance_marl.envs.core.world.announce_py`, the
  beacons and the end-of-work announcement of ``OrchardWorld._publish``;
  :func:`~alliance_marl.envs.core.world.broadcast_py`, ``OrchardWorld._broadcast``
  (ACTIVATED at each robot's period); and the radio's
  :func:`~alliance_marl.envs.core.radio.deliver_py`, ``OrchardWorld._deliver``;
- the radio (:mod:`alliance_marl.envs.core.radio`): each world's ``Radio`` keeps its
  messages in flight in a ring buffer, and the step inlines the radio module's own
  functions on its arrays (:func:`~alliance_marl.envs.core.radio.ring_send_py` per
  broadcast, :func:`~alliance_marl.envs.core.radio.sent_py` after each send call, the
  rows due by :func:`~alliance_marl.envs.core.radio.due_rows_py`), the functions that
  ``Radio.send`` and ``Radio.collect`` call when the world's Python step runs;
- the end of :func:`step_world_py`: ``OrchardEnv._observe_arrays`` (GPS / compass
  noise, :func:`sense_py`; rays and the observation kernel) written straight into the
  batch arrays; :func:`rewards_py`: the reward sums.

Each piece takes the arrays it uses, not the world's tuple: numba counts a reference
(an atomic increment and decrement) for every array a function receives, inlined or
not, and a world's tuple holds about a hundred. :func:`step_world_py` reads the tuple
once per step. Passing the whole tuple to each piece cost about 800 of these pairs per
world and step; reading it once, about 400 (most of them now the kernels' own
arguments), and the step at B = 256 ran about 1.5x faster.

The loss and noise draws come from the world's own ``numpy.random.Generator``, passed
to the compiled code in a typed List of its own (numba's ``Generator`` support runs
NumPy's algorithms on the same bit generator), one scalar draw at a time in the order
the Python step draws, so the stream and every value match. The draws are calls
(``radio.uniform_py``, :func:`normal_py`), not inlined: inlined, the generator code made
the step of every world slower, drawing or not.
Out of scope (:func:`out_of_scope`): scripted task drops, velocity mode, pybullet,
``invalid_action`` other than ``"ignore"``.

The Python step of a world sends into the same ring buffer (the world's radio, whose
counters, head and tail live in the world's ``wi`` row: ``Radio.bind``), so messages
keep their order whichever side sends them; a Python step whose sends grow the ring
hands the new arrays to the compiled steps (:meth:`FastPath.from_python`). The world's
scalars that the compiled steps advance (time, step, counters) live in the ``wi`` /
``wf`` rows of the batch: the world's own ``wi`` / ``wf`` rows (``OrchardWorld``'s
attributes of those names are properties over them) become views of them, so the world
is current after every step.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from alliance_marl.envs.core import kernels
from alliance_marl.envs.core import radio as rd
from alliance_marl.envs.core import world as world_mod
from alliance_marl.envs.core.obs_layout import (
    PHASE_LOADING,
    PHASE_UNLOADING,
    TARGET_BASE,
    TARGET_NONE,
    TARGET_TASK,
)
from alliance_marl.envs.core.rows import bind_rows
from alliance_marl.envs.core.typed_lists import set_item, typed_list
from alliance_marl.envs.core.world import (  # the world's rows (OrchardWorld.wi / wf)
    _EPS,
    N_WF,
    N_WI,
    WF_MAX_TIME,
    WF_NEXT_FAULT,
    WF_NEXT_FULL,
    WF_T,
    WI_DROPPED,
    WI_FAULT_AFTER,
    WI_HITS,
    WI_INVALID,
    WI_K,
    WI_NCOMP,
    WI_NPUB,
    WI_NSTARTS,
    WI_PYTHON,
    WI_WORK_DONE,
)

WI_ERROR = rd.RI_ERROR
ERR_RING_FULL, ERR_COMPLETION = rd.ERR_RING_FULL, 2  # wi[WI_ERROR]: a broken invariant


class WorldArrays(NamedTuple):
    """One world's arrays (the world's own objects, updated in place) and constants, as
    the compiled step sees them; rebuilt when the world resets."""

    drive: tuple  # OrchardWorld._drive_args: world_drive's last argument
    pose: np.ndarray  # backend.pose (R, 3), kept as one object
    picker_xy: np.ndarray  # backend.picker_xy (P, 2), kept as one object
    sensed: np.ndarray  # OrchardEnv._pose: the last observation's sensed pose
    prox: np.ndarray  # OrchardEnv._prox: the last observation's rays (R, K)
    mask: np.ndarray  # OrchardEnv._mask (R, n_targets) int8
    slots: np.ndarray  # OrchardEnv._slots (R, S) task ids
    no_twist: np.ndarray
    flags: np.ndarray  # (4, R) bool rows F_ACTIVE, ...: Faults.active, present, deployed
    # and not failed, can_radio; refreshed after every Python step (the only steps that
    # change a robot's status)
    status: np.ndarray
    phase: np.ndarray
    target_kind: np.ndarray
    target_id: np.ndarray
    load: np.ndarray
    capacity: np.ndarray
    threshold: np.ndarray
    busy_left: np.ndarray
    v_ach: np.ndarray
    w_ach: np.ndarray
    odometry: np.ndarray
    v_max0: np.ndarray
    speed_factor: np.ndarray
    work_over: np.ndarray
    known: np.ndarray
    heard_done: np.ndarray
    first_heard: np.ndarray
    last_heard: np.ndarray
    next_tx: np.ndarray
    period: np.ndarray
    amount: np.ndarray
    pickup: np.ndarray
    task_state: np.ndarray
    source: np.ndarray  # the picker of each task
    base_xy: np.ndarray
    tmpl: np.ndarray  # OrchardEnv._self_template
    ray: tuple  # proximity's arguments before picker_xy (ray offsets, window, cells)
    ray_mid: tuple  # ... between picker_xy and present
    ray_end: tuple  # ... after present
    weights: np.ndarray  # reward weights (task, apples, picker_wait, collision)
    shared: bool  # team-shared reward
    dt: float
    n_slots: int
    n_targets: int
    inbox_size: int
    beacon_period: float
    wi: np.ndarray  # this world's row of FastPath.wi (it starts with the radio's row)
    wf: np.ndarray  # ... of FastPath.wf
    ring: tuple  # the world radio's Radio.ring: its messages in flight
    chan: tuple  # ... Radio.chan: (fixed_steps, comm_range ** 2, loss_prob, latency,
    # jitter, dt)
    ge: tuple  # ... Radio.ge: the Gilbert-Elliott chains (the radio's own) and parameters
    expiry: float  # task_expiry (inf: never)
    gps_noise: float
    compass_noise: float

# ---------------------------------------------------------------- compiled pieces
# The compiled code gets each world as a plain tuple (a typed List of NamedTuples is
# slow to index) and reads its fields by these constant positions: w[W_PHASE] is
# WorldArrays.phase.
(W_DRIVE, W_POSE, W_PICKER_XY, W_SENSED, W_PROX, W_MASK, W_SLOTS, W_NO_TWIST, W_FLAGS,
 W_STATUS, W_PHASE, W_TARGET_KIND, W_TARGET_ID, W_LOAD,
 W_CAPACITY, W_THRESHOLD, W_BUSY_LEFT, W_V_ACH, W_W_ACH, W_ODOMETRY, W_V_MAX0,
 W_SPEED_FACTOR, W_WORK_OVER, W_KNOWN, W_HEARD_DONE, W_FIRST_HEARD, W_LAST_HEARD,
 W_NEXT_TX, W_PERIOD, W_AMOUNT, W_PICKUP, W_TASK_STATE, W_SOURCE, W_BASE_XY, W_TMPL, W_RAY,
 W_RAY_MID, W_RAY_END, W_WEIGHTS, W_SHARED, W_DT, W_N_SLOTS, W_N_TARGETS, W_INBOX_SIZE,
 W_BEACON_PERIOD, W_WI, W_WF, W_RING, W_CHAN, W_GE, W_EXPIRY, W_GPS_NOISE,
 W_COMPASS_NOISE) = range(53)
F_ACTIVE, F_PRESENT, F_DEP, F_RADIO = range(4)  # rows of WorldArrays.flags
assert WorldArrays._fields.index("compass_noise") == W_COMPASS_NOISE == 52
assert WorldArrays._fields.index("ring") == W_RING
_world_drive = kernels.world_drive_py
_observe_into = kernels.observe_into_py
_proximity = kernels.proximity_py


def parse_actions_py(acts, mask, slots, n_slots, kind, tid, valid, bad):
    """``OrchardEnv._advance``'s parse: target kind and id per robot; an action outside
    the mask (or an empty slot) is invalid (``bad``)."""
    for i in range(acts.shape[0]):
        a = acts[i]
        ok = mask[i, a] != 0
        kind[i], tid[i] = TARGET_NONE, -1
        if a == 0:
            pass
        elif a <= n_slots:
            kind[i] = TARGET_TASK
            tid[i] = slots[i, a - 1]
            ok = ok and tid[i] >= 0
        else:
            kind[i], tid[i] = TARGET_BASE, a - 1 - n_slots
        valid[i] = ok
        bad[i] = not ok


def python_due_py(wi, wf, phase, active, busy_left, dt, t):
    """Whether the step at time ``t`` has an event for the Python step: a fault or team
    change due (``Faults.step``: a scheduled event's time or task count, a stall or
    radio fault ending, a random failure; :meth:`FastPath.refresh_faults` keeps the
    earliest), a basket full (``Pickers.step``; publishing draws the amount) or a
    loading / unloading timer running out (``_busy_timers``; the completion draws the
    picker's next fill time). A timer started this step cannot run out
    (:func:`out_of_scope` checks the load times)."""
    if wf[WF_NEXT_FAULT] <= t + _EPS or wi[WI_NCOMP] >= wi[WI_FAULT_AFTER]:
        return True
    if not (t + _EPS < wf[WF_NEXT_FULL]):
        return True
    for r in range(phase.shape[0]):
        ph = phase[r]
        if (ph == PHASE_LOADING or ph == PHASE_UNLOADING) and active[r] \
                and busy_left[r] - dt <= _EPS:
            return True
    return False


def normal_py(rngs, b, scale):
    """One ``Generator.normal(0.0, scale)`` draw of world ``b`` (a call, not inlined)."""
    return rngs[b].normal(0.0, scale)


def sense_py(pose, sensed, gps, compass, rngs, b):
    """``OrchardWorld.sensed_pose``: the pose plus GPS noise (the (R, 2) draws) and
    compass noise (then the R headings)."""
    n = pose.shape[0]
    sensed[:, :] = pose
    if gps > 0:
        for r in range(n):
            for c in range(2):
                sensed[r, c] += normal_py(rngs, b, gps)
    if compass > 0:
        for r in range(n):
            sensed[r, 2] += normal_py(rngs, b, compass)


def rewards_py(weights, shared, picker_wait, collisions, robot_hits, out):
    """``OrchardEnv._advance``'s rewards for a step without completions (the terms
    ``task_completed`` and ``apples_delivered`` are 0.0), sums in the same order."""
    w0, w1, w2, w3 = weights[0], weights[1], weights[2], weights[3]
    n = out.shape[0]
    if shared:
        team = 0.0 * w0 + 0.0 * w1 + picker_wait * w2 + collisions * w3
        for r in range(n):
            out[r] = team
    else:
        shared_part = (picker_wait * w2) / n
        for r in range(n):
            out[r] = 0.0 * w0 + 0.0 * w1 + robot_hits[r] * w3 + shared_part


def step_world_py(worlds, rngs, b, acts, times, out, rewards, invalid):
    """World ``b``'s step; returns its truncation flag and its time, or leaves the
    world untouched when the step has an event for Python (``wi[WI_PYTHON]`` = 1).

    The world's arrays are read from its tuple here, once, and each piece gets the
    arrays it uses: numba counts a reference to every array a function binds, and a
    world has about ninety. The drive and observation kernels are compiled into this
    step (``kernels._INLINED``), where most of their counts are pruned; the rays, called
    with the world's ray tuples spread, are a call."""
    w = worlds[b]
    wi, wf, pose, flags = w[W_WI], w[W_WF], w[W_POSE], w[W_FLAGS]
    k = wi[WI_K] + 1
    if k >= times.shape[0]:
        wi[WI_PYTHON] = 1
        return False, wf[WF_T]
    t = times[k]
    phase, dt = w[W_PHASE], w[W_DT]
    if python_due_py(wi, wf, phase, flags[F_ACTIVE], w[W_BUSY_LEFT], dt, t):
        wi[WI_PYTHON] = 1
        return False, wf[WF_T]
    wi[WI_PYTHON] = 0
    wi[WI_K] = k
    wf[WF_T] = t
    ring, chan, ge = w[W_RING], w[W_CHAN], w[W_GE]
    world_mod.announce_py(ring, chan, ge, wi, wf, pose,
                          (w[W_TASK_STATE], w[W_SOURCE], w[W_PICKUP]), w[W_BASE_XY],
                          w[W_BEACON_PERIOD], rngs, b, k, t)
    n = phase.shape[0]
    kind = np.empty(n, dtype=np.int64)
    tid = np.empty(n, dtype=np.int64)
    valid = np.empty(n, dtype=np.bool_)
    mask, slots = w[W_MASK], w[W_SLOTS]
    parse_actions_py(acts[b], mask, slots, w[W_N_SLOTS], kind, tid, valid, invalid[b])
    robot_hits = np.zeros(n)
    new, n_invalid, hits, n_starts, n_done = _world_drive(
        kind, tid, valid, w[W_NO_TWIST], False, flags[F_ACTIVE], flags[F_PRESENT],
        flags[F_DEP], w[W_SENSED], w[W_PROX], pose, w[W_PICKER_XY], robot_hits, t,
        w[W_DRIVE])
    pose[:, :] = new
    wi[WI_INVALID] += n_invalid
    wi[WI_NSTARTS] = n_starts
    wi[WI_HITS] = hits
    if n_done:
        wi[WI_ERROR] |= ERR_COMPLETION
    picker_wait = (wi[WI_NPUB] - wi[WI_NCOMP]) * dt
    target_kind, target_id = w[W_TARGET_KIND], w[W_TARGET_ID]
    world_mod.broadcast_py(ring, chan, ge, wi, pose,
                           (target_kind, target_id, w[W_NEXT_TX], w[W_PERIOD]),
                           flags[F_RADIO], rngs, b, k, t)
    known, work_over, first_heard, pickup = w[W_KNOWN], w[W_WORK_OVER], w[W_FIRST_HEARD], \
        w[W_PICKUP]
    rcv, msgs = rd.deliver_py(
        ring, wi, (known, w[W_HEARD_DONE], work_over, first_heard, w[W_LAST_HEARD]),
        flags[F_RADIO], w[W_EXPIRY], False, chan[4] > 0.0, k, t)
    # ---- OrchardEnv._observe_arrays: sensed pose, rays, the observation kernel, written
    # into env b's rows of the batch arrays and the arrays the next step reads
    sensed, prox_keep = w[W_SENSED], w[W_PROX]
    sense_py(pose, sensed, w[W_GPS_NOISE], w[W_COMPASS_NOISE], rngs, b)
    prox = _proximity(pose, *w[W_RAY], w[W_PICKER_XY], *w[W_RAY_MID], flags[F_PRESENT],
                      *w[W_RAY_END])
    prox_keep[:, :] = prox
    v_limit = np.empty(n)
    v_max0, speed_factor = w[W_V_MAX0], w[W_SPEED_FACTOR]
    for r in range(n):
        v_limit[r] = v_max0[r] * speed_factor[r]
    o_self, o_prox, o_tasks, o_bases, o_inbox, o_mask, _o_time = out
    wi[WI_DROPPED] += _observe_into(
        o_self[b], o_tasks[b], o_bases[b], o_inbox[b], mask, slots, sensed, w[W_TMPL],
        w[W_V_ACH], w[W_W_ACH], w[W_LOAD], phase, w[W_STATUS], w[W_BUSY_LEFT],
        target_kind, target_id, w[W_ODOMETRY], v_limit, work_over, w[W_CAPACITY],
        w[W_THRESHOLD], known, wi[WI_NPUB], w[W_AMOUNT], pickup, first_heard, t,
        w[W_BASE_XY], rcv, msgs)
    om, op = o_mask[b], o_prox[b]
    for r in range(n):
        for q in range(mask.shape[1]):
            om[r, q] = mask[r, q]
        for q in range(prox.shape[1]):
            op[r, q] = prox[r, q]
    rewards_py(w[W_WEIGHTS], w[W_SHARED], picker_wait, float(hits), robot_hits, rewards[b])
    return t >= wf[WF_MAX_TIME] - _EPS, t


def batch_step_py(worlds, rngs, go, acts, times, o_self, o_prox, o_tasks, o_bases, o_inbox,
                  o_mask, o_time, rewards, trunc, invalid):
    """Step every world ``b`` with ``go[b]`` (see :func:`step_world_py`); the ``o_*``
    are the batch observation arrays in ARRAY_KEYS order. The loop body itself writes
    the time and the truncation flag: written from the inlined step, the parallel loop
    (numba 0.68) lost the time; tests/envs/test_vector.py runs both loops."""
    for b in _prange(len(worlds)):
        if go[b]:
            out = (o_self, o_prox, o_tasks, o_bases, o_inbox, o_mask, o_time)
            # (prange's index is unsigned; the typed Lists take a signed one)
            tr, t = step_world_py(worlds, rngs, np.int64(b), acts, times, out, rewards,
                                  invalid)
            trunc[b] = tr
            o_time[b, 0] = t


def after_step_py(wi, go, py):
    """:meth:`FastPath.step`'s bookkeeping after the batch step, in one call: the worlds
    ``go`` left to Python into ``py`` (in order), and ``(first world with an error bit
    or -1, their count, the count of compiled world steps, whether one of those
    started a load)``."""
    err, n_py, n_done, starts = -1, 0, 0, False
    for b in range(wi.shape[0]):
        if err < 0 and wi[b, WI_ERROR] != 0:
            err = b
        if not go[b]:
            continue
        if wi[b, WI_PYTHON] != 0:
            py[n_py] = b
            n_py += 1
        else:
            n_done += 1
            starts = starts or wi[b, WI_NSTARTS] > 0
    return err, n_py, n_done, starts


_prange = range
_built: dict[bool, Any] = {}


def batch_step(parallel: bool = False):
    """The compiled :func:`batch_step_py` (``parallel``: worlds over numba's threads
    with ``prange``); compiled, or loaded from numba's cache, on first call."""
    fn = _built.get(parallel)
    if fn is not None:
        return fn
    import numba

    global _world_drive, _observe_into, _proximity, _prange
    global parse_actions_py, python_due_py, after_step_py, normal_py
    global sense_py, rewards_py, step_world_py
    if not _built:
        after_step_py = numba.njit(cache=True, nogil=True)(after_step_py)
        _world_drive = kernels.kernel("world_drive")
        kernels.kernel("observe")  # compiles the kernels observe_into calls
        _observe_into = kernels.kernel("observe_into")
        _proximity = kernels.kernel("proximity")
        world_mod.compile_pieces()  # the world's and the radio's step pieces, inlined
        # inlined into the batch step (each piece's arguments still count references)
        jit = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")
        parse_actions_py = jit(parse_actions_py)
        python_due_py = jit(python_due_py)
        normal_py = numba.njit(cache=True, fastmath=False, nogil=True)(normal_py)
        sense_py = jit(sense_py)
        rewards_py = jit(rewards_py)
        step_world_py = jit(step_world_py)
    _prange = numba.prange  # a plain range where parallel is off
    if parallel:
        fn = numba.njit(cache=True, fastmath=False, nogil=True, parallel=True)(
            clone_function(batch_step_py, "batch_step_parallel"))
    else:
        fn = numba.njit(cache=True, fastmath=False, nogil=True)(batch_step_py)
    _built[parallel] = fn
    return fn


def clone_function(fn, name):
    """A copy of ``fn`` under another name (its own numba cache entry)."""
    import types

    out = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__,
                             fn.__closure__)
    out.__qualname__ = name
    return out


# ---------------------------------------------------------------- scope
def out_of_scope(env) -> str | None:
    """Why the fast path cannot run ``env`` (an ``OrchardEnv``), or None."""
    if getattr(env, "metadata", {}).get("name") != "orchard_v0":
        return "not an orchard env"
    cfg, wd = env.config, env.world
    checks = [
        (cfg.physics == "kinematic", "physics is not kinematic"),
        (cfg.action_mode == "task", "action_mode is not 'task'"),
        (kernels.use_compiled(cfg), "kernels is 'python'"),
        (not cfg.schedule, "scripted schedule"),
        (cfg.invalid_action == "ignore", "invalid_action is not 'ignore'"),
        (bool(np.all(wd.load_time - cfg.dt > _EPS) and np.all(wd.unload_time - cfg.dt > _EPS)),
         "load / unload time within one step"),
    ]
    return first_failed(checks)


def first_failed(checks) -> str | None:
    """The reason of the first ``(ok, reason)`` pair that is not ok, or None."""
    return next((why for ok, why in checks if not ok), None)


def batch_out_of_scope(envs, one=out_of_scope) -> str | None:
    """Why the fast path cannot run the batch ``envs``, or None (``one``: the check of
    one env)."""
    for b, e in enumerate(envs):
        why = one(e)
        if why:
            return f"env {b}: {why}"
    if len({e.config.dt for e in envs}) != 1:
        return "the envs' dt differ"
    return None


# ---------------------------------------------------------------- the fast path
def step_times(dt: float, max_time: float) -> np.ndarray:
    """The clock of an episode of up to ``max_time`` [s] (and a few steps more), as the
    worlds advance it: ``t = round(t + dt, 9)`` with Python's ``round``."""
    t, times = 0.0, [0.0]
    for _ in range(int(max_time / dt) + 8):
        t = round(t + dt, 9)
        times.append(t)
    return np.array(times)


class FastPathBase:
    """What the orchard's and the timed tasks' fast paths share: pickling, and the
    Python step of one world (``to_python``, the env's ``_advance``, ``from_python``)."""

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["_list"] = None  # numba's typed List does not pickle; rebuilt on the next step
        if "_rngs" in d:
            d["_rngs"] = None
        return d

    def python_step(self, b: int, row: list[int]):
        """World ``b``'s step by the single env's own code (its ``_advance``)."""
        self.to_python(b)
        out = self.envs[b]._advance(row, None)
        self.from_python(b)
        self.python_steps += 1
        return out


_STEP_FIELDS = [WI_NSTARTS, WI_PYTHON, WI_ERROR]  # zeroed when a world resets


class FastPath(FastPathBase):
    """The compiled batch step of a vector env's worlds (module docstring)."""

    def __init__(self, envs, parallel: bool = False) -> None:
        self.envs = envs
        self.parallel = parallel
        B = len(envs)
        e0 = envs[0]
        cfg0 = e0.config
        self.dt = cfg0.dt
        self.times = step_times(self.dt, max(e.config.max_time for e in envs))
        r = cfg0.n_robots
        n_pk = max(e.config.n_pickers for e in envs)
        span = max(max(1, math.ceil((e.config.radio.latency + e.config.radio.jitter) / self.dt
                                    - 1e-9)) for e in envs)  # the longest delivery delay
        self.cap = rd.ring_capacity(span, n_pk, r)
        """Ring rows each world's radio keeps for the compiled steps' sends."""
        self.wi = np.zeros((B, N_WI), dtype=np.int64)
        self.wf = np.zeros((B, N_WF))
        self.robot_flags = np.ones((B, 4, r), dtype=bool)  # active, present, dep, can_radio
        self._entries: list[WorldArrays | None] = [None] * B
        self._list = self._rngs = None
        self._go = np.ones(B, dtype=bool)
        self._py = np.zeros(B, dtype=np.int64)  # FastPath.step: the worlds left to Python
        self.python_steps = 0
        """Steps run by the single env's Python code (events), since construction."""
        self.compiled_steps = 0

    def rebind(self) -> None:
        """After a copy (pickle, deepcopy): make the worlds' batch rows views of
        :attr:`wi` / :attr:`wf` again (a copy turns each view into its own array); the
        values are the worlds'. Call once every world of the copy is restored."""
        for b, w in enumerate(self._entries):
            if w is not None:
                self._bind_rows(b)
                self._entries[b] = w._replace(wi=self.wi[b], wf=self.wf[b])
        self._list = None

    def _bind_rows(self, b: int) -> None:
        """World ``b``'s ``wi`` / ``wf`` rows (and its radio's) become views of its rows
        of :attr:`wi` / :attr:`wf`, values kept."""
        wd = self.envs[b].world
        bind_rows(wd, "wi", "wf", self.wi, self.wf, b)
        wd.radio.wi = wd.wi

    # -------------------------------------------------------------- per world
    def attach(self, b: int) -> None:
        """World ``b`` was just reset: adopt its arrays and give it the ring radio."""
        env = self.envs[b]
        wd, be, cfg = env.world, env.world.backend, env.config
        self._bind_rows(b)  # its scalars (and its radio's) live in the batch rows
        self.wi[b, _STEP_FIELDS] = 0
        rad = wd.radio
        rad.reserve(self.cap)
        w = WorldArrays(
            drive=wd._drive_args, pose=be.pose, picker_xy=be.picker_xy, sensed=env._pose,
            prox=env._prox, mask=env._mask, slots=env._slots, no_twist=wd._no_twist,
            flags=self.robot_flags[b],
            status=wd.faults.status,
            phase=wd.phase, target_kind=wd.target_kind, target_id=wd.target_id,
            load=wd.load, capacity=wd.capacity, threshold=wd.threshold,
            busy_left=wd.busy_left, v_ach=wd.v_ach, w_ach=wd.w_ach, odometry=wd.odometry,
            v_max0=wd.v_max0, speed_factor=wd.faults.speed_factor, work_over=wd.work_over,
            known=wd.known, heard_done=wd.heard_done, first_heard=wd.first_heard,
            last_heard=wd.last_heard, next_tx=wd.next_tx, period=wd.period,
            amount=wd.tasks.amount, pickup=wd.tasks.pickup, task_state=wd.tasks.state,
            source=wd.tasks.source, base_xy=wd.layout.base_xy,
            tmpl=env._self_template, ray=(be.ray_offsets, *be._kargs_ray),
            ray_mid=be._kargs_ray_tail, ray_end=be._kargs_ray_end,
            weights=np.asarray(env._w, dtype=np.float64), shared=bool(env.config.reward.shared),
            dt=float(env.config.dt), n_slots=int(env.n_slots), n_targets=int(env.n_targets),
            inbox_size=int(env.config.radio.inbox_size),
            beacon_period=float(env.config.radio.beacon_period), wi=self.wi[b], wf=self.wf[b],
            ring=rad.ring, chan=rad.chan, ge=rad.ge, expiry=float(cfg.radio.task_expiry),
            gps_noise=float(cfg.gps_noise), compass_noise=float(cfg.compass_noise))
        # the compiled step draws from the world's generator, the one its radio uses
        assert wd.radio.rng is wd.rng and wd.faults.rng is wd.rng
        # every in-flight-state array the compiled step writes must be the world's own
        assert w.drive[0] is wd.phase and w.drive[17] is wd.v_ach
        self.wf[b, WF_MAX_TIME] = env.config.max_time
        self._entries[b] = w
        self.from_python(b)
        if self._list is not None:
            set_item(self._list, b, tuple(w))
            set_item(self._rngs, b, wd.rng)

    def to_python(self, b: int) -> None:
        """Bring world ``b``'s Python objects up to date (its own scalars live in the
        batch rows, :meth:`_bind_rows`; the pickers' clock is set here)."""
        wd = self.envs[b].world
        wd.pickers.t = wd.t

    def from_python(self, b: int) -> None:
        """Read world ``b``'s scalars (after a reset or a Python step) and keep the
        arrays the compiled step holds as the ones the world and env use."""
        env = self.envs[b]
        wd, wi, wf = env.world, self.wi[b], self.wf[b]
        wi[WI_NPUB] = wd.tasks.n  # these change only in the Python steps
        wi[WI_NCOMP] = wd.tasks.n_completed
        wi[WI_WORK_DONE] = wd.work_done
        wf[WF_NEXT_FULL] = wd.pickers.next_full
        w = self._entries[b]
        if w is None:
            return
        self.refresh_faults(b)
        if w.ring[0] is not wd.radio.pq:  # a Python step's sends grew the ring
            w = self._entries[b] = w._replace(ring=wd.radio.ring, ge=wd.radio.ge)
            if self._list is not None:
                set_item(self._list, b, tuple(w))
        be = wd.backend
        for name, owner, attr in (("pose", be, "pose"), ("picker_xy", be, "picker_xy"),
                                  ("sensed", env, "_pose"), ("prox", env, "_prox"),
                                  ("mask", env, "_mask"), ("slots", env, "_slots")):
            keep, now = getattr(w, name), getattr(owner, attr)
            if now is not keep:
                keep[...] = now
                setattr(owner, attr, keep)

    def refresh_faults(self, b: int) -> None:
        """World ``b``'s robot flags (``Faults.active``, ``present``, deployed and not
        failed, ``can_radio``) and its next fault (``Faults.next_t``, the earliest time
        at which ``Faults.step`` has something to do, and ``Faults.next_after``, the
        fewest completed tasks that trigger a scheduled event). Only a Python step
        changes these."""
        f, w = self.envs[b].world.faults, self._entries[b]
        fl = w.flags
        fl[F_ACTIVE], fl[F_PRESENT], fl[F_RADIO] = f.active, f.present, f.can_radio
        fl[F_DEP] = (f.present & ~f.failed) if f.any_fault else f.present
        self.wf[b, WF_NEXT_FAULT] = f.next_t
        self.wi[b, WI_FAULT_AFTER] = f.next_after

    def build_lists(self) -> None:
        """The compiled step's typed Lists: each world's arrays as a tuple, and each
        world's generator (read only by the worlds that draw: a Generator in the tuple
        would be unboxed with it on every step of every world)."""
        self._list = typed_list([tuple(w) for w in self._entries])
        self._rngs = typed_list([e.world.rng for e in self.envs])

    def step_one(self, acts: np.ndarray, out: tuple, rewards: np.ndarray,
                 trunc: np.ndarray, invalid: np.ndarray) -> bool:
        """:meth:`step` of a batch of one (the single env's fast path) with less
        bookkeeping; returns whether the step was left to :meth:`python_step`."""
        if self._list is None:
            self.build_lists()
        batch_step(self.parallel)(self._list, self._rngs, self._go, acts, self.times, *out,
                                  rewards, trunc, invalid)
        wi = self.wi[0]
        if wi.item(WI_ERROR):
            raise RuntimeError(f"fast path: broke an invariant (error bits {wi.item(WI_ERROR)})")
        if wi.item(WI_PYTHON):
            return True
        self.compiled_steps += 1
        if wi.item(WI_NSTARTS):
            self._record_starts(0)
        return False

    def _record_starts(self, b: int) -> None:
        """World ``b``'s loads started in its compiled step, into ``taken``
        (``OrchardWorld._drive``'s bookkeeping)."""
        wd, t = self.envs[b].world, self.wf.item(b, WF_T)
        for j in wd._starts[:self.wi.item(b, WI_NSTARTS), 1].tolist():
            wd.taken.setdefault(j, t)

    # -------------------------------------------------------------- the batch
    def step(self, go: np.ndarray, acts: np.ndarray, out: tuple, rewards: np.ndarray,
             term: np.ndarray, trunc: np.ndarray, invalid: np.ndarray) -> np.ndarray:
        """The compiled step of the worlds ``go``; returns the worlds left to
        :meth:`python_step` (untouched). ``term`` stays as it is: an orchard episode
        ends with a completion, which a Python step runs."""
        if self._list is None:
            self.build_lists()
        batch_step(self.parallel)(self._list, self._rngs, go, acts, self.times, *out, rewards,
                                  trunc, invalid)
        wi, py = self.wi, self._py
        err, n_py, n_done, starts = after_step_py(wi, go, py)
        if err >= 0:
            raise RuntimeError(f"fast path: env {err} broke an invariant "
                               f"(error bits {int(wi[err, WI_ERROR])})")
        self.compiled_steps += n_done
        if starts:
            done = go & (wi[:, WI_PYTHON] == 0)
            for b in np.flatnonzero(done & (wi[:, WI_NSTARTS] > 0)).tolist():
                self._record_starts(b)
        return py[:n_py]
