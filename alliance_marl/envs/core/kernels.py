"""The envs' step mechanisms as numba kernels: the one implementation of each.

- the kinematic backend's motion step and proximity rays
  (:class:`~alliance_marl.envs.backends.kinematic.KinematicBackend`);
- the task-mode Bug0 navigator (:class:`~alliance_marl.envs.core.navigation.Navigator`);
- steps 3 to 6 of the orchard step (``OrchardWorld._drive``) as small kernels run in
  order: the targets (:func:`drive_targets_py`), the commands (:func:`drive_commands_py`:
  the navigator or the twist), the motion step, its counters (:func:`drive_motion_py`),
  the arrivals (:func:`arrivals_py`), the loading / unloading timers
  (:func:`busy_timers_py`), then the phases and the bookkeeping (:func:`drive_finish_py`).
  :func:`world_drive_py` runs them all in one call with the kinematic backend; the
  pybullet backend's motion step runs between :func:`drive_begin_py` and
  :func:`drive_end_py`. A step on which a timer runs out hands the completions back to
  the Python code (they use the radio and the task table), which then runs
  :func:`drive_finish_py`;
- the orchard's batch observation arrays (``OrchardEnv._observe``; ``observe_into``
  writes them into given arrays, as the vector env's fast path does,
  :mod:`alliance_marl.envs.core.batched`);
- the timed-task env's observation arrays (``TimedTasksEnv._observe``);
- the whole timed-task step (world and observation arrays) as one kernel, after the
  step's faults have fired in Python (``TimedWorld.step``); its radio sends and
  deliveries are the radio's own functions (:mod:`alliance_marl.envs.core.radio`).

**Running them uncompiled.** Each kernel is a plain Python function (the ``*_py``
names) that numba compiles on first use and caches on disk (``cache=True``), so later
processes load it in milliseconds; after an edit to any compiled source, the cached
code built from them is dropped on import (:mod:`alliance_marl.envs.core.jit_cache`).
The ``kernels`` field of ``OrchardConfig`` and
``TimedTasksConfig`` picks how an env runs them: ``"numba"`` (the default; ``"auto"``
means the same) or ``"python"``, which calls the Python functions themselves, so a
debugger or a ``print`` works inside them. A kernel that calls another one calls it
compiled once any env of the process has compiled it; numba's own switch,
``NUMBA_DISABLE_JIT=1`` in the environment, runs every kernel in Python from the start.
Both ways give bit-identical trajectories: the functions use the same IEEE operations
either way (products and sums written out, not ``matmul``, whose BLAS kernel may fuse
them; numba's ``fastmath`` off) and call the C library's ``sin``, ``cos``, ``atan2``
and ``hypot``. ``tests/envs/test_kernels.py`` checks this on rollouts and fuzzed
inputs, and ``tests/envs/test_golden.py`` checks every trajectory against recorded
hashes.
"""

from __future__ import annotations

import math

import numpy as np

from alliance_marl.envs.core import radio as rd
from alliance_marl.envs.core.obs_layout import (
    PHASE_AT_BASE,
    PHASE_COLLECTING,
    PHASE_INITIAL,
    PHASE_LOADING,
    PHASE_RETURNING,
    PHASE_UNLOADING,
    PHASE_WORKING,
    STATUS_ACTIVE,
    TARGET_BASE,
    TARGET_NONE,
    TARGET_TASK,
)
from alliance_marl.envs.core.radio import (
    RI_ERROR,
    RI_HEAD,
    RI_TAIL,
    ring_send_py,
    sent_py,
)
from alliance_marl.envs.core.tasks import LOADING as TASK_LOADING
from alliance_marl.envs.core.tasks import WAITING as TASK_WAITING

TWO_PI = 2 * np.pi
PI = float(np.pi)

_compiled: dict[str, object] = {}


def contact_py(cx, cy, x, y, px, py, lim2):
    """Whether moving from ``(x, y)`` to ``(cx, cy)`` ends within contact distance
    (squared: ``lim2``) of the body at ``(px, py)`` and closer to it than before."""
    dx, dy = cx - px, cy - py
    dn2 = dx * dx + dy * dy
    if dn2 >= lim2:
        return False
    ox, oy = x - px, y - py
    return dn2 < ox * ox + oy * oy


_contact = contact_py  # the compiled dispatcher once kernel() has built it


def motion_step_py(pose, v, w, present, dt, lo, hi_x, hi_y, tree_xy, x0, y0, sx, sy,
                   cmax, rmax, nc, lim_tree2, picker_xy, lim_pick2, lim_rob2, prev_hit):
    """One motion step (the compiled kernel's source; see ``KinematicBackend.step``).

    Returns ``(new_pose (R, 3), v (R,), w (R,), distance (R,), rising (3, R))`` and
    updates ``prev_hit (3, R)`` in place with this step's blocked classes.
    """
    n = pose.shape[0]
    new = pose.copy()
    v_out = np.zeros(n)
    w_out = np.zeros(n)
    dist = np.zeros(n)
    rising = np.zeros((3, n), dtype=np.bool_)
    cand = np.empty((n, 2))
    moving = np.zeros(n, dtype=np.bool_)
    blocked = np.zeros(n, dtype=np.bool_)
    hit = np.zeros((3, n), dtype=np.bool_)
    n_pk = picker_xy.shape[0]
    for i in range(n):
        if present[i]:
            w_out[i] = w[i]
            th = (pose[i, 2] + w[i] * dt + PI) % TWO_PI - PI
            new[i, 2] = th
            st = v[i] * dt
            if st != 0:
                moving[i] = True
                x, y = pose[i, 0], pose[i, 1]
                cx = x + st * math.cos(th)
                cy = y + st * math.sin(th)
                cand[i, 0], cand[i, 1] = cx, cy
                edge = cx < lo or cy < lo or cx > hi_x or cy > hi_y
                col = min(max(np.rint((cx - x0) / sx), 0.0), cmax)
                row = min(max(np.rint((cy - y0) / sy), 0.0), rmax)
                cell = int(row) * nc + int(col)
                hit[0, i] = _contact(cx, cy, x, y, tree_xy[cell, 0], tree_xy[cell, 1],
                                     lim_tree2)
                for p in range(n_pk):
                    if _contact(cx, cy, x, y, picker_xy[p, 0], picker_xy[p, 1], lim_pick2):
                        hit[2, i] = True
                        break
                blocked[i] = edge or hit[0, i] or hit[2, i]
    # robots: fixpoint over simultaneous moves (blocking one changes its final position)
    if n > 1:
        fin = np.empty((n, 2))
        clash = np.zeros(n, dtype=np.bool_)
        for _ in range(n):
            for j in range(n):
                if moving[j] and not blocked[j] and not hit[1, j]:
                    fin[j, 0], fin[j, 1] = cand[j, 0], cand[j, 1]
                else:
                    fin[j, 0], fin[j, 1] = pose[j, 0], pose[j, 1]
            any_clash = False
            for i in range(n):
                clash[i] = False
                if not moving[i] or blocked[i] or hit[1, i]:
                    continue
                cx, cy = cand[i, 0], cand[i, 1]
                x, y = pose[i, 0], pose[i, 1]
                for j in range(n):
                    if j == i or not present[j]:
                        continue
                    if _contact(cx, cy, x, y, fin[j, 0], fin[j, 1], lim_rob2):
                        clash[i] = True
                        any_clash = True
                        break
            if not any_clash:
                break
            for i in range(n):
                if clash[i]:
                    hit[1, i] = True
    for i in range(n):
        if moving[i] and not blocked[i] and not hit[1, i]:
            new[i, 0], new[i, 1] = cand[i, 0], cand[i, 1]
            v_out[i] = v[i]
            dist[i] = abs(v[i] * dt)
        for h in range(3):
            rising[h, i] = hit[h, i] and not prev_hit[h, i]
            prev_hit[h, i] = hit[h, i]
    return new, v_out, w_out, dist, rising


