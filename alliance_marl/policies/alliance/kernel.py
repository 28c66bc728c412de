"""The compiled step of one ALLIANCE controller in task mode (optional, needs ``numba``).

:class:`~alliance_marl.policies.alliance.motivation.Motivation` and
:class:`~alliance_marl.policies.alliance.controller.AllianceController` are the
source of truth. :func:`controller_step_py` is a second implementation of
``AllianceController.act`` for the task-mode controllers of both envs: snapping the
time, the behaviour sets from the task slots and the return-to-base sets, every inbox
message (:meth:`Motivation.hear`) and the motivation update (:meth:`Motivation.step`),
with the same floating-point operations in the same order.
The compiled controller is used when numba imports, the parameters are constants
(no callable, no per-task override), the attempt log has no listeners and no trace
is recorded; otherwise the Python code runs (see ``AllianceController`` for the
switch). ``tests/policies/test_alliance_kernel.py`` checks that both give the same
actions, event counts, attempt logs and motivation state, step by step.

State of one robot (all ``float64``; teammates are robot indices; ``NaN`` = absent).
A key is an index: the return set of base ``b`` is ``b``, the task with id ``j`` is
``n_bases + j`` (``P_NB``), so the task capacity can grow at the end.

- ``sc`` scalars (the ``SC_*`` offsets), including the event counters;
- ``kr[f, key, k]`` per (task, teammate): first-ever and latest ACTIVATED arrival,
  the claim table of :meth:`Motivation._claim` (``REC_T``), and the heard-attempt table
  (arrival, sender stamp, insertion number: Python's dict order);
- ``ks[f, key]`` per task: whether the claim table has the key, pending own attempts
  (end, outcome, insertion number);
- ``ss[f, i]`` per behaviour set (position ``i``): motivation, task id, target.

Attempt-log operations are written to ``ev`` rows ``(op, robot, task id, time,
outcome)`` (op 0 = open, 1 = close) in the order the Python code performs them; the
controller replays them into the log after the call.
"""

from __future__ import annotations

import math

import numpy as np

from alliance_marl.envs.obs_layout import (
    ACTIVATED,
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
    TYPE_RETURN,
)

EPS_T = 1e-6  # = motivation.EPS_T
REL_TOL = 1e-9  # = motivation._REL_TOL

# sc: scalars of one robot
(SC_AKEY, SC_APOS, SC_MA, SC_SINCE, SC_SWEEP_AT, SC_PEND_T0, SC_TM_NEXT, SC_TM_N, SC_SEQ,
 SC_NSETS, SC_TARGET, SC_NREC, SC_NPEND, SC_JITTER, SC_NEV, SC_NCAND, SC_T) = range(17)
SC_COUNTS = 17
COUNT_NAMES = ("activations", "resets", "finished", "acquiesced", "gave_up", "reset",
               "infeasible", "gone")
"""Order of the event counters in ``sc[SC_COUNTS:]`` (= ``Motivation.counts``)."""
N_SC = SC_COUNTS + len(COUNT_NAMES)
(C_ACT, C_RESETS, C_FINISHED, C_ACQ, C_GAVE_UP, C_RESET, C_INFEASIBLE, C_GONE) = range(8)
# outcome codes in events and pending attempts: index into attempts.OUTCOMES
OC_FINISHED, OC_ACQ, OC_GAVE_UP, OC_RESET, OC_INFEASIBLE, OC_GONE, OC_SILENT = range(7)
_COUNT_OF = np.array([C_FINISHED, C_ACQ, C_GAVE_UP, C_RESET, C_INFEASIBLE, C_GONE, -1])

# kr: per (task, teammate)
KR_FIRST, KR_LAST, KR_REC_T, KR_TM_TA, KR_TM_TS, KR_TM_SEQ = range(6)
N_KR = 6
# ks: per task
KS_REC, KS_PEND_TE, KS_PEND_OC, KS_PEND_SEQ = range(4)
N_KS = 4
# ss: per behaviour set
SS_M, SS_ID, SS_TGT = range(3)
N_SS = 3

# par: parameters and options of one robot
(P_THETA, P_TAU, P_FAST, P_SLOW, P_PHI, P_PSI, P_LAM, P_DT, P_F, P_INDEX, P_RWA, P_CLAMP,
 P_RANDOM_TIE, P_HOLD, P_NB) = range(15)
