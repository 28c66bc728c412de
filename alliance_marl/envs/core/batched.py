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
- :func:`announce_py`: the rest of ``OrchardWorld._publish`` (beacons, the end-of-work
  announcement), which draws nothing;
- :func:`broadcast_py`: ``OrchardWorld._broadcast`` (ACTIVATED at each robot's period);
- :func:`ring_send_py` / :func:`deliver_py`: the radio as a ring buffer of broadcasts,
  one row per message with the robots it reaches (``Radio.links``: its sender, and the
  others within ``comm_range`` that the Bernoulli loss spares), delivered
  ``fixed_steps`` steps later, message-major, to those of them whose radio works then
  (``Radio.send`` / ``Radio.collect``); with radio jitter, :func:`jitter_py` gives each
  (row, robot) its own delivery step, drawn after the send call's loss draws as
  ``Radio.send`` draws them, and :func:`deliver_py` reads every row in flight for the
  pairs due; then ``OrchardWorld._deliver`` /
  ``_deliver_news`` (announcements make tasks known, FINISHED about a collection
  forgets them, ``task_expiry`` forgets stale ones);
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
the Python step draws arrays, so the stream and every value match. The draws are calls
(:func:`uniform_py`, :func:`normal_py`), not inlined: inlined, the generator code made
the step of every world slower, drawing or not. Gilbert-Elliott loss
(:func:`ge_loss_py`) draws after a send call's rows, as ``Radio._draw_loss`` does: the
candidates' draws, then one per chain used, on the chains of the world's own radio.
Out of scope (:func:`out_of_scope`): scripted task drops, velocity mode, pybullet,
``invalid_action`` other than ``"ignore"``.

The Python step of a world talks to the same ring buffer through :class:`RingRadio`
(the ``Radio`` interface), so messages keep their order whichever side sends them.
The world's scalars that the compiled steps advance (time, step, counters) live in
the ``wi`` / ``wf`` rows of the batch; the world becomes a :class:`FastWorld`, whose
attributes of those names are properties over the rows, so it is current after every
step.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from alliance_marl.envs.core import kernels
from alliance_marl.envs.core import radio as rd
from alliance_marl.envs.core.obs_layout import (
    PHASE_LOADING,
    PHASE_UNLOADING,
    STATUS_STALLED,
    TARGET_BASE,
    TARGET_NONE,
    TARGET_TASK,
)
from alliance_marl.envs.core.tasks import WAITING as TASK_WAITING
from alliance_marl.envs.core.typed_lists import set_item, typed_list
from alliance_marl.envs.core.world import END_OF_WORK, OrchardWorld

# world scalars in ``wi`` (int64) and ``wf`` (float64), one row per world
(WI_K, WI_NPUB, WI_NCOMP, WI_INVALID, WI_DROPPED, WI_MSG_SENT, WI_MSG_DELIVERED,
 WI_ANN_SENT, WI_ANN_DELIVERED, WI_HEAD, WI_TAIL, WI_WORK_DONE, WI_EOW_SENT, WI_NSTARTS,
 WI_PYTHON, WI_ERROR, WI_HITS, WI_MSG_LOST, WI_ANN_LOST, WI_MSG_RANGE, WI_ANN_RANGE,
 WI_MSG_DOWN, WI_ANN_DOWN, WI_FAULT_AFTER) = range(24)
N_WI = 24
WF_T, WF_NEXT_BEACON, WF_NEXT_FULL, WF_MAX_TIME, WF_NEXT_FAULT = range(5)
N_WF = 5
NO_FAULT_AFTER = np.iinfo(np.int64).max  # wi[WI_FAULT_AFTER] with no after_tasks event
ERR_RING_FULL, ERR_COMPLETION = 1, 2  # wi[WI_ERROR]: a broken invariant (never expected)
_EPS = 1e-9


class WorldArrays(NamedTuple):
    """One world's arrays (the world's own objects, updated in place) and constants, as
    the compiled step sees them; rebuilt when the world resets."""

    drive: tuple  # OrchardWorld._drive_args: world_drive's arguments after ``t``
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
    fixed_steps: int
    beacon_period: float
    wi: np.ndarray  # this world's row of FastPath.wi
    wf: np.ndarray  # ... of FastPath.wf
    pq: np.ndarray  # ring buffer of broadcasts (cap, N_FIELDS)
    pq_due: np.ndarray  # (cap,) delivery step of each row
    pq_rx: np.ndarray  # (cap, R) bool: the robots each row reaches (range and loss)
    seq: np.ndarray  # per-node sequence numbers (Radio.seq)
    loss_prob: float  # Bernoulli loss per delivery to another robot
    range2: float  # comm_range ** 2 (inf: unlimited)
    expiry: float  # task_expiry (inf: never)
    gps_noise: float
    compass_noise: float
    pq_due_rx: np.ndarray  # (cap, R) with jitter: the delivery step of each (row, robot)
    latency: float
    jitter: float  # 0: every row is delivered fixed_steps after it was sent
    ge_bad: np.ndarray  # Gilbert-Elliott: Radio._ge_bad, each chain's state (one object)
    ge_step: np.ndarray  # ... Radio._ge_step, the step each chain was last advanced to
    ge_u: np.ndarray  # ... (cap, R) scratch: a send call's loss draws per (row, robot)
    ge_par: tuple  # ... (on, per_link, pi, lam, loss_good, loss_bad); on = 0.0: Bernoulli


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
 W_FIXED_STEPS, W_BEACON_PERIOD, W_WI, W_WF, W_PQ, W_PQ_DUE, W_PQ_RX, W_SEQ,
 W_LOSS_PROB, W_RANGE2, W_EXPIRY, W_GPS_NOISE, W_COMPASS_NOISE, W_PQ_DUE_RX, W_LATENCY,
 W_JITTER, W_GE_BAD, W_GE_STEP, W_GE_U, W_GE_PAR) = range(64)