def proximity_py(pose, offsets, window, x0, y0, sx, sy, cmax, rmax, nc, tree_r2, picker_xy,
                 picker_r2, robot_r2, present, r, ray_range, width, height):
    """Proximity readings ``(R, K)`` (the compiled kernel's source; see
    ``KinematicBackend.proximity``)."""
    n, k = pose.shape[0], offsets.shape[0]
    n_win, n_pk = window.shape[1], picker_xy.shape[0]
    out = np.empty((n, k))
    reach = ray_range + r
    edges = False
    for i in range(n):
        x, y = pose[i, 0], pose[i, 1]
        if x < reach or y < reach or width - x < reach or height - y < reach:
            edges = True
    for i in range(n):
        x, y, th = pose[i, 0], pose[i, 1], pose[i, 2]
        col = min(max(np.rint((x - x0) / sx), 0.0), cmax)
        row = min(max(np.rint((y - y0) / sy), 0.0), rmax)
        cell = int(row) * nc + int(col)
        for q in range(k):
            a = th + offsets[q]
            dx, dy = math.cos(a), math.sin(a)
            best = math.inf
            for o in range(n_win + n_pk + n):
                if o < n_win:
                    rx, ry, rad2 = window[cell, o, 0] - x, window[cell, o, 1] - y, tree_r2
                elif o < n_win + n_pk:
                    p = o - n_win
                    rx, ry, rad2 = picker_xy[p, 0] - x, picker_xy[p, 1] - y, picker_r2
                else:
                    j = o - n_win - n_pk
                    if j == i or not present[j]:
                        continue
                    rx, ry, rad2 = pose[j, 0] - x, pose[j, 1] - y, robot_r2
                b = dx * rx + dy * ry
                if b > 0:
                    disc = b * b - (rx * rx + ry * ry - rad2)
                    if disc >= 0:
                        h = b - math.sqrt(abs(disc))
                        if h < best:
                            best = h
            if edges:
                ex = dx if dx != 0 else 1e-300
                ey = dy if dy != 0 else 1e-300
                lx = (width - x) / ex if ex > 0 else -x / ex
                ly = (height - y) / ey if ey > 0 else -y / ey
                lim = lx if lx < ly else ly
                if lim < best:
                    best = lim
            out[i, q] = min(max(best - r, 0.0), ray_range)
    return out


def fill_inbox_into_py(inbox, rcv, msgs):
    """Inboxes from deliveries ``rcv (D,)``, ``msgs (D, N_FIELDS)`` into the zeroed
    ``inbox (R, inbox_size, N_INBOX)``: each robot keeps its first ``inbox_size``, in
    delivery order; returns the deliveries that did not fit."""
    n, inbox_size = inbox.shape[0], inbox.shape[1]
    count = np.zeros(n, dtype=np.int64)
    dropped = 0
    for d in range(rcv.shape[0]):
        r = rcv[d]
        k = count[r]
        count[r] = k + 1
        if k < inbox_size:
            inbox[r, k, 0] = 1.0
            for f in range(msgs.shape[1]):
                inbox[r, k, 1 + f] = msgs[d, f]
        else:
            dropped += 1
    return dropped


# kernels the others call: the compiled dispatcher once kernel() has built it
_fill_inbox_into = fill_inbox_into_py


def observe_py(pose, tmpl, v_ach, w_ach, load, phase, status, busy_left, target_kind,
               target_id, odometry, v_limit, work_over, capacity, threshold, known, n_pub,
               amount, pickup, first_heard, t, base_xy, n_slots, n_targets, rcv, msgs,
               inbox_size):
    """The orchard's batch observation arrays (the compiled kernel's source; see
    ``OrchardEnv._observe``): ``self (R, N_SELF)``, ``tasks
    (R, S, N_TASK)``, ``bases (R, B, N_BASE)``, ``inbox (R, inbox_size, N_INBOX)``
    float32, ``action_mask (R, n_targets)`` int8, the slot ids ``(R, S)`` (-1 empty)
    and the number of deliveries that did not fit in an inbox."""
    n, nb = pose.shape[0], base_xy.shape[0]
    s = np.empty_like(tmpl)
    tasks = np.empty((n, n_slots, 8), dtype=np.float32)
    bases = np.empty((n, nb, 3), dtype=np.float32)
    inbox = np.empty((n, inbox_size, 7), dtype=np.float32)
    mask = np.empty((n, n_targets), dtype=np.int8)
    slots = np.empty((n, n_slots), dtype=np.int64)
    dropped = _observe_into(s, tasks, bases, inbox, mask, slots, pose, tmpl, v_ach, w_ach,
                            load, phase, status, busy_left, target_kind, target_id, odometry,
                            v_limit, work_over, capacity, threshold, known, n_pub, amount,
                            pickup, first_heard, t, base_xy, rcv, msgs)
    return s, tasks, bases, inbox, mask, slots, dropped