N_PAR = 15

# return codes of controller_step_py besides a target >= 0
PICK = -1  # a random tie-break is needed: candidates in cand[:sc[SC_NCAND]]
GROW_TASKS = -2  # a task key >= the task capacity of kr / ks
GROW_ROBOTS = -3  # a sender index >= the teammate capacity of kr
BAD_INPUT = -4  # a negative, huge or fractional id, a return for no base, a bad time
MAX_ID = 2**24  # the controller's bound on observed ids (controller.MAX_ID)


def new_state(n_sets: int, n_tasks: int, n_robots: int, n_events: int):
    """Fresh state arrays ``(sc, kr, ks, ss, ev, cand)`` of one robot (a reset)."""
    sc = np.zeros(N_SC)
    sc[SC_AKEY] = sc[SC_APOS] = -1.0
    sc[SC_PEND_T0] = math.inf
    sc[SC_JITTER] = 1.0
    kr = np.full((N_KR, n_tasks, n_robots), np.nan)
    kr[KR_TM_SEQ] = -1.0
    ks = np.zeros((N_KS, n_tasks))
    ks[KS_PEND_TE] = np.nan
    ks[KS_PEND_SEQ] = -1.0
    ss = np.zeros((N_SS, n_sets))
    ev = np.zeros((n_events, 5))
    cand = np.zeros(n_sets, dtype=np.int64)
    return sc, kr, ks, ss, ev, cand


def grow(kr, ks, n_tasks: int, n_robots: int):
    """``kr``, ``ks`` enlarged to ``n_tasks`` tasks and ``n_robots`` teammates."""
    k0, r0 = kr.shape[1], kr.shape[2]
    kr2 = np.full((N_KR, n_tasks, n_robots), np.nan)
    kr2[KR_TM_SEQ] = -1.0
    kr2[:, :k0, :r0] = kr
    ks2 = np.zeros((N_KS, n_tasks))
    ks2[KS_PEND_TE] = np.nan
    ks2[KS_PEND_SEQ] = -1.0
    ks2[:, :k0] = ks
    return kr2, ks2


def snap_py(t, f, dt):
    """``AllianceController._snap``: ``round(t * f) / f`` or ``round(t / dt) * dt``."""
    if f > 0:
        return np.rint(t * f) / f
    return np.rint(t / dt) * dt


def event_py(sc, ev, op, who, key, t, oc):
    """Append one attempt-log operation to ``ev``."""
    e = int(sc[SC_NEV])
    ev[e, 0] = op
    ev[e, 1] = who
    ev[e, 2] = key
    ev[e, 3] = t
    ev[e, 4] = oc
    sc[SC_NEV] = e + 1


def claim_py(t, key, sc, kr, ks, par):
    """``Motivation._claim``: ``(min delta_slow over live claims or NaN, heard)``."""
    tau = par[P_TAU] - EPS_T
    phi = par[P_PHI]
    best = np.nan
    heard = False
    left = 0
    for k in range(kr.shape[2]):
        tl = kr[KR_REC_T, key, k]
        if tl != tl:
            continue
        if t - tl >= tau:
            kr[KR_REC_T, key, k] = np.nan
            continue
        left += 1
        heard = True
        if t - kr[KR_FIRST, key, k] < phi - EPS_T:
            r = par[P_SLOW]
            if best != best or r < best:
                best = r
    if left == 0:
        ks[KS_REC, key] = 0.0
        sc[SC_NREC] -= 1
    return best, heard


def deactivate_py(t, oc, t_end, sc, ks, ss, ev, par):
    """``Motivation._deactivate`` with outcome code ``oc`` (``t_end`` < 0: ``t``)."""
    key = int(sc[SC_AKEY])
    if oc == OC_GONE or oc == OC_INFEASIBLE:
        if ks[KS_PEND_SEQ, key] < 0:
            ks[KS_PEND_SEQ, key] = sc[SC_SEQ]
            sc[SC_SEQ] += 1
            sc[SC_NPEND] += 1
        ks[KS_PEND_TE, key] = t
        ks[KS_PEND_OC, key] = oc
        sc[SC_PEND_T0] = min(sc[SC_PEND_T0], t)
    else:
        event_py(sc, ev, 1, par[P_INDEX], key, t if t_end < 0 else t_end, oc)
        sc[SC_COUNTS + _COUNT_OF[oc]] += 1
    sc[SC_AKEY] = -1.0
    sc[SC_APOS] = -1.0
    sc[SC_MA] = 0.0
    for i in range(int(sc[SC_NSETS])):
        ss[SS_M, i] = 0.0