F_ACTIVE, F_PRESENT, F_DEP, F_RADIO = range(4)  # rows of WorldArrays.flags
assert WorldArrays._fields.index("compass_noise") == W_COMPASS_NOISE
assert len(WorldArrays._fields) == W_GE_PAR + 1
assert WorldArrays._fields.index("pq_rx") == W_PQ_RX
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


def announce_py(ring, chan, ge, wi, wf, pose, tasks, base_xy, beacon_period, rngs, b, k,
                t):
    """The rest of ``OrchardWorld._publish`` (no basket full this step): every
    ``beacon_period`` the waiting tasks are announced again (and the end of work once
    it is done); the end of work is announced as soon as it is done. ``tasks``: the
    task table's ``(state, source, pickup)``."""
    n = pose.shape[0]
    if t + _EPS >= wf[WF_NEXT_BEACON]:
        wf[WF_NEXT_BEACON] += beacon_period
        state, source, pickup = tasks
        first = wi[WI_TAIL]
        for j in range(wi[WI_NPUB]):
            if state[j] == TASK_WAITING:
                ring_send_py(ring, chan, wi, pose, rngs, b, k, t, n + max(source[j], 0), j,
                             rd.COLLECTION, rd.ANNOUNCE, pickup[j, 0], pickup[j, 1])
        sent_py(ring, chan, ge, wi, rngs, b, k, first)
        if wi[WI_WORK_DONE]:
            eow_send_py(ring, chan, ge, wi, pose, base_xy, rngs, b, k, t)
    elif wi[WI_WORK_DONE] and not wi[WI_EOW_SENT]:
        eow_send_py(ring, chan, ge, wi, pose, base_xy, rngs, b, k, t)


def eow_send_py(ring, chan, ge, wi, pose, base_xy, rngs, b, k, t):
    """The end-of-work announcement (from the first base)."""
    first = wi[WI_TAIL]
    ring_send_py(ring, chan, wi, pose, rngs, b, k, t, pose.shape[0], END_OF_WORK,
                 rd.COLLECTION, rd.ANNOUNCE, base_xy[0, 0], base_xy[0, 1])
    sent_py(ring, chan, ge, wi, rngs, b, k, first)
    wi[WI_EOW_SENT] = 1