def observe_into_py(s, tasks, bases, inbox, mask, slots, pose, tmpl, v_ach, w_ach, load,
                    phase, status, busy_left, target_kind, target_id, odometry, v_limit,
                    work_over, capacity, threshold, known, n_pub, amount, pickup, first_heard,
                    t, base_xy, rcv, msgs):
    """:func:`observe_py` into the given arrays ``s``, ``tasks``, ``bases``, ``inbox``,
    ``mask`` and ``slots`` (any contents; every element is written); returns the
    deliveries that did not fit in an inbox."""
    n, nb = pose.shape[0], base_xy.shape[0]
    n_slots = slots.shape[1]
    inbox[...] = 0.0
    dropped = _fill_inbox_into(inbox, rcv, msgs)
    s[...] = tmpl
    tasks[...] = 0.0
    mask[...] = 0
    slots[...] = -1
    for i in range(n):
        x, y = pose[i, 0], pose[i, 1]
        s[i, 0], s[i, 1], s[i, 2] = pose[i, 0], pose[i, 1], pose[i, 2]
        s[i, 3], s[i, 4], s[i, 5] = v_ach[i], w_ach[i], load[i]
        s[i, 8], s[i, 9], s[i, 10] = float(phase[i]), float(status[i]), busy_left[i]
        s[i, 11], s[i, 12] = float(target_kind[i]), float(target_id[i])
        s[i, 13], s[i, 14], s[i, 15] = odometry[i], v_limit[i], 1.0 if work_over[i] else 0.0
        free = (status[i] == STATUS_ACTIVE and phase[i] != PHASE_LOADING
                and phase[i] != PHASE_UNLOADING)
        room = capacity[i] - load[i] if free else -math.inf
        mask[i, 0] = 1
        k = 0
        for j in range(n_pub):
            if k == n_slots:
                break
            if known[i, j]:
                slots[i, k] = j
                row = tasks[i, k]
                row[0] = 1.0
                row[1] = j
                row[5] = amount[j]
                dx, dy = pickup[j, 0] - x, pickup[j, 1] - y
                row[2], row[3] = dx, dy
                row[4] = math.hypot(dx, dy)
                row[6] = t - first_heard[i, j]
                if np.float64(row[5]) <= room:
                    mask[i, 1 + k] = 1
                k += 1
        for b in range(nb):
            dx, dy = base_xy[b, 0] - x, base_xy[b, 1] - y
            bases[i, b, 0], bases[i, b, 1] = dx, dy
            bases[i, b, 2] = math.hypot(dx, dy)
        ld = load[i]
        if free and (ld >= threshold[i] or (work_over[i] and ld > 0)):
            for b in range(nb):
                mask[i, 1 + n_slots + b] = 1
    return dropped


def navigate_py(xy, heading, tkind, tid, pickup, base_xy, stop_task, stop_base, prox, v_max,
                w_max, moving, speed, wait, avoid_left, overtake_left, turn, cmd_v, front, left,
                right, band_lo, band_hi, xl, xr, y0, row_spacing, n_rows, dt, c):
    """Task-mode commands ``(v, ω)`` of the Bug0 navigator (the compiled kernel's
    source; see ``Navigator.command``, whose constants arrive in ``c``: ARC_THRESHOLD,
    TURN_GAIN, APPROACH_GAIN, AVOID_DIST, AVOID_SPEED, WAIT_BEFORE_AVOID, AVOID_HOLD,
    LANE_OFFSET, LOOKAHEAD, OVERTAKE_TIME). The goal is the pickup point of a task
    target (``tkind`` 1) or the base of a base target (2). Updates the navigator state
    arrays in place."""
    n = xy.shape[0]
    v_out = np.zeros(n)
    w_out = np.zeros(n)
    arc, gain, approach, avoid_d, avoid_v = c[0], c[1], c[2], c[3], c[4]
    wait_before, hold, lane, look, overtake = c[5], c[6], c[7], c[8], c[9]
    two_pi = 2 * math.pi
    for i in range(n):
        if not moving[i]:
            cmd_v[i] = 0.0
            continue
        x, y = xy[i, 0], xy[i, 1]
        j = tid[i]
        if tkind[i] == TARGET_TASK:
            gx, gy, stop = pickup[j, 0], pickup[j, 1], stop_task[i]
        elif tkind[i] == TARGET_BASE:
            gx, gy, stop = base_xy[j, 0], base_xy[j, 1], stop_base[i]
        else:
            gx, gy, stop = x, y, 0.0
        goal_dist = math.hypot(gx - x, gy - y)
        if goal_dist <= stop:
            wait[i] = 0.0
            cmd_v[i] = 0.0
            continue
        # waypoint (Navigator.waypoint)
        ra = min(max(math.floor((y - y0) / row_spacing) + 1, 0), n_rows)
        ga = min(max(math.floor((gy - y0) / row_spacing) + 1, 0), n_rows)
        r_in, g_in = band_lo < x < band_hi, band_lo < gx < band_hi
        final = False
        if r_in and (ra != ga or not g_in):
            side = xl if abs(x - xl) + abs(gx - xl) <= abs(x - xr) + abs(gx - xr) else xr
            wx, wy = side, y0 + (ra - 0.5) * row_spacing
        else:
            wx, wy, final = gx, gy, True
            if not r_in:
                here = xl if abs(x - xl) <= abs(x - xr) else xr
                if g_in:
                    ya = y0 + (ga - 0.5) * row_spacing
                    if abs(y - ya) >= 0.6:
                        wx, wy, final = here, ya, False
                elif abs(here - (xl if gx < (xl + xr) / 2 else xr)) > 1:
                    wx, wy, final = (xr if here == xl else xl), y0 + (ra - 0.5) * row_spacing, \
                        False
        dx, dy = wx - x, wy - y
        off = -lane if overtake_left[i] > 0 else lane
        if abs(dx) >= abs(dy):
            sx = math.copysign(1.0, dx) if dx else 0.0
            ax, ay = x + sx * min(look, abs(dx)), wy - sx * off
        else:
            sy = math.copysign(1.0, dy) if dy else 0.0
            ax, ay = wx + sy * off, y + sy * min(look, abs(dy))
        if final and goal_dist < look:
            ax, ay = gx, gy
        err = math.atan2(ay - y, ax - x) - heading[i]
        err = (err + math.pi) % two_pi - math.pi
        wm, vm = w_max[i], v_max[i]
        w = max(-wm, min(wm, gain * err))
        v = vm if abs(err) <= arc else vm * 0.2 * max(math.cos(err), 0.0)
        v = min(v, approach * goal_dist + 0.05)
        fr = prox[i, front[0]]
        for q in front[1:]:
            fr = min(fr, prox[i, q])
        stuck = cmd_v[i] > 0.05 and abs(speed[i]) < 1e-3
        blocked = (fr < avoid_d and fr < goal_dist) or stuck
        wait[i] = wait[i] + dt if blocked else 0.0
        late = wait[i] > wait_before and avoid_left[i] <= 0
        if late and overtake_left[i] <= 0:
            overtake_left[i] = overtake
            wait[i] = 0.0
        elif late:
            lsum = 0.0
            for q in left:
                lsum += prox[i, q]
            rsum = 0.0
            for q in right:
                rsum += prox[i, q]
            turn[i] = 1.0 if lsum >= rsum else -1.0
            avoid_left[i] = hold
            wait[i] = 0.0
        else:
            overtake_left[i] = max(overtake_left[i] - dt, 0.0)
        if avoid_left[i] > 0:
            avoid_left[i] = max(avoid_left[i] - dt, 0.0)
            v = avoid_v * vm if fr > 0.1 else 0.0
            w = turn[i] * wm
        elif blocked and not stuck:
            v = w = 0.0
        v_out[i], w_out[i] = v, w
        cmd_v[i] = v
    return v_out, w_out