def activate_py(i, t, sc, ks, ss, ev, par):
    """``Motivation._activate`` of set ``i`` with the value in ``ss[SS_M, i]``; returns
    the set's target."""
    v = ss[SS_M, i]
    if par[P_CLAMP] != 0 and v > par[P_THETA]:
        v = par[P_THETA]
    key = int(ss[SS_ID, i])
    if ks[KS_PEND_SEQ, key] >= 0:
        event_py(sc, ev, 1, par[P_INDEX], key, ks[KS_PEND_TE, key], ks[KS_PEND_OC, key])
        ks[KS_PEND_SEQ, key] = -1.0
        ks[KS_PEND_TE, key] = np.nan
        sc[SC_NPEND] -= 1
    event_py(sc, ev, 0, par[P_INDEX], key, t, -1)
    sc[SC_AKEY] = key
    sc[SC_APOS] = i
    sc[SC_MA] = v
    sc[SC_SINCE] = t
    sc[SC_COUNTS + C_ACT] += 1
    for j in range(int(sc[SC_NSETS])):
        ss[SS_M, j] = 0.0
    target = ss[SS_TGT, i]
    sc[SC_TARGET] = target
    return int(target)


def _ordered(seq, keys, n):
    """``keys[:n]`` sorted by their insertion numbers ``seq[:n]``."""
    order = np.argsort(seq[:n], kind="mergesort")
    return keys[:n][order]