def ring_send_py(ring, chan, wi, pose, rngs, b, k, t, sender, task, ttype, kind, sx, sy):
    """``Radio.send`` of one broadcast from ``(sx, sy)``: a ring row, delivered at step
    ``k + fixed_steps`` to the robots of its ``pq_rx`` row. ``Radio.links``: the
    sender hears its own copy; another robot beyond ``comm_range`` (at the robots' poses
    now) does not; one in range loses it with ``loss_prob``, one draw from the world's
    generator per such robot, in robot order (the draws of ``Radio._draw_loss``).
    ``ring``: ``(pq, pq_due, pq_rx, seq, pq_due_rx)``; ``chan``: ``(fixed_steps,
    comm_range ** 2, loss_prob, latency, jitter, dt)``, with ``loss_prob`` 0 under
    Gilbert-Elliott loss, which :func:`sent_py` draws after the call's rows (then the
    jitter)."""
    pq, pq_due, rx, seq, _due_rx = ring
    fixed, range2, loss = chan[0], chan[1], chan[2]
    cap = pq.shape[0]
    tail = wi[WI_TAIL]
    if tail - wi[WI_HEAD] >= cap:
        wi[WI_ERROR] |= ERR_RING_FULL
        return
    row = tail % cap
    q = seq[sender]
    seq[sender] = q + 1
    pq[row, 0], pq[row, 1], pq[row, 2] = q, t, sender
    pq[row, 3], pq[row, 4], pq[row, 5] = task, ttype, kind
    pq_due[row] = k + fixed
    wi[WI_TAIL] = tail + 1
    n = rx.shape[1]
    ann = sender >= n
    if ann:
        wi[WI_ANN_SENT] += 1
    else:
        wi[WI_MSG_SENT] += 1
    limited = range2 < math.inf
    for r in range(n):
        ok = True
        if r != sender:
            if limited:
                dx, dy = sx - pose[r, 0], sy - pose[r, 1]
                if not (dx ** 2 + dy ** 2 <= range2):
                    ok = False
                    wi[WI_ANN_RANGE if ann else WI_MSG_RANGE] += 1
            if ok and loss != 0.0 and uniform_py(rngs, b) < loss:
                ok = False
                wi[WI_ANN_LOST if ann else WI_MSG_LOST] += 1
        rx[row, r] = ok


def sent_py(ring, chan, ge, wi, rngs, b, k, first):
    """The end of one send call (its rows ``first`` .. tail written): Gilbert-Elliott
    loss (:func:`ge_loss_py`), then the jitter (:func:`jitter_py`), as ``Radio.send``
    draws them."""
    if ge[3][0] != 0.0:
        ge_loss_py(ring, ge, wi, rngs, b, k, first)
    jitter_py(ring, chan, wi, rngs, b, k, first)


def ge_loss_py(ring, ge, wi, rngs, b, k, first):
    """``Radio._draw_loss`` under Gilbert-Elliott loss for the rows ``first`` .. tail of
    one send call: one draw per candidate delivery (a robot in range other than the
    sender, which :func:`ring_send_py` left reached), row-major; then each chain those
    candidates use (per (sender, robot) link, or the one global chain), in sorted
    order, is advanced to step ``k`` in closed form, ``p_bad = pi + (1 - pi) lam ** n``
    from bad or ``pi (1 - lam ** n)`` from good over the ``n`` steps since its last
    use, with one draw per chain (drawn for every chain, used where ``n > 0``); a
    candidate is then lost when its draw is below its chain's loss probability.
    ``ge``: ``(ge_bad, ge_step, ge_u, ge_par)``."""
    bad, last, u, par = ge
    per_link, pi, lam, p_good, p_bad = par[1] != 0.0, par[2], par[3], par[4], par[5]
    pq, rx = ring[0], ring[2]
    cap, n = rx.shape
    tail = wi[WI_TAIL]
    used = np.zeros(bad.shape, dtype=np.bool_)
    nc = 0
    for h in range(first, tail):
        row = h % cap
        s = int(pq[row, 2])
        for r in range(n):
            if rx[row, r] and r != s:
                u[row, r] = uniform_py(rngs, b)
                nc += 1
                if per_link:
                    used[s, r] = True
                else:
                    used[0, 0] = True
    if nc == 0:
        return
    for s in range(used.shape[0]):
        for r in range(used.shape[1]):
            if not used[s, r]:
                continue
            m = k - last[s, r]
            lam_n = math.pow(lam, float(m))
            p = pi + (1 - pi) * lam_n if bad[s, r] else pi * (1 - lam_n)
            x = uniform_py(rngs, b)
            if m > 0:
                bad[s, r] = x < p
            last[s, r] = k
    for h in range(first, tail):
        row = h % cap
        s = int(pq[row, 2])
        for r in range(n):
            if rx[row, r] and r != s:
                state = bad[s, r] if per_link else bad[0, 0]
                if u[row, r] < (p_bad if state else p_good):
                    rx[row, r] = False
                    wi[WI_ANN_LOST if s >= n else WI_MSG_LOST] += 1