# kernels the others call: the compiled dispatcher once kernel() has built it
_motion_step = motion_step_py
_navigate = navigate_py
_observe_into = observe_into_py


def drive_targets_py(kind, tid, valid, active, phase, tkind, tid_arr, free, phase_before):
    """Step 3's targets: busy robots keep theirs, robots that cannot act have none,
    free robots take the chosen one (none if it was masked out). Writes ``free`` and
    ``phase_before``; returns the number of masked-out choices."""
    invalid = 0
    for r in range(phase.shape[0]):
        ph = phase[r]
        phase_before[r] = ph
        free[r] = False
        if ph == PHASE_LOADING or ph == PHASE_UNLOADING:
            continue
        if not active[r]:
            tkind[r], tid_arr[r] = TARGET_NONE, -1
            continue
        free[r] = True
        if not valid[r]:
            invalid += 1
            tkind[r], tid_arr[r] = TARGET_NONE, -1
        else:
            k = kind[r]
            tkind[r] = k
            tid_arr[r] = -1 if k == TARGET_NONE else tid[r]
    return invalid


def drive_commands_py(twist, use_twist, free, tkind, tid_arr, sensed, prox, v_max0, w_max0,
                      speed_factor, pickup, base_xy, stop_task, stop_base, v_ach, nav):
    """Step 4's commands ``(v, ω)``: the twist (velocity mode) or the navigator towards
    the target, for free robots that move; 0 for the others."""
    n = free.shape[0]
    moving = np.zeros(n, dtype=np.bool_)
    any_moving = False
    for r in range(n):
        moving[r] = free[r] and (use_twist or tkind[r] != TARGET_NONE)
        any_moving = any_moving or moving[r]
    v = np.zeros(n)
    w = np.zeros(n)
    if not any_moving:
        return v, w
    vmax = v_max0 * speed_factor
    wmax = w_max0 * speed_factor
    if use_twist:
        for r in range(n):
            if moving[r]:
                v[r] = min(max(twist[r, 0], -1.0), 1.0) * vmax[r]
                w[r] = min(max(twist[r, 1], -1.0), 1.0) * wmax[r]
        return v, w
    vv, ww = _navigate(sensed[:, :2], sensed[:, 2], tkind, tid_arr, pickup, base_xy, stop_task,
                       stop_base, prox, vmax, wmax, moving, v_ach, nav[0], nav[1], nav[2],
                       nav[3], nav[4], nav[5], nav[6], nav[7], nav[8], nav[9], nav[10],
                       nav[11], nav[12], nav[13], nav[14], nav[15], nav[16])
    for r in range(n):
        if moving[r]:
            v[r], w[r] = vv[r], ww[r]
    return v, w


def drive_motion_py(vo, wo, dist, rising, v_ach, w_ach, odometry, collisions, robot_hits):
    """The motion step's results into the world: achieved speeds, odometry and the
    collision counts (per class and per robot); returns this step's collisions."""
    hits = 0
    for r in range(vo.shape[0]):
        v_ach[r], w_ach[r] = vo[r], wo[r]
        odometry[r] += dist[r]
        c = 0
        for h in range(3):
            if rising[h, r]:
                collisions[h, r] += 1
                c += 1
        robot_hits[r] += c
        hits += c
    return hits