def controller_step_py(time, tasks, inbox, mask, selfv, sc, kr, ks, ss, ev, cand, par):
    """One ``AllianceController.act`` in task mode; returns the target, or
    :data:`PICK` (then the caller draws from ``cand`` and calls :func:`activate_py`),
    or a negative code (:data:`GROW_TASKS`, :data:`GROW_ROBOTS`, :data:`BAD_INPUT`)
    before any state has changed (``sc[SC_T]`` aside)."""
    n_task, n_rob = kr.shape[1], kr.shape[2]
    index = int(par[P_INDEX])
    nb = int(par[P_NB])
    # ---- validate first: nothing changes on a negative code
    n_slots = tasks.shape[0]
    if (n_slots + nb > ss.shape[1] or mask.shape[0] < 1 + n_slots + nb or time.shape[0] < 1
            or tasks.shape[1] <= T_ID or inbox.shape[1] <= I_KIND
            or selfv.shape[0] <= max(S_STATUS, S_PHASE)):
        return BAD_INPUT
    if not (time[0] >= 0.0 and time[0] < np.inf):
        return BAD_INPUT
    for s in range(n_slots):
        if tasks[s, T_VALID] > 0.5:
            v = tasks[s, T_ID]
            if not (v >= 0.0 and v <= MAX_ID):  # NaN fails both
                return BAD_INPUT
            j = int(v)
            if j != v:
                return BAD_INPUT
            if nb + j >= n_task:
                return GROW_TASKS
    n_rows = inbox.shape[0]
    for r in range(n_rows):
        if inbox[r, I_VALID] != 0:
            vj, vk, vt = inbox[r, I_TASK], inbox[r, I_SENDER], inbox[r, I_TIME]
            if not (vj >= 0.0 and vj <= MAX_ID and vk >= 0.0 and vk <= MAX_ID
                    and vt >= 0.0 and vt < np.inf):
                return BAD_INPUT
            j, k = int(vj), int(vk)
            if j != vj or k != vk:
                return BAD_INPUT
            if int(inbox[r, I_TYPE]) == TYPE_RETURN:
                if j >= nb:
                    return BAD_INPUT
            elif nb + j >= n_task:
                return GROW_TASKS
            if k >= n_rob:
                return GROW_ROBOTS
    f, dt = par[P_F], par[P_DT]
    t = snap_py(np.float64(time[0]), f, dt)
    sc[SC_T] = t
    sc[SC_NEV] = 0
    # ---- behaviour sets (AllianceController._new_sets, Motivation.set_sets)
    n_old = int(sc[SC_NSETS])
    n = 0
    same = True
    for s in range(n_slots):
        if tasks[s, T_VALID] > 0.5:
            j = nb + int(tasks[s, T_ID])
            if n >= n_old or ss[SS_ID, n] != j or ss[SS_TGT, n] != 1 + s:
                same = False
            n += 1
    n += nb  # the return sets follow the task sets
    if not same or n != n_old:
        seen = np.zeros(n_task, dtype=np.bool_)
        for s in range(n_slots):
            if tasks[s, T_VALID] > 0.5:
                j = nb + int(tasks[s, T_ID])
                if seen[j]:
                    return BAD_INPUT  # one task in two slots: not a set list the envs make
                seen[j] = True
        akey = sc[SC_AKEY]
        old_m = np.zeros(n_task)
        if akey < 0:
            for i in range(n_old):
                old_m[int(ss[SS_ID, i])] = ss[SS_M, i]
        i = 0
        apos = -1
        for s in range(n_slots + nb):
            if s < n_slots:
                if tasks[s, T_VALID] <= 0.5:
                    continue
                j = nb + int(tasks[s, T_ID])
            else:
                j = s - n_slots  # the return set of base j
            ss[SS_ID, i] = j
            ss[SS_TGT, i] = 1 + s
            ss[SS_M, i] = old_m[j]  # 0 while a set is active
            if j == akey:
                apos = i
            i += 1
        sc[SC_NSETS] = n
        if akey >= 0:
            sc[SC_APOS] = apos
    # ---- inbox (Motivation.hear)
    resets = np.empty(n_rows, dtype=np.int64)
    n_resets = 0
    fin_key = np.empty(n_rows, dtype=np.int64)
    fin_ts = np.empty(n_rows)
    n_fin = 0
    for r in range(n_rows):
        if inbox[r, I_VALID] == 0:
            continue
        key, k = int(inbox[r, I_TASK]), int(inbox[r, I_SENDER])
        if int(inbox[r, I_TYPE]) != TYPE_RETURN:
            key += nb
        kind = int(inbox[r, I_KIND])
        ts = snap_py(np.float64(inbox[r, I_TIME]), f, dt)
        if k == index:
            if kind != ACTIVATED:
                fin_key[n_fin] = key
                fin_ts[n_fin] = ts
                n_fin += 1
            continue
        if kind == ACTIVATED:
            if kr[KR_TM_SEQ, key, k] < 0:
                event_py(sc, ev, 0, k, key, ts, -1)
                kr[KR_TM_SEQ, key, k] = sc[SC_SEQ]
                sc[SC_SEQ] += 1
                sc[SC_TM_N] += 1
            kr[KR_TM_TA, key, k] = t
            kr[KR_TM_TS, key, k] = ts
            if key < nb:  # a teammate returning to a base: no claim, no reset
                continue
            if kr[KR_FIRST, key, k] != kr[KR_FIRST, key, k]:
                kr[KR_FIRST, key, k] = t
                resets[n_resets] = key
                n_resets += 1
            kr[KR_LAST, key, k] = t
            if ks[KS_REC, key] == 0:
                ks[KS_REC, key] = 1.0
                sc[SC_NREC] += 1
            kr[KR_REC_T, key, k] = t
        else:
            if kr[KR_TM_SEQ, key, k] >= 0:
                kr[KR_TM_SEQ, key, k] = -1.0
                sc[SC_TM_N] -= 1
                event_py(sc, ev, 1, k, key, ts, OC_FINISHED)
            if ks[KS_REC, key] != 0:
                kr[KR_REC_T, key, k] = np.nan
    # ---- sensory feedback and busy (AllianceController.act)
    n = int(sc[SC_NSETS])
    idle_only = True
    for a in range(1, mask.shape[0]):
        if mask[a] != 0:
            idle_only = False
            break
    busy = False
    if sc[SC_AKEY] >= 0 and int(selfv[S_STATUS]) == STATUS_ACTIVE:
        ph = int(selfv[S_PHASE])
        if ph == PHASE_LOADING or ph == PHASE_UNLOADING:
            busy = True
        elif par[P_HOLD] != 0 and sc[SC_APOS] >= 0 and idle_only:
            busy = True
    # ---- Motivation.step
    tau = par[P_TAU]
    if sc[SC_NREC] > 0 and t >= sc[SC_SWEEP_AT]:  # _sweep
        tau_e = tau - EPS_T
        sc[SC_SWEEP_AT] = t + 0.5 * tau
        for key in range(n_task):
            if ks[KS_REC, key] == 0:
                continue
            left = 0
            for k in range(n_rob):
                tl = kr[KR_REC_T, key, k]
                if tl != tl:
                    continue
                if t - tl >= tau_e:
                    kr[KR_REC_T, key, k] = np.nan
                else:
                    left += 1
            if left == 0:
                ks[KS_REC, key] = 0.0
                sc[SC_NREC] -= 1
    skip = -1
    for e in range(n_fin):  # _own_finished
        key = fin_key[e]
        if key == sc[SC_AKEY]:
            skip = int(sc[SC_APOS])
            deactivate_py(t, OC_FINISHED, fin_ts[e], sc, ks, ss, ev, par)
        elif ks[KS_PEND_SEQ, key] >= 0:
            ks[KS_PEND_SEQ, key] = -1.0
            ks[KS_PEND_TE, key] = np.nan
            sc[SC_NPEND] -= 1
            event_py(sc, ev, 1, index, key, fin_ts[e], OC_FINISHED)
            sc[SC_COUNTS + C_FINISHED] += 1
    grace = max(tau, 2 * dt)
    if sc[SC_NPEND] > 0 and t - sc[SC_PEND_T0] >= grace - EPS_T:  # _resolve_pending
        seq = np.empty(n_task)
        keys = np.empty(n_task, dtype=np.int64)
        m = 0
        for key in range(n_task):
            if ks[KS_PEND_SEQ, key] >= 0 and t - ks[KS_PEND_TE, key] >= grace - EPS_T:
                seq[m] = ks[KS_PEND_SEQ, key]
                keys[m] = key
                m += 1
        for key in _ordered(seq, keys, m):
            oc = int(ks[KS_PEND_OC, key])
            event_py(sc, ev, 1, index, key, ks[KS_PEND_TE, key], oc)
            sc[SC_COUNTS + _COUNT_OF[oc]] += 1
            ks[KS_PEND_SEQ, key] = -1.0
            ks[KS_PEND_TE, key] = np.nan
            sc[SC_NPEND] -= 1
        t0 = math.inf
        for key in range(n_task):
            if ks[KS_PEND_SEQ, key] >= 0 and ks[KS_PEND_TE, key] < t0:
                t0 = ks[KS_PEND_TE, key]
        sc[SC_PEND_T0] = t0
    if sc[SC_TM_N] > 0 and t >= sc[SC_TM_NEXT]:  # _prune_teammates
        sc[SC_TM_NEXT] = t + 0.5 * tau
        nk = n_task * n_rob
        seq = np.empty(nk)
        flat = np.empty(nk, dtype=np.int64)
        m = 0
        for key in range(n_task):
            for k in range(n_rob):
                if kr[KR_TM_SEQ, key, k] >= 0 and t - kr[KR_TM_TA, key, k] >= tau - EPS_T:
                    seq[m] = kr[KR_TM_SEQ, key, k]
                    flat[m] = key * n_rob + k
                    m += 1
        for q in _ordered(seq, flat, m):
            key, k = q // n_rob, q % n_rob
            kr[KR_TM_SEQ, key, k] = -1.0
            sc[SC_TM_N] -= 1
            event_py(sc, ev, 1, k, key, kr[KR_TM_TS, key, k], OC_SILENT)
    akey = int(sc[SC_AKEY])
    if akey >= 0:
        rate, heard = np.nan, False
        if ks[KS_REC, akey] != 0:
            rate, heard = claim_py(t, akey, sc, kr, ks, par)
        if rate != rate:
            rate = par[P_FAST] * sc[SC_JITTER]
        a = int(sc[SC_APOS])
        oc = -1
        if not busy:
            dur = t - sc[SC_SINCE]
            if a < 0:
                oc = OC_GONE
            elif mask[int(ss[SS_TGT, a])] == 0:
                oc = OC_INFEASIBLE
            elif heard and dur > par[P_PSI] + EPS_T:
                oc = OC_ACQ
            elif dur > par[P_LAM] + EPS_T:
                oc = OC_GAVE_UP
            elif n_resets and par[P_RWA] != 0:
                for e in range(n_resets):
                    if resets[e] == akey:
                        oc = OC_RESET
                        break
        if oc < 0:
            ma = sc[SC_MA] + rate * dt
            if par[P_CLAMP] != 0 and ma > par[P_THETA]:
                ma = par[P_THETA]
            sc[SC_MA] = ma
            if a >= 0:
                sc[SC_TARGET] = ss[SS_TGT, a]
            return int(sc[SC_TARGET])
        deactivate_py(t, oc, -1.0, sc, ks, ss, ev, par)
        skip = a
    slow = np.full(n, np.nan)
    if sc[SC_NREC] > 0:
        for i in range(n):
            key = int(ss[SS_ID, i])
            if ks[KS_REC, key] != 0:
                slow[i] = claim_py(t, key, sc, kr, ks, par)[0]
    # ---- Motivation._step_idle
    sc[SC_TARGET] = 0.0
    if n == 0:
        return 0
    inc = par[P_FAST] * sc[SC_JITTER] * dt
    new = np.empty(n)
    for i in range(n):
        s = mask[int(ss[SS_TGT, i])]
        r = slow[i]
        if r == r:
            new[i] = (ss[SS_M, i] + r * dt) * s
        else:
            new[i] = (ss[SS_M, i] + inc) * s
    for e in range(n_resets):
        for i in range(n):
            if ss[SS_ID, i] == resets[e]:
                new[i] = 0.0
                sc[SC_COUNTS + C_RESETS] += 1
                break
    if skip >= 0:
        new[skip] = 0.0
    mx = new[0]
    for i in range(1, n):
        if new[i] > mx:
            mx = new[i]
    theta = par[P_THETA]
    if mx >= theta * (1.0 - REL_TOL):
        lo = mx - theta * REL_TOL
        nc = 0
        for i in range(n):
            ss[SS_M, i] = new[i]
            if new[i] >= lo:
                cand[nc] = i
                nc += 1
        if nc == 1 or par[P_RANDOM_TIE] == 0:
            return activate_py(cand[0], t, sc, ks, ss, ev, par)
        sc[SC_NCAND] = nc
        return PICK
    for i in range(n):
        ss[SS_M, i] = new[i]
    return 0