def jitter_py(ring, chan, wi, rngs, b, k, first):
    """``Radio.send``'s delays with jitter, for the rows ``first`` .. tail of one send
    call (after its loss draws): each (row, robot) it reaches is delivered
    ``max(1, ceil((latency + U(0, jitter)) / dt))`` steps after ``k``, one draw per
    pair in row-major order (``Generator.uniform``: ``0 + jitter * random()``). The
    row's ``pq_due`` becomes its last delivery step, so the ring frees it after that."""
    _fixed, _range2, _loss, latency, jitter, dt = chan
    if jitter == 0.0:
        return
    _pq, pq_due, rx, _seq, due_rx = ring
    cap = rx.shape[0]
    for h in range(first, wi[WI_TAIL]):
        row = h % cap
        last = k + 1
        for r in range(rx.shape[1]):
            if rx[row, r]:
                delay = latency + (0.0 + jitter * uniform_py(rngs, b))
                steps = max(1, math.ceil(delay / dt - 1e-9))
                due_rx[row, r] = k + steps
                last = max(last, k + steps)
        pq_due[row] = last


def uniform_py(rngs, b):
    """One ``Generator.random()`` draw of world ``b`` (a call, not inlined: the hot
    step stays small)."""
    return rngs[b].random()


def normal_py(rngs, b, scale):
    """One ``Generator.normal(0.0, scale)`` draw of world ``b`` (a call, not inlined)."""
    return rngs[b].normal(0.0, scale)


def broadcast_py(ring, chan, ge, wi, pose, robots, radio, rngs, b, k, t):
    """``OrchardWorld._broadcast``: robots with a target send ACTIVATED at their period.
    ``robots``: ``(target_kind, target_id, next_tx, period)``; ``radio``: whose radio
    works."""
    lim = t + _EPS
    tkind, tid, next_tx, period = robots
    first = wi[WI_TAIL]
    for r in range(tkind.shape[0]):
        if tkind[r] != TARGET_NONE and next_tx[r] <= lim and radio[r]:
            next_tx[r] = t + period[r]
            typ = rd.RETURN if tkind[r] == TARGET_BASE else rd.COLLECTION
            ring_send_py(ring, chan, wi, pose, rngs, b, k, t, r, tid[r], typ, rd.ACTIVATED,
                         pose[r, 0], pose[r, 1])
    sent_py(ring, chan, ge, wi, rngs, b, k, first)


def received_py(pq_rx, radio, wi, row, r, down):
    """Whether robot ``r`` receives ring row ``row``: the row reaches it and its radio
    works now; a reached robot whose radio is down counts in ``wi[down]``."""
    if not pq_rx[row, r]:
        return False
    if not radio[r]:
        wi[down] += 1
        return False
    return True