def arrivals_py(xy, t, free, tkind, tid_arr, phase, load, capacity, busy_left, busy_task,
                load_time, unload_time, known, pickup, base_xy, task_state, task_amount,
                task_loader, task_t_load, r2_task, r2_base, starts):
    """Step 5's arrivals (``xy``: the poses after the move): a free robot at its task
    starts loading a waiting basket that fits, or forgets a basket that is gone; one
    at its base with a load starts unloading. Writes the loads started ``starts (R,
    2)`` (robot, task) and returns their number."""
    n_starts = 0
    for r in range(phase.shape[0]):
        kd = tkind[r]
        if kd == TARGET_NONE or not free[r]:
            continue
        j = tid_arr[r]
        x, y = xy[r, 0], xy[r, 1]
        if kd == TARGET_TASK:
            dx, dy = x - pickup[j, 0], y - pickup[j, 1]
            if dx * dx + dy * dy > r2_task:
                continue
            if task_state[j] != TASK_WAITING:
                known[r, j] = False
                tkind[r], tid_arr[r] = TARGET_NONE, -1
                continue
            if capacity[r] - load[r] < task_amount[j]:
                continue
            task_state[j] = TASK_LOADING
            task_loader[j] = r
            task_t_load[j] = t
            starts[n_starts, 0], starts[n_starts, 1] = r, j
            n_starts += 1
            phase[r] = PHASE_LOADING
            busy_left[r] = load_time[r]
            busy_task[r] = j
        elif load[r] > 0:
            dx, dy = x - base_xy[j, 0], y - base_xy[j, 1]
            if dx * dx + dy * dy <= r2_base:
                phase[r] = PHASE_UNLOADING
                busy_left[r] = unload_time[r]
                busy_task[r] = j
    return n_starts


def busy_timers_py(phase, active, busy_left, dt, done):
    """Step 5's timers: active loading / unloading robots count down; writes the robots
    whose timer ran out into ``done`` and returns their number."""
    n_done = 0
    for r in range(phase.shape[0]):
        ph = phase[r]
        if (ph == PHASE_LOADING or ph == PHASE_UNLOADING) and active[r]:
            b = busy_left[r] - dt
            busy_left[r] = b
            if b <= 1e-9:
                done[n_done] = r
                n_done += 1
    return n_done


def drive_finish_py(xy, free, phase, phase_before, tkind, tid_arr, base_xy, base_radius, dep,
                    deployed_time, idle_time, dt):
    """Step 6: the phase of each robot that was free and whose phase no arrival or
    completion set; then the deployed and idle time of the deployed robots ``dep``."""
    n = phase.shape[0]
    for r in range(n):
        if not free[r] or phase[r] != phase_before[r]:
            continue
        kd = tkind[r]
        if kd == TARGET_TASK:
            phase[r] = PHASE_COLLECTING
        elif kd == TARGET_BASE:
            j = tid_arr[r]
            d = math.hypot(xy[r, 0] - base_xy[j, 0], xy[r, 1] - base_xy[j, 1])
            phase[r] = PHASE_AT_BASE if d <= base_radius else PHASE_RETURNING
        else:
            phase[r] = PHASE_INITIAL
    for r in range(n):
        if dep[r]:
            deployed_time[r] += dt
            if tkind[r] == TARGET_NONE:
                idle_time[r] += dt


def drive_begin_py(kind, tid, valid, twist, use_twist, active, sensed, prox, phase, tkind,
                   tid_arr, v_max0, w_max0, speed_factor, pickup, base_xy, stop_task,
                   stop_base, v_ach, nav, free, phase_before):
    """The drive up to the motion step: :func:`drive_targets_py` then
    :func:`drive_commands_py`; returns ``(invalid, v, w)``."""
    invalid = _drive_targets(kind, tid, valid, active, phase, tkind, tid_arr, free,
                             phase_before)
    v, w = _drive_commands(twist, use_twist, free, tkind, tid_arr, sensed, prox, v_max0,
                           w_max0, speed_factor, pickup, base_xy, stop_task, stop_base, v_ach,
                           nav)
    return invalid, v, w


def drive_end_py(xy, vo, wo, dist, rising, robot_hits, t, active, dep, free, phase,
                 phase_before, robots, task_args, starts, done):
    """The drive after the motion step (``xy``, ``vo``, ``wo``, ``dist``, ``rising``
    its results): :func:`drive_motion_py`, :func:`arrivals_py`, :func:`busy_timers_py`
    and, unless a timer ran out, :func:`drive_finish_py`. ``robots``: ``(tkind,
    tid_arr, load, capacity, busy_left, busy_task, load_time, unload_time, known, pickup,
    base_xy, v_ach, w_ach, odometry, collisions, deployed_time, idle_time, dt)``;
    ``task_args``: ``(task_state, task_amount, task_loader, task_t_load, r2_task,
    r2_base, base_radius)`` (``OrchardWorld._task_args``). Returns ``(hits, n_starts,
    n_done)``."""
    (tkind, tid_arr, load, capacity, busy_left, busy_task, load_time, unload_time, known,
     pickup, base_xy, v_ach, w_ach, odometry, collisions, deployed_time, idle_time,
     dt) = robots
    task_state, task_amount, task_loader, task_t_load, r2_task, r2_base, base_radius = \
        task_args
    hits = _drive_motion(vo, wo, dist, rising, v_ach, w_ach, odometry, collisions, robot_hits)
    n_starts = _arrivals(xy, t, free, tkind, tid_arr, phase, load, capacity, busy_left,
                         busy_task, load_time, unload_time, known, pickup, base_xy, task_state,
                         task_amount, task_loader, task_t_load, r2_task, r2_base, starts)
    n_done = _busy_timers(phase, active, busy_left, dt, done)
    if n_done == 0:
        _drive_finish(xy, free, phase, phase_before, tkind, tid_arr, base_xy, base_radius, dep,
                      deployed_time, idle_time, dt)
    return hits, n_starts, n_done


_drive_targets = drive_targets_py
_drive_commands = drive_commands_py
_drive_motion = drive_motion_py
_arrivals = arrivals_py
_busy_timers = busy_timers_py
_drive_finish = drive_finish_py
_drive_begin = drive_begin_py
_drive_end = drive_end_py