def batch_step_py(states, which, time, tasks, inbox, mask, selfv, codes, n_ev):
    """:func:`controller_step_py` of many controllers in one call: controller ``q =
    which[m]`` (state ``states[q]`` = ``(sc, kr, ks, ss, ev, cand, par)``) reads row
    ``q`` of the observation arrays (``time (Q, 1)``, ``tasks (Q, S, N_TASK)``, ...)
    and writes its return code to ``codes[m]`` and its attempt-log operations to
    replay to ``n_ev[m]``."""
    for m in range(which.shape[0]):
        q = which[m]
        sc, kr, ks, ss, ev, cand, par = states[q]
        codes[m] = _controller_step(time[q], tasks[q], inbox[q], mask[q], selfv[q], sc, kr, ks,
                                    ss, ev, cand, par)
        n_ev[m] = sc[SC_NEV]


_controller_step = controller_step_py
_compiled: dict[str, object] = {}


def compiled():
    """``(controller_step, activate)`` compiled by numba (cached on disk)."""
    if not _compiled:
        import numba

        global snap_py, event_py, claim_py, deactivate_py, activate_py, _ordered
        jit = numba.njit(cache=True, fastmath=False, nogil=True)
        snap_py, event_py, _ordered = jit(snap_py), jit(event_py), jit(_ordered)
        claim_py = jit(claim_py)
        deactivate_py, activate_py = jit(deactivate_py), jit(activate_py)
        _compiled["step"] = jit(controller_step_py)
        _compiled["activate"] = activate_py
    return _compiled["step"], _compiled["activate"]


def compiled_batch():
    """:func:`batch_step_py` compiled by numba (cached on disk)."""
    if "batch" not in _compiled:
        import numba

        global _controller_step
        _controller_step = compiled()[0]
        _compiled["batch"] = numba.njit(cache=True, fastmath=False, nogil=True)(batch_step_py)
    return _compiled["batch"]
