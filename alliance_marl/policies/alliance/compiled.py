"""One controller's ALLIANCE state in arrays, stepped by the compiled kernel.

:class:`CompiledMotivation` holds the state arrays of :mod:`.kernel` for one robot,
calls :func:`~.kernel.controller_step_py` (compiled) once per step, draws random
tie-breaks from the robot's generator, replays the attempt-log operations into the
robot's :class:`~.attempts.AttemptLog`, and writes its state back into a
:class:`~.motivation.Motivation` (:meth:`CompiledMotivation.export`) when the
controller hands the episode to the Python code or when someone reads it.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.obs_layout import I_SENDER, I_TASK, I_VALID, T_ID, T_VALID, TYPE_RETURN
from alliance_marl.policies.alliance import kernel as K
from alliance_marl.policies.alliance.attempts import OUTCOMES
from alliance_marl.policies.alliance.changes import CHANGES
from alliance_marl.policies.alliance.motivation import Motivation
from alliance_marl.policies.alliance.params import TaskKey

__all__ = ["CompiledMotivation"]


class CompiledMotivation:
    """The compiled twin of ``mot`` (a :class:`Motivation` just reset) for a task-mode
    controller with ``n_task_slots`` slots of type ``slot_type`` and ``n_bases`` return
    sets."""

    def __init__(self, mot: Motivation, n_task_slots: int, dt: float, steps_per_s: int,
                 slot_type: int, controller, n_bases: int = 0) -> None:
        self._step, self._activate = K.compiled()
        self.mot = mot
        self._ctrl = controller  # its hold_on_idle_mask
        self.slot_type = int(slot_type)
        self._nb = int(n_bases)
        self._slots = int(n_task_slots)
        self._dt = float(dt)
        self._f = float(steps_per_s)
        self._rows = 0
        self._alloc(self._nb + max(self._slots, 8), max(mot.index + 1, 4), 16)
        self.sc[K.SC_JITTER] = mot.jitter
        self.par = np.zeros(K.N_PAR)
        self._pv, self._p = -1, None  # the parameters loaded into par (version, object)
        self._o, self._hold = None, None  # the options and hold flag loaded into par

    def _alloc(self, n_tasks: int, n_robots: int, n_rows: int) -> None:
        (self.sc, self.kr, self.ks, self.ss, self.ev,
         self.cand) = K.new_state(self._slots + self._nb, n_tasks, n_robots,
                                  self._n_events(n_tasks, n_robots, n_rows))
        self._rows = n_rows
        self.state_version = getattr(self, "state_version", -1) + 1
        """Counts the reallocations of the state arrays (:meth:`state`)."""
        CHANGES.bump()

    def state(self) -> tuple:
        """The state arrays as the kernel takes them, ``(sc, kr, ks, ss, ev, cand,
        par)``; the same objects until :attr:`state_version` changes."""
        return (self.sc, self.kr, self.ks, self.ss, self.ev, self.cand, self.par)

    def ready(self, n_rows: int) -> bool:
        """Whether the next step can run the kernel as it stands (constant parameters,
        loaded; no attempt-log listener; inboxes of ``n_rows`` rows fit). A batch of
        controllers (``BatchedTeamPolicy``) steps the ready ones in one call and finishes
        each with :meth:`after_step`; the others go through :meth:`act`."""
        mot = self.mot
        p = mot.params
        if ((p.version != self._pv or p is not self._p or mot.options is not self._o
             or self._ctrl.hold_on_idle_mask != self._hold) and not self._load_params()):
            return False
        if p.attempts.has_listeners:
            return False
        if n_rows > self._rows:
            self._resize(self.kr.shape[1], self.kr.shape[2], n_rows)
        return True

    def after_step(self, code: int) -> int:
        """The end of :meth:`act` after the kernel returned ``code`` >= ``PICK``: the
        random tie-break and the attempt-log replay; returns the target."""
        sc = self.sc
        if code == K.PICK:
            cands = self.cand[:int(sc[K.SC_NCAND])]
            i = int(cands[int(self.mot.rng.integers(len(cands)))])
            code = self._activate(i, sc[K.SC_T], sc, self.ks, self.ss, self.ev, self.par)
        if sc[K.SC_NEV]:
            self._replay(self.mot.params.attempts)
        return code

    @staticmethod
    def _n_events(n_tasks: int, n_robots: int, n_rows: int) -> int:
        # hear: 1 per message; own FINISHED: 1 per message; pending: 1 per task;
        # silent teammates: 1 per (task, teammate); activation and deactivation: 3
        return 2 * n_rows + n_tasks + n_tasks * n_robots + 4

    # ------------------------------------------------------------------ params
    def _load_params(self) -> bool:
        """The parameters as numbers; False if one is not a constant."""
        p = self.mot.params
        vals = (p.const_delta_fast, p.const_delta_slow, p.const_phi, p.const_psi, p.const_lam)
        if any(v is None for v in vals):
            return False
        o, hold = self.mot.options, self._ctrl.hold_on_idle_mask
        self.par[:] = (p.theta, p.tau, *vals, self._dt, self._f, self.mot.index,
                       o.reset_while_active, o.clamp_at_theta, o.tie_break == "random", hold,
                       self._nb)
        self._pv, self._p, self._o, self._hold = p.version, p, o, hold
        return True

    # ------------------------------------------------------------------ step
    def act(self, obs: dict[str, np.ndarray]) -> int:
        """The target for ``obs``, or -1: this step needs the Python code (a parameter
        that is not a constant, an attempt-log listener, or an input the kernel does
        not model); the state is then unchanged."""
        inbox, time = obs["inbox"], obs["time"]
        if time.ndim != 1 or not self.ready(inbox.shape[0]):
            return -1
        args = (time, obs["tasks"], inbox, obs["action_mask"], obs["self"])
        sc = self.sc
        while True:
            code = self._step(*args, sc, self.kr, self.ks, self.ss, self.ev, self.cand,
                              self.par)
            if code >= K.PICK:
                break
            if code == K.BAD_INPUT:
                return -1
            self._grow(code, obs)
        return self.after_step(code)

    def _key(self, k: int) -> TaskKey:
        """The task key of kernel key ``k`` (the module docstring of :mod:`.kernel`)."""
        return (TYPE_RETURN, k) if k < self._nb else (self.slot_type, k - self._nb)

    def _replay(self, log) -> None:
        key_of = self._key
        for op, who, key, t, oc in self.ev[:int(self.sc[K.SC_NEV])].tolist():
            if op == 0:
                log.open(int(who), key_of(int(key)), t)
            else:
                log.close(int(who), key_of(int(key)), t, OUTCOMES[int(oc)])
        self.sc[K.SC_NEV] = 0

    def _grow(self, code: int, obs: dict[str, np.ndarray]) -> None:
        n_tasks, n_robots = self.kr.shape[1], self.kr.shape[2]
        inbox = obs["inbox"]
        rows = inbox[inbox[:, I_VALID] != 0]
        if code == K.GROW_TASKS:
            tasks = obs["tasks"]
            ids = [int(v) for v in tasks[tasks[:, T_VALID] > 0.5, T_ID].tolist()]
            ids += [int(v) for v in rows[:, I_TASK].tolist()]
            n_tasks = max(2 * n_tasks, self._nb + max(ids) + 1)
        else:
            n_robots = max(2 * n_robots, max(int(v) for v in rows[:, I_SENDER].tolist()) + 1)
        self._resize(n_tasks, n_robots, self._rows)

    def _resize(self, n_tasks: int, n_robots: int, n_rows: int) -> None:
        self.kr, self.ks = K.grow(self.kr, self.ks, n_tasks, n_robots)
        self.ev = np.zeros((self._n_events(n_tasks, n_robots, n_rows), 5))
        self._rows = n_rows
        self.state_version += 1
        CHANGES.bump()

    # ------------------------------------------------------------------ access
    def active_key(self) -> TaskKey | None:
        k = self.sc[K.SC_AKEY]
        return None if k < 0 else self._key(int(k))

    def export(self, mot: Motivation) -> None:
        """Write this state into ``mot`` (the Python twin continues from it exactly)."""
        sc, kr, ks, ss = self.sc, self.kr, self.ks, self.ss
        key_of = self._key
        n = int(sc[K.SC_NSETS])
        keys = tuple(key_of(int(j)) for j in ss[K.SS_ID, :n].tolist())
        mot.keys = keys
        mot._pos = {k: i for i, k in enumerate(keys)}
        mot._m = ss[K.SS_M, :n].tolist()
        ak = int(sc[K.SC_AKEY])
        mot._akey = key_of(ak) if ak >= 0 else None
        mot._apos = int(sc[K.SC_APOS])
        mot._ma = float(sc[K.SC_MA])
        mot._since = float(sc[K.SC_SINCE])
        mot.first = _pairs(kr[K.KR_FIRST], key_of)
        mot.last = _pairs(kr[K.KR_LAST], key_of)
        recent: dict[TaskKey, dict[int, float]] = {}
        for j in np.flatnonzero(ks[K.KS_REC]).tolist():
            row = kr[K.KR_REC_T, j]
            recent[key_of(j)] = {k: float(row[k])
                                 for k in np.flatnonzero(~np.isnan(row)).tolist()}
        mot._recent = recent
        mot._sweep_at = float(sc[K.SC_SWEEP_AT])
        mot._resets = []
        mot._own_fin = []
        pend = np.flatnonzero(ks[K.KS_PEND_SEQ] >= 0)
        pend = pend[np.argsort(ks[K.KS_PEND_SEQ, pend], kind="stable")]
        mot._pending = {key_of(int(j)): (float(ks[K.KS_PEND_TE, j]),
                                       OUTCOMES[int(ks[K.KS_PEND_OC, j])])
                        for j in pend.tolist()}
        mot._pending_t0 = float(sc[K.SC_PEND_T0])
        jj, kk = np.nonzero(kr[K.KR_TM_SEQ] >= 0)
        order = np.argsort(kr[K.KR_TM_SEQ][jj, kk], kind="stable")
        mot._tm = {(int(k), key_of(int(j))): (float(kr[K.KR_TM_TA, j, k]),
                                            float(kr[K.KR_TM_TS, j, k]))
                   for j, k in zip(jj[order].tolist(), kk[order].tolist(), strict=True)}
        mot._tm_next = float(sc[K.SC_TM_NEXT])
        mot.counts = {name: int(sc[K.SC_COUNTS + i]) for i, name in enumerate(K.COUNT_NAMES)}


def _pairs(a: np.ndarray, key_of) -> dict[tuple[TaskKey, int], float]:
    """``{(task key, teammate): value}`` of the non-NaN entries of ``a[key, teammate]``."""
    jj, kk = np.nonzero(~np.isnan(a))
    return {(key_of(j), k): float(a[j, k])
            for j, k in zip(jj.tolist(), kk.tolist(), strict=True)}