def world_drive_py(kind, tid, valid, twist, use_twist, active, present, dep, sensed, prox,
                   pose, picker_xy, robot_hits, t, drive):
    """Steps 3 to 6 of ``OrchardWorld.step`` with the kinematic backend in one call
    (``OrchardWorld._drive``): :func:`drive_begin_py`, the motion step
    (:func:`motion_step_py`), :func:`drive_end_py`.

    ``drive``: ``OrchardWorld._drive_args`` (the world's arrays and constants in the
    order unpacked below; one tuple, so that the batch step can inline this kernel).
    Updates the world's arrays in place. Writes ``free``, ``phase_before``, the loads
    started ``starts (R, 2)`` (robot, task) and the robots whose timer ran out
    ``done (R,)``; returns ``(new_pose, invalid, hits, n_starts, n_done)``. With
    ``n_done > 0`` the completions, then :func:`drive_finish_py`, are left to the
    caller (the completions call the radio and the task table).
    """
    (phase, tkind, tid_arr, load, capacity, busy_left, busy_task, load_time, unload_time,
     known, v_max0, w_max0, speed_factor, pickup, base_xy, stop_task, stop_base, v_ach,
     w_ach, odometry, collisions, deployed_time, idle_time, nav, dt, motion, prev_hit,
     task_state, task_amount, task_loader, task_t_load, r2_task, r2_base, base_radius, free,
     phase_before, starts, done) = drive
    invalid, v, w = _drive_begin(kind, tid, valid, twist, use_twist, active, sensed, prox,
                                 phase, tkind, tid_arr, v_max0, w_max0, speed_factor, pickup,
                                 base_xy, stop_task, stop_base, v_ach, nav, free, phase_before)
    new, vo, wo, dist, rising = _motion_step(
        pose, v, w, present, dt, motion[0], motion[1], motion[2], motion[3], motion[4],
        motion[5], motion[6], motion[7], motion[8], motion[9], motion[10], motion[11],
        picker_xy, motion[12], motion[13], prev_hit)
    hits, n_starts, n_done = _drive_end(
        new, vo, wo, dist, rising, robot_hits, t, active, dep, free, phase, phase_before,
        (tkind, tid_arr, load, capacity, busy_left, busy_task, load_time, unload_time, known,
         pickup, base_xy, v_ach, w_ach, odometry, collisions, deployed_time, idle_time, dt),
        (task_state, task_amount, task_loader, task_t_load, r2_task, r2_base, base_radius),
        starts, done)
    return new, invalid, hits, n_starts, n_done


def timed_observe_py(status, speed, target, active, known, n_pub, first_heard, work_units,
                     dt, t, k_next, thesis, k0, first, period, b1_start, gaps, n_slots, rcv,
                     msgs, inbox_size):
    """The timed-task env's batch observation arrays (the compiled kernel's source; see
    ``TimedTasksEnv._observe``): ``self``, ``tasks``, ``inbox`` float32,
    ``action_mask`` int8, the action -> task id table ``(R, 1 + S)`` and the number of
    deliveries that did not fit in an inbox. ``k_next`` is the step the actions will
    run on (thesis feedback windows)."""
    n = status.shape[0]
    s = np.empty((n, 16), dtype=np.float32)
    tasks = np.empty((n, n_slots, 8), dtype=np.float32)
    inbox = np.empty((n, inbox_size, 7), dtype=np.float32)
    mask = np.empty((n, 1 + n_slots), dtype=np.int8)
    ids = np.empty((n, 1 + n_slots), dtype=np.int64)
    dropped = _timed_observe_into(s, tasks, inbox, mask, ids, status, speed, target, active,
                                  known, n_pub, first_heard, work_units, dt, t, k_next, thesis,
                                  k0, first, period, b1_start, gaps, rcv, msgs)
    return s, tasks, inbox, mask, ids, dropped


def timed_observe_into_py(s, tasks, inbox, mask, ids, status, speed, target, active, known,
                          n_pub, first_heard, work_units, dt, t, k_next, thesis, k0, first,
                          period, b1_start, gaps, rcv, msgs):
    """:func:`timed_observe_py` into the given arrays (any contents; every element is
    written); returns the deliveries that did not fit in an inbox."""
    n, n_slots = status.shape[0], tasks.shape[1]
    s[...] = 0.0
    tasks[...] = 0.0
    mask[...] = 0
    ids[...] = -1
    t32 = np.float32(t)
    for i in range(n):
        s[i, 9] = status[i]
        s[i, 14] = speed[i]
        j = target[i]
        s[i, 12] = j
        if j >= 0:
            s[i, 11], s[i, 8] = float(TARGET_TASK), float(PHASE_WORKING)
        mask[i, 0] = 1
        q = 0
        for j in range(n_pub):
            if q == n_slots:
                break
            if known[i, j]:
                ids[i, 1 + q] = j
                row = tasks[i, q]
                row[0], row[1], row[5] = 1.0, j, 1.0
                row[6] = t32 - np.float32(first_heard[i, j])
                row[7] = work_units[i, j] * dt
                if active[i]:
                    ok = True
                    if thesis and gaps and k0[i, j] >= 0:
                        ok = (k_next + first - k0[i, j]) % period >= b1_start
                    if ok:
                        mask[i, 1 + q] = 1
                q += 1
    inbox[...] = 0.0
    return _fill_inbox_into(inbox, rcv, msgs)


# the compiled dispatchers once kernel() has built them
_timed_observe = timed_observe_py
_timed_observe_into = timed_observe_into_py

# TimedWorld scalars in the step kernel's ``wi`` (int64) and ``wf`` (float64) arrays
(WI_K, WI_NPUB, WI_NCOMP, WI_ACTIVATIONS, WI_SWITCHES, WI_REDUNDANT, WI_IDLE, WI_DEPLOYED,
 WI_NSEG, WI_NCOMPLETERS, WI_INVALID, WI_DROPPED, WI_PYTHON, WI_ERROR, WI_FAULT_AFTER) = range(15)
N_WI = 15  # WI_INVALID .. WI_PYTHON: the batch step's (core.timed_batched); WI_ERROR: the
# radio's error bits (its ring full: never expected, the ring is sized for the episode);
# WI_FAULT_AFTER and WF_NEXT_FAULT: Faults.next_after and next_t, for the batch step
WF_T, WF_NEXT_BEACON, WF_NEXT_DUE, WF_FIRST_WORK, WF_COMPLETED, WF_WAIT, WF_NEXT_FAULT = range(7)
N_WF = 7
_ANNOUNCE, _FINISHED, _TIMED = 2, 1, 2  # radio.ANNOUNCE, radio.FINISHED, radio.TIMED
# positions in the step kernel's ``arrays`` and ``tail`` tuples (TimedWorld._args, _tail)
A_KNOWN, A_FIRST_HEARD, A_WORK_UNITS, A_K0, A_TARGET, A_SPEED, A_STATUS, A_ACTIVE = (
    0, 2, 4, 6, 13, 19, 22, 23)