def deliver_py(ring, wi, news, radio, expiry, jittered, k, t):
    """``Radio.collect`` at step ``k`` then ``OrchardWorld._deliver`` /
    ``_deliver_news``; returns the inbox deliveries ``(receivers (D,), msgs (D, 6))``
    (the robot messages, message-major, each to the robots its row reaches). A robot
    whose radio does not work now receives nothing (``*_receiver_down``). ``news``:
    ``(known, heard_done, work_over, first_heard, last_heard)``. Without jitter the rows
    due are the first ones of the ring; with jitter (``jittered``) every row in flight
    is read for its (row, robot) pairs due now, in ring order (``Radio.collect``: the
    send calls in order, each message-major), and the ring frees the rows at its head
    whose last delivery is done."""
    pq, pq_due, pq_rx, _seq, due_rx = ring
    known, heard_done, work_over, first_heard, last_heard = news
    n = known.shape[0]
    cap = pq.shape[0]
    head, tail = wi[WI_HEAD], wi[WI_TAIL]
    h1 = head
    if jittered:
        while h1 < tail and pq_due[h1 % cap] <= k:
            h1 += 1
        hi = tail
    else:
        while h1 < tail and pq_due[h1 % cap] == k:
            h1 += 1
        hi = h1
    wi[WI_HEAD] = h1
    n_ann = 0
    for h in range(head, hi):  # announcements: heard before this step's FINISHED
        row = h % cap
        if pq[row, 5] != rd.ANNOUNCE:
            continue
        j = int(pq[row, 3])
        for r in range(n):
            if jittered and due_rx[row, r] != k:
                continue
            if not received_py(pq_rx, radio, wi, row, r, WI_ANN_DOWN):
                continue
            n_ann += 1
            if j == END_OF_WORK:
                work_over[r] = True
            elif not heard_done[r, j]:
                known[r, j] = True
                last_heard[r, j] = t
                if math.isnan(first_heard[r, j]):
                    first_heard[r, j] = t
    size = (hi - head) * n
    rcv = np.empty(size, dtype=np.int64)
    msgs = np.empty((size, rd.N_FIELDS))
    d = 0
    for h in range(head, hi):
        row = h % cap
        kind = pq[row, 5]
        if kind == rd.ANNOUNCE:
            continue
        fin = kind == rd.FINISHED and pq[row, 4] == rd.COLLECTION
        j = int(pq[row, 3])
        for r in range(n):
            if jittered and due_rx[row, r] != k:
                continue
            if not received_py(pq_rx, radio, wi, row, r, WI_MSG_DOWN):
                continue
            if fin:
                known[r, j] = False
                heard_done[r, j] = True
            rcv[d] = r
            for f in range(rd.N_FIELDS):
                msgs[d, f] = pq[row, f]
            d += 1
    wi[WI_ANN_DELIVERED] += n_ann
    wi[WI_MSG_DELIVERED] += d
    if n_ann + d > 0 and expiry < math.inf:  # _deliver: stale tasks are forgotten
        for r in range(n):
            for q in range(known.shape[1]):
                if known[r, q] and t - last_heard[r, q] > expiry:
                    known[r, q] = False
    return rcv[:d], msgs[:d]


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
    arrays it uses: numba counts references to every array of a tuple passed to a
    function, inlined or not, and a world has about a hundred."""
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
    ring = (w[W_PQ], w[W_PQ_DUE], w[W_PQ_RX], w[W_SEQ], w[W_PQ_DUE_RX])
    chan = (w[W_FIXED_STEPS], w[W_RANGE2], w[W_LOSS_PROB], w[W_LATENCY], w[W_JITTER], dt)
    ge = (w[W_GE_BAD], w[W_GE_STEP], w[W_GE_U], w[W_GE_PAR])
    announce_py(ring, chan, ge, wi, wf, pose, (w[W_TASK_STATE], w[W_SOURCE], w[W_PICKUP]),
                w[W_BASE_XY], w[W_BEACON_PERIOD], rngs, b, k, t)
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
        *w[W_DRIVE])
    pose[:, :] = new
    wi[WI_INVALID] += n_invalid
    wi[WI_NSTARTS] = n_starts
    wi[WI_HITS] = hits
    if n_done:
        wi[WI_ERROR] |= ERR_COMPLETION
    picker_wait = (wi[WI_NPUB] - wi[WI_NCOMP]) * dt
    target_kind, target_id = w[W_TARGET_KIND], w[W_TARGET_ID]
    broadcast_py(ring, chan, ge, wi, pose, (target_kind, target_id, w[W_NEXT_TX], w[W_PERIOD]),
                 flags[F_RADIO], rngs, b, k, t)
    known, work_over, first_heard, pickup = w[W_KNOWN], w[W_WORK_OVER], w[W_FIRST_HEARD], \
        w[W_PICKUP]
    rcv, msgs = deliver_py(ring, wi, (known, w[W_HEARD_DONE], work_over, first_heard,
                                      w[W_LAST_HEARD]), flags[F_RADIO], w[W_EXPIRY],
                            w[W_JITTER] > 0.0, k, t)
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
    global parse_actions_py, python_due_py, ring_send_py, jitter_py, eow_send_py, announce_py
    global sent_py, ge_loss_py, after_step_py
    global broadcast_py, received_py, deliver_py, uniform_py, normal_py
    global sense_py, rewards_py, step_world_py
    if not _built:
        after_step_py = numba.njit(cache=True, nogil=True)(after_step_py)
        _world_drive = kernels.kernel("world_drive")
        kernels.kernel("observe")  # compiles the kernels observe_into calls
        _observe_into = kernels.kernel("observe_into")
        _proximity = kernels.kernel("proximity")
        # inlined into the batch step (each piece's arguments still count references)
        jit = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")
        parse_actions_py = jit(parse_actions_py)
        python_due_py = jit(python_due_py)
        call = numba.njit(cache=True, fastmath=False, nogil=True)
        uniform_py = call(uniform_py)
        normal_py = call(normal_py)
        ring_send_py = jit(ring_send_py)
        jitter_py = jit(jitter_py)
        ge_loss_py = call(ge_loss_py)  # rare: a call keeps the hot step small
        sent_py = jit(sent_py)
        eow_send_py = jit(eow_send_py)
        announce_py = jit(announce_py)
        broadcast_py = jit(broadcast_py)
        received_py = jit(received_py)
        deliver_py = jit(deliver_py)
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


def ideal_radio(r) -> bool:
    """Whether the radio config ``r`` loses, delays or limits nothing beyond its fixed
    latency (Bernoulli model, ``loss_prob=0``, infinite ``comm_range``, ``jitter=0``)."""
    return (math.isinf(r.comm_range) and r.loss_model != "gilbert_elliott"
            and r.loss_prob == 0.0 and r.jitter == 0.0)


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


# ---------------------------------------------------------------- ring radio
_COUNTS = (("messages_sent", WI_MSG_SENT), ("messages_delivered", WI_MSG_DELIVERED),
           ("messages_lost", WI_MSG_LOST), ("messages_out_of_range", WI_MSG_RANGE),
           ("messages_receiver_down", WI_MSG_DOWN), ("announcements_sent", WI_ANN_SENT),
           ("announcements_delivered", WI_ANN_DELIVERED), ("announcements_lost", WI_ANN_LOST),
           ("announcements_out_of_range", WI_ANN_RANGE),
           ("announcements_receiver_down", WI_ANN_DOWN))


class RingRadio:
    """``Radio`` for the Python steps of a fast-path world: its messages in flight are
    the rows of the world's ring buffer (shared with the compiled steps), each with the
    robots it reaches. Same sequence numbers, range and loss draws (``Radio.links`` of
    the world's own radio, whose Gilbert-Elliott chains the compiled steps share),
    jitter draws, counters and delivery order."""

    def __init__(self, radio: rd.Radio, w: WorldArrays) -> None:
        self.cfg, self.n_robots, self.n_nodes, self.dt = (radio.cfg, radio.n_robots,
                                                          radio.n_nodes, radio.dt)
        self.w = w
        self.seq = w.seq
        self.fixed_steps = radio.fixed_steps
        self.ideal, self.needs_positions = radio.ideal, radio.needs_positions
        self._channel = None if radio.ideal else radio  # its range and loss draws
        self._rx = np.arange(radio.n_robots)

    @property
    def counts(self) -> dict[str, int]:
        wi = self.w.wi
        return {name: int(wi[i]) for name, i in _COUNTS}

    def send(self, step: int, t: float, sender, sender_xy, task_id, task_type, kind,
             rx_xy) -> None:
        m = len(sender)
        if m == 0:
            return
        snd, tid = rd.as_list(sender, m), rd.as_list(task_id, m)
        typ, knd = rd.as_list(task_type, m), rd.as_list(kind, m)
        w, wi, r = self.w, self.w.wi, self.n_robots
        cap = w.pq.shape[0]
        if self._channel is None:
            reach = np.ones((m, r), dtype=bool)
        else:  # the channel's own range and loss draws (and counters), then read out
            radio = self._channel
            mi, ri = radio.links(step, np.asarray(snd, dtype=np.int64), sender_xy, rx_xy,
                                 np.asarray(snd) >= r)
            reach = np.zeros((m, r), dtype=bool)
            reach[mi, ri] = True
            for name, i in _COUNTS:
                if radio.counts[name]:
                    wi[i] += radio.counts[name]
                    radio.counts[name] = 0
        jitter = self.cfg.jitter
        if jitter > 0:  # Radio.send's delays: one draw per pair reached, row-major
            due = np.zeros((m, r), dtype=np.int64)
            mi, ri = np.nonzero(reach)
            if len(mi):
                delay = self.cfg.latency + self._channel.rng.uniform(0.0, jitter, len(mi))
                due[mi, ri] = step + np.maximum(1, np.ceil(delay / self.dt - 1e-9)).astype(
                    np.int64)
        for i, s in enumerate(snd):
            tail = int(wi[WI_TAIL])
            if tail - wi[WI_HEAD] >= cap:
                raise RuntimeError("fast path: radio ring buffer full")
            row = tail % cap
            q = int(self.seq[s])
            self.seq[s] = q + 1
            w.pq[row] = (q, t, s, tid[i], typ[i], knd[i])
            w.pq_rx[row] = reach[i]
            if jitter > 0:
                w.pq_due_rx[row] = due[i]
                w.pq_due[row] = max(step + 1, int(due[i].max()))
            else:
                w.pq_due[row] = step + self.fixed_steps
            wi[WI_TAIL] = tail + 1
            wi[WI_ANN_SENT if s >= r else WI_MSG_SENT] += 1

    def collect(self, step: int, rx_ok) -> tuple[np.ndarray, np.ndarray]:
        w, wi = self.w, self.w.wi
        cap = w.pq.shape[0]
        head, tail = int(wi[WI_HEAD]), int(wi[WI_TAIL])
        h1 = head
        if self.cfg.jitter > 0:  # every row in flight, its pairs due now
            while h1 < tail and w.pq_due[h1 % cap] <= step:
                h1 += 1
            at = np.arange(head, tail) % cap
            due = w.pq_rx[at] & (w.pq_due_rx[at] == step)
        else:
            while h1 < tail and w.pq_due[h1 % cap] == step:
                h1 += 1
            at = np.arange(head, h1) % cap
            due = w.pq_rx[at]
        wi[WI_HEAD] = h1
        mi, ri = np.nonzero(due)  # message-major, robots in order
        if len(mi) == 0:
            return rd._EMPTY_R, rd._EMPTY_M
        rows = w.pq[at]
        ann = rows[mi, rd.F_SENDER] >= self.n_robots
        if rx_ok is not None:
            alive = rx_ok[ri]
            dead = ~alive
            n_down = int(np.count_nonzero(ann[dead]))
            wi[WI_ANN_DOWN] += n_down
            wi[WI_MSG_DOWN] += int(np.count_nonzero(dead)) - n_down
            mi, ri, ann = mi[alive], ri[alive], ann[alive]
        n_ann = int(np.count_nonzero(ann))
        wi[WI_ANN_DELIVERED] += n_ann
        wi[WI_MSG_DELIVERED] += len(mi) - n_ann
        return ri, rows[mi]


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


_RING_FIELDS = [i for _, i in _COUNTS] + [WI_HEAD, WI_TAIL, WI_NSTARTS, WI_PYTHON, WI_ERROR]


def scalar_property(name: str, row: str, i: int, kind: type) -> property:
    def get(self):
        return kind(getattr(self, row)[i])

    def put(self, value) -> None:
        getattr(self, row)[i] = value

    return property(get, put, doc=f"``{name}``, kept in the fast path's batch row")


class FastWorld(OrchardWorld):
    """An :class:`OrchardWorld` of a fast-path batch: the scalars that the compiled
    step advances (time, step, counters, the next beacon, whether the end of work was
    announced) are properties over its rows of ``FastPath.wi`` / ``wf``, so the world
    object is current after every step, whichever side ran it."""

    t = scalar_property("t", "_fast_wf", WF_T, float)
    next_beacon = scalar_property("next_beacon", "_fast_wf", WF_NEXT_BEACON, float)
    k = scalar_property("k", "_fast_wi", WI_K, int)
    invalid_actions = scalar_property("invalid_actions", "_fast_wi", WI_INVALID, int)
    dropped_inbox = scalar_property("dropped_inbox", "_fast_wi", WI_DROPPED, int)
    _eow_sent = scalar_property("_eow_sent", "_fast_wi", WI_EOW_SENT, bool)
    SCALARS = ("t", "next_beacon", "k", "invalid_actions", "dropped_inbox", "_eow_sent")

    @classmethod
    def adopt(cls, wd: OrchardWorld, wi: np.ndarray, wf: np.ndarray) -> None:
        """Make ``wd`` a FastWorld over the rows ``wi``, ``wf`` (values kept)."""
        values = {name: wd.__dict__.pop(name) for name in cls.SCALARS}
        wd.__class__ = cls
        wd._fast_wi, wd._fast_wf = wi, wf
        for name, v in values.items():
            setattr(wd, name, v)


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
        self.cap = (span + 2) * (2 * n_pk + 2 * r + 4)
        n_nodes = r + max(1, n_pk)
        self.wi = np.zeros((B, N_WI), dtype=np.int64)
        self.wf = np.zeros((B, N_WF))
        self.pq = np.zeros((B, self.cap, rd.N_FIELDS))
        self.pq_due = np.zeros((B, self.cap), dtype=np.int64)
        self.pq_rx = np.zeros((B, self.cap, r), dtype=bool)
        self.pq_due_rx = np.zeros((B, self.cap, r), dtype=np.int64)
        self.robot_flags = np.ones((B, 4, r), dtype=bool)  # active, present, dep, can_radio
        self.seq = np.zeros((B, n_nodes), dtype=np.int64)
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
        for b, env in enumerate(self.envs):
            wd = env.world
            if not isinstance(wd, FastWorld):
                continue
            self.wi[b], self.wf[b] = wd._fast_wi, wd._fast_wf
            wd._fast_wi, wd._fast_wf = self.wi[b], self.wf[b]
            w = self._entries[b]
            if w is not None:
                w = w._replace(wi=self.wi[b], wf=self.wf[b])
                self._entries[b] = w
                wd.radio.w = w
        self._list = None

    # -------------------------------------------------------------- per world
    def attach(self, b: int) -> None:
        """World ``b`` was just reset: adopt its arrays and give it the ring radio."""
        env = self.envs[b]
        wd, be, cfg = env.world, env.world.backend, env.config
        if not isinstance(wd, FastWorld):  # its scalars move into the batch rows
            FastWorld.adopt(wd, self.wi[b], self.wf[b])
        self.wi[b, _RING_FIELDS] = 0
        self.seq[b] = 0
        ge, rc = wd.radio._ge, cfg.radio
        if ge:  # the chains are the world radio's own (its Python steps advance them too)
            ge_arrays = (wd.radio._ge_bad, wd.radio._ge_step, np.zeros(self.pq_rx.shape[1:]))
            ge_par = (1.0, float(rc.ge_per_link), float(wd.radio._ge_pi),
                      float(wd.radio._ge_lam), float(rc.ge_loss_good), float(rc.ge_loss_bad))
        else:
            ge_arrays = (np.zeros((1, 1), dtype=bool), np.zeros((1, 1), dtype=np.int64),
                         np.zeros((1, 1)))
            ge_par = (0.0,) * 6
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
            inbox_size=int(env.config.radio.inbox_size), fixed_steps=int(wd.radio.fixed_steps),
            beacon_period=float(env.config.radio.beacon_period),
            wi=self.wi[b], wf=self.wf[b], pq=self.pq[b], pq_due=self.pq_due[b],
            pq_rx=self.pq_rx[b], seq=self.seq[b, :wd.radio.n_nodes],
            loss_prob=0.0 if ge else float(cfg.radio.loss_prob),
            range2=float(cfg.radio.comm_range) ** 2,
            expiry=float(cfg.radio.task_expiry), gps_noise=float(cfg.gps_noise),
            compass_noise=float(cfg.compass_noise), pq_due_rx=self.pq_due_rx[b],
            latency=float(cfg.radio.latency), jitter=float(cfg.radio.jitter),
            ge_bad=ge_arrays[0], ge_step=ge_arrays[1], ge_u=ge_arrays[2], ge_par=ge_par)
        # the compiled step draws from the world's generator, the one its radio uses
        assert wd.radio.rng is wd.rng and wd.faults.rng is wd.rng
        # every in-flight-state array the compiled step writes must be the world's own
        assert w.drive[0] is wd.phase and w.drive[17] is wd.v_ach
        wd.radio = RingRadio(wd.radio, w)
        self.wf[b, WF_MAX_TIME] = env.config.max_time
        self._entries[b] = w
        self.from_python(b)
        if self._list is not None:
            set_item(self._list, b, tuple(w))
            set_item(self._rngs, b, wd.rng)

    def to_python(self, b: int) -> None:
        """Bring world ``b``'s Python objects up to date (its own scalars live in the
        batch rows, :class:`FastWorld`; the pickers' clock is set here)."""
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
        failed, ``can_radio``) and its next fault: the earliest time at which
        ``Faults.step`` has something to do (a scheduled event, a stall or radio fault
        ending, a random failure) and the fewest completed tasks that trigger a
        scheduled event. Only a Python step changes these."""
        f, w = self.envs[b].world.faults, self._entries[b]
        fl = w.flags
        fl[F_ACTIVE], fl[F_PRESENT], fl[F_RADIO] = f.active, f.present, f.can_radio
        fl[F_DEP] = (f.present & ~f.failed) if f.any_fault else f.present
        nxt, after = math.inf, NO_FAULT_AFTER
        if f.any_fault:
            for ev in f.pending:
                if ev.at is not None:
                    nxt = min(nxt, ev.at)
                if ev.after_tasks is not None:
                    after = min(after, ev.after_tasks)
            stalled = f.status == STATUS_STALLED
            for until in (f.stall_until[stalled], f.radio_until[~f.radio_ok], f.next_random):
                if len(until):
                    nxt = min(nxt, float(until.min()))
        self.wf[b, WF_NEXT_FAULT] = nxt
        self.wi[b, WI_FAULT_AFTER] = after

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