T_DT, T_THESIS, T_FIRST, T_PERIOD, T_B1_START, T_GAPS = 0, 1, 3, 7, 8, 9


def timed_set_targets_py(target, next_tx, wf):
    """``TimedWorld._set_targets`` (the targets are already in ``target``)."""
    nd = math.inf
    for r in range(target.shape[0]):
        if target[r] >= 0 and next_tx[r] < nd:
            nd = next_tx[r]
    wf[WF_NEXT_DUE] = nd


def timed_send_py(radio, rngs, b, snd, task, kind, m, k, t, wi):
    """``TimedWorld._flush``: the step's ``m`` broadcasts ``(snd, task, kind)`` as one
    ``Radio.send`` call, by the radio's own functions (range, loss and jitter draws from
    world ``b``'s generator in ``rngs``). ``radio``: ``TimedWorld._radio_args``,
    ``(ring, chan, ge, radio row, node positions, robot positions)``."""
    ring, chan, ge, rwi, node_xy, robot_xy = radio
    first = rwi[RI_TAIL]
    for i in range(m):
        s = snd[i]
        ring_send_py(ring, chan, rwi, robot_xy, rngs, b, k, t, s, task[i], _TIMED, kind[i],
                     node_xy[s, 0], node_xy[s, 1])
    sent_py(ring, chan, ge, rwi, rngs, b, k, first)
    wi[WI_ERROR] |= rwi[RI_ERROR]


_timed_set_targets = timed_set_targets_py
_timed_send = timed_send_py


def timed_step_py(tid, wi, wf, arrays, seg, completers, radio, rngs, b, tail, n_slots,
                  inbox_size, n_deployed):
    """``TimedWorld.step``'s kernel and ``TimedTasksEnv._observe`` as one call:
    :func:`timed_advance_py` then :func:`timed_observe_py`, whose arrays it returns."""
    rcv, msgs = _timed_advance(tid, wi, wf, arrays, seg, completers, radio, rngs, b, tail,
                               n_deployed)
    return _timed_observe(
        arrays[A_STATUS], arrays[A_SPEED], arrays[A_TARGET], arrays[A_ACTIVE],
        arrays[A_KNOWN], wi[WI_NPUB], arrays[A_FIRST_HEARD], arrays[A_WORK_UNITS], tail[T_DT],
        wf[WF_T], wi[WI_K] + 1, tail[T_THESIS], arrays[A_K0], tail[T_FIRST], tail[T_PERIOD],
        tail[T_B1_START], tail[T_GAPS], n_slots, rcv, msgs, inbox_size)


def timed_advance_py(tid, wi, wf, arrays, seg, completers, radio, rngs, b, tail, n_deployed):
    """The world step of ``TimedWorld.step`` (steps 2 to 6 of :mod:`core.timed`; the
    faults of step 1 have fired, and the robots' ``active``, ``can_radio``, ``speed``
    and ``n_deployed`` are the step's). Any radio channel: range, loss and jitter run
    on the radio's own functions, drawing from world ``b``'s generator in ``rngs``.
    ``wf[WF_T]`` and ``wi[WI_K]`` already hold the new time and step; ``tid`` the
    robots' chosen task ids, which this sets to -1 for robots that are not active.
    Segments go to ``seg`` rows ``(robot, task, t0, t1)``, completers to
    ``completers``, the step's broadcasts to the world radio's ring (``radio``, one
    ``Radio.send`` call: :func:`timed_send_py`). Returns the inbox deliveries
    ``(receivers (D,), messages (D, 6))`` (the radio's
    :func:`~alliance_marl.envs.core.radio.deliver_py`, inlined; ``expiry``: the radio's
    ``task_expiry``, applied at every step). ``arrays`` and ``tail``: ``TimedWorld._args`` and
    ``_tail``, tuples (passing them whole, rather than their items one by one, saves
    numba about 50 reference counts a step)."""
    (known, heard_done, first_heard, last_heard, work_units, b1_iters, k0, publish_at,
     t_publish, t_complete, completions, completer, taken_t, target, last_task, seg_start,
     next_tx, period, per_robot_done, speed, req, can_radio, status, active,
     work_over) = arrays
    (dt, thesis, b1_on, first, n_min, expiry, beacon_period, t_period, b1_start,
     gaps) = tail
    n, n_tasks = known.shape
    t, k = wf[WF_T], wi[WI_K]
    eps = 1e-9
    wi[WI_NCOMPLETERS] = 0
    wf[WF_COMPLETED] = 0.0
    wf[WF_WAIT] = (wi[WI_NPUB] - wi[WI_NCOMP]) * dt
    # outgoing messages of this step (TimedWorld._out): sender, task, kind
    cap_out = 2 * n_tasks + 2 * n
    o_snd = np.empty(cap_out, dtype=np.int64)
    o_task = np.empty(cap_out, dtype=np.int64)
    o_kind = np.empty(cap_out, dtype=np.int64)
    m = 0
    n_pub = wi[WI_NPUB]
    if n_pub < n_tasks and publish_at[n_pub] <= t + eps:  # _publish
        i1 = np.searchsorted(publish_at, t + eps, side="right")
        for j in range(n_pub, i1):
            t_publish[j] = t
            o_snd[m], o_task[m], o_kind[m] = n, j, _ANNOUNCE
            m += 1
        wi[WI_NPUB] = n_pub = i1
    if t + eps >= wf[WF_NEXT_BEACON]:  # _beacon
        wf[WF_NEXT_BEACON] += beacon_period
        for j in range(n_pub):
            if completions[j] == 0:
                o_snd[m], o_task[m], o_kind[m] = n, j, _ANNOUNCE
                m += 1
    same = True
    for r in range(n):
        if not active[r]:  # the targets of robots that cannot act are ignored
            tid[r] = -1
        if tid[r] != target[r]:
            same = False
    if not same:  # _retarget
        for r in range(n):
            old, j = target[r], tid[r]
            if old == j:
                continue
            if old >= 0:
                q = wi[WI_NSEG]
                seg[q, 0], seg[q, 1], seg[q, 2], seg[q, 3] = r, old, seg_start[r], t - dt
                wi[WI_NSEG] = q + 1
            if j < 0:
                continue
            wi[WI_ACTIVATIONS] += 1
            last = last_task[r]
            if last >= 0 and last != j and completions[last] == 0:
                wi[WI_SWITCHES] += 1
            last_task[r] = j
            seg_start[r] = t - dt
            if taken_t[j] != taken_t[j]:
                taken_t[j] = t
            if wf[WF_FIRST_WORK] != wf[WF_FIRST_WORK]:
                wf[WF_FIRST_WORK] = t
            if k0[r, j] < 0:
                k0[r, j] = k
        for r in range(n):
            target[r] = tid[r]
        _timed_set_targets(target, next_tx, wf)
    n_work = 0
    for r in range(n):
        if target[r] >= 0:
            n_work += 1
    if n_work:  # _work; the pairs are fixed at its start
        pairs = np.empty(n_work, dtype=np.int64)
        q = 0
        for r in range(n):
            if target[r] >= 0:
                pairs[q] = r
                q += 1
        done = np.zeros(n_work, dtype=np.bool_)
        kc = k + first
        for q in range(n_work):
            r = pairs[q]
            j = target[r]
            if thesis:
                if not b1_on[(kc - k0[r, j]) % t_period]:
                    continue
                n1 = b1_iters[r, j] + 1
                b1_iters[r, j] = n1
                u = work_units[r, j] + speed[r]
                work_units[r, j] = u
                done[q] = u >= req[r] and n1 > n_min
            else:
                u = work_units[r, j] + speed[r]
                work_units[r, j] = u
                done[q] = u >= req[r]
        for q in range(n_work):  # _finish, in robot order
            if not done[q]:
                continue
            r = pairs[q]
            j = target[r]
            known[r, j] = False
            heard_done[r, j] = True
            p = wi[WI_NSEG]
            seg[p, 0], seg[p, 1], seg[p, 2], seg[p, 3] = r, j, seg_start[r], t
            wi[WI_NSEG] = p + 1
            target[r] = -1
            _timed_set_targets(target, next_tx, wf)
            if can_radio[r]:
                o_snd[m], o_task[m], o_kind[m] = r, j, _FINISHED
                m += 1
            if completions[j] == 0:
                completions[j] = 1
                completer[j] = r
                t_complete[j] = t
                wi[WI_NCOMP] += 1
                per_robot_done[r] += 1
                completers[wi[WI_NCOMPLETERS]] = r
                wi[WI_NCOMPLETERS] += 1
                wf[WF_COMPLETED] += 1.0
            else:
                wi[WI_REDUNDANT] += 1
    wi[WI_DEPLOYED] += n_deployed
    wi[WI_IDLE] += n_deployed - n_work
    if t + eps >= wf[WF_NEXT_DUE]:  # ACTIVATED at each robot's period while it works
        for r in range(n):
            if target[r] >= 0 and next_tx[r] <= t + eps and can_radio[r]:
                next_tx[r] = t + period[r]
                o_snd[m], o_task[m], o_kind[m] = r, target[r], 0
                m += 1
        nd = math.inf
        for r in range(n):
            if target[r] >= 0 and next_tx[r] < nd:
                nd = next_tx[r]
        wf[WF_NEXT_DUE] = nd if nd > t + eps else t + dt  # overdue: robots without radio
    if m > 0:  # (the send and the delivery are skipped when they have nothing to do)
        _timed_send(radio, rngs, b, o_snd, o_task, o_kind, m, k, t, wi)
    # _deliver: Radio.collect, then announcements and FINISHED update the task lists
    rwi = radio[3]
    if rwi[RI_HEAD] == rwi[RI_TAIL] and expiry == math.inf:  # nothing in flight
        return np.empty(0, dtype=np.int64), np.empty((0, 6))
    news = (known, heard_done, work_over, first_heard, last_heard)
    return rd.deliver_py(radio[0], rwi, news, can_radio, expiry, True, radio[1][4] > 0.0, k, t)


_timed_advance = timed_advance_py


def use_compiled(cfg) -> bool:
    """Whether ``cfg.kernels`` runs the kernels compiled (``"numba"`` or ``"auto"``) or
    as the Python functions (``"python"``)."""
    return getattr(cfg, "kernels", "numba") != "python"


_INLINED = ("timed_send", "drive_begin", "drive_commands", "drive_targets", "drive_motion",
            "arrivals", "busy_timers", "drive_finish", "fill_inbox_into", "observe_into",
            "motion_step", "drive_end", "world_drive")
"""Kernels compiled into the kernels that call them (numba's ``inline="always"``): a
compiled call counts a reference for each array it takes, at every call, and the
counts of a function compiled into its caller are mostly pruned. The orchard's drive
kernels are compiled into ``world_drive_py`` and it, with ``observe_into_py``, into the
vector env's batch step, so a world step there counts 561 references where it counted
891 (``scripts/nrt_refcounts.py``). numba inlines a call only with at most 30
arguments (CPython passes more as one tuple, which numba cannot inline): hence the
``drive`` tuple of ``world_drive_py`` and the ``robots`` / ``task_args`` tuples of
``drive_end_py``."""


def kernel(name: str, compiled: bool = True):
    """The kernel ``name`` (the function ``name + "_py"`` of this module): compiled, or
    loaded from numba's cache, on first call; with ``compiled=False`` the Python
    function itself. Compiling a kernel first compiles the kernels it calls (the module
    globals ``"_" + name`` its code names) and points those globals at them."""
    g = globals()
    src = g.get(name + "_py")
    if src is None:
        raise KeyError(f"no kernel {name!r}")
    if not compiled:
        return src
    fn = _compiled.get(name)
    if fn is None:
        import numba

        global ring_send_py, sent_py
        rd.compile_pieces()  # the radio's functions the timed step calls
        ring_send_py, sent_py = rd.ring_send_py, rd.sent_py
        for called in src.__code__.co_names:
            if called.startswith("_") and called[1:] + "_py" in g:
                g[called] = kernel(called[1:])
        opts = {"inline": "always"} if name in _INLINED else {}
        fn = numba.njit(cache=True, fastmath=False, nogil=True, **opts)(src)
        _compiled[name] = fn
    return fn
