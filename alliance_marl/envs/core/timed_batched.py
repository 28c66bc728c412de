"""The timed-task vector env's fast path: every world of a batch advanced by one compiled
call per step (:class:`TimedFastPath`; used by :mod:`alliance_marl.envs.vector`).

A world in scope (:func:`out_of_scope`: compiled kernels and ``invalid_action="ignore"``;
any radio channel, task expiry and faults) runs :func:`batch_step_py`, which does, for
every world, what ``TimedTasksEnv._advance`` does, with the same kernels:

- the action parse and mask check (:func:`parse_py`);
- the world step, :func:`kernels.timed_advance_py`;
- the observation, :func:`kernels.timed_observe_into_py`, written straight into the
  batch arrays (and into the mask and slot table the next parse reads);
- the rewards (:func:`rewards_py`), termination and truncation.

Before the call, a world whose segment buffer could overflow this step gets a larger
one (as :meth:`TimedWorld.step` grows it). A world with a fault or team change due
this step (``Faults.next_t``, ``Faults.next_after``: the faults fire in Python) or
whose clock passes the precomputed times is left untouched and stepped by the env's
own Python code (:meth:`TimedFastPath.python_step`, which runs the same kernels after
the faults; the world's entry is rebuilt when its team size changed). The world's own
``_wi`` / ``_wf`` rows (``TimedWorld``'s scalars are properties over them) become views
of its batch rows, so it is current after every step, and ``segments`` reads the new
segment rows when asked. ``step_events``,
``step_completers`` and ``inbox_rcv`` / ``inbox_msgs`` are the last Python step's.

Every float operation is the single env's, in the same order, so env ``b`` of a batch
gives the same observations, rewards, flags and ``metrics()`` as the single env run
alone with the same seed and actions (``tests/envs/test_vector.py``).

The single env runs its episodes in scope as a batch of one
(:meth:`TimedFastPath.step_one`; ``TimedTasksEnv.fast_path``), checking masked-out
actions in Python first, so any ``invalid_action`` mode is in its scope
(``out_of_scope(env, solo=True)``); ``tests/envs/test_single_fast.py`` and
``tests/envs/test_kernels.py`` compare it with the world's step called from Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from alliance_marl.envs.core import batched, kernels
from alliance_marl.envs.core.batched import clone_function
from alliance_marl.envs.core.kernels import (
    A_ACTIVE,
    A_FIRST_HEARD,
    A_K0,
    A_KNOWN,
    A_SPEED,
    A_STATUS,
    A_TARGET,
    A_WORK_UNITS,
    T_B1_START,
    T_DT,
    T_FIRST,
    T_GAPS,
    T_PERIOD,
    T_THESIS,
    WF_COMPLETED,
    WF_NEXT_FAULT,
    WF_T,
    WF_WAIT,
    WI_DROPPED,
    WI_ERROR,
    WI_FAULT_AFTER,
    WI_INVALID,
    WI_K,
    WI_NCOMP,
    WI_NCOMPLETERS,
    WI_NPUB,
    WI_NSEG,
    WI_PYTHON,
)
from alliance_marl.envs.core.rows import bind_rows
from alliance_marl.envs.core.typed_lists import set_item, typed_list

# a world's entry in the compiled step: a plain tuple, fields at these positions
(E_WI, E_WF, E_ARGS, E_SEG, E_COMPLETERS, E_RADIO, E_TAIL, E_N_DEPLOYED, E_MASK, E_IDS,
 E_WEIGHTS, E_SHARED, E_N_TASKS, E_MAX_TIME) = range(14)
_EPS = 1e-9
_advance = kernels.timed_advance_py
_observe_into = kernels.timed_observe_into_py


def parse_py(acts, mask, ids, active, tid, bad):
    """``TimedTasksEnv._advance``'s parse: each robot's task id (-1 idle); an action
    outside the mask is idle and ``bad``. Returns the masked-out choices of robots able
    to act (``invalid_actions``)."""
    n_invalid = 0
    for i in range(acts.shape[0]):
        a = acts[i]
        tid[i] = -1
        if a:
            if mask[i, a]:
                tid[i] = ids[i, a]
            else:
                bad[i] = True
                if active[i]:
                    n_invalid += 1
    return n_invalid


def rewards_py(wi, wf, completers, weights, shared, out):
    """``TimedTasksEnv._advance``'s rewards from the step's terms, sums in the same
    order."""
    n = out.shape[0]
    done, wait = wf[WF_COMPLETED], wf[WF_WAIT]
    if shared:
        team = done * weights[0] + wait * weights[1]
        for r in range(n):
            out[r] = team
        return
    each = wait * weights[1] / n
    for r in range(n):
        out[r] = each
    for q in range(wi[WI_NCOMPLETERS] if done else 0):
        c = completers[q]
        out[c] = out[c] + weights[0]


def world_step_py(worlds, rngs, b, acts, times, o_self, o_tasks, o_inbox, o_mask, rewards,
                  invalid):
    """World ``b``'s step; returns ``(terminated, truncated, time, error)``, or leaves the world
    untouched (``wi[WI_PYTHON]`` = 1) when the Python step has to run it: a fault or team
    change is due (``Faults.next_t`` / ``next_after``, kept in the rows by
    ``TimedWorld.step``), or the clock passes the precomputed times. The world's
    tuple is read here, once: numba counts a reference for every array a function
    receives, and passing the tuple would count all of them once more."""
    w = worlds[b]
    wi, wf, args, tail = w[E_WI], w[E_WF], w[E_ARGS], w[E_TAIL]
    target = args[A_TARGET]
    n = target.shape[0]
    k = wi[WI_K] + 1
    if k >= times.shape[0] or wi[WI_NSEG] + 2 * n > w[E_SEG].shape[0] \
            or not times[k] + _EPS < wf[WF_NEXT_FAULT] or wi[WI_NCOMP] >= wi[WI_FAULT_AFTER]:
        wi[WI_PYTHON] = 1
        return False, False, wf[WF_T], False
    wi[WI_PYTHON] = 0
    mask, ids = w[E_MASK], w[E_IDS]
    tid = np.empty(n, dtype=np.int64)
    wi[WI_INVALID] += parse_py(acts[b], mask, ids, args[A_ACTIVE], tid, invalid[b])
    t = times[k]
    wi[WI_K] = k
    wf[WF_T] = t
    rcv, msgs = _advance(tid, wi, wf, args, w[E_SEG], w[E_COMPLETERS], w[E_RADIO], rngs, b,
                         tail, w[E_N_DEPLOYED])
    wi[WI_DROPPED] += _observe_into(
        o_self[b], o_tasks[b], o_inbox[b], mask, ids, args[A_STATUS], args[A_SPEED], target,
        args[A_ACTIVE], args[A_KNOWN], wi[WI_NPUB], args[A_FIRST_HEARD], args[A_WORK_UNITS],
        tail[T_DT], t, k + 1, tail[T_THESIS], args[A_K0], tail[T_FIRST], tail[T_PERIOD],
        tail[T_B1_START], tail[T_GAPS], rcv, msgs)
    om = o_mask[b]
    for r in range(n):
        for q in range(mask.shape[1]):
            om[r, q] = mask[r, q]
    rewards_py(wi, wf, w[E_COMPLETERS], w[E_WEIGHTS], w[E_SHARED], rewards[b])
    done = wi[WI_NCOMP] >= w[E_N_TASKS]
    return done, (not done) and t >= w[E_MAX_TIME] - _EPS, t, wi[WI_ERROR] != 0


def batch_step_py(worlds, rngs, go, acts, times, o_self, o_tasks, o_inbox, o_mask, o_time,
                  rewards, term, trunc, invalid, err):
    """Step every world ``b`` with ``go[b]`` (:func:`world_step_py`); the ``o_*`` are
    the batch observation arrays. A world whose step set an error bit (``WI_ERROR``)
    is named in ``err[0]``."""
    for b in _prange(len(worlds)):
        if go[b]:
            # (prange's index is unsigned; the typed List takes a signed one)
            done, tr, t, bad = world_step_py(worlds, rngs, np.int64(b), acts, times, o_self,
                                             o_tasks, o_inbox, o_mask, rewards, invalid)
            term[b] = done
            trunc[b] = tr
            o_time[b, 0] = t
            if bad:
                err[0] = b


_prange = range
_built: dict[bool, Any] = {}


def batch_step(parallel: bool = False):
    """The compiled :func:`batch_step_py` (``parallel``: worlds over numba's threads),
    compiled or loaded from numba's cache on first call."""
    fn = _built.get(parallel)
    if fn is not None:
        return fn
    import numba

    global _advance, _observe_into, _prange, parse_py, rewards_py, world_step_py
    if not _built:
        _advance = kernels.kernel("timed_advance")
        _observe_into = kernels.kernel("timed_observe_into")
        jit = numba.njit(cache=True, fastmath=False, nogil=True)
        parse_py, rewards_py = jit(parse_py), jit(rewards_py)
        world_step_py = jit(world_step_py)
    _prange = numba.prange
    src = clone_function(batch_step_py, "timed_batch_step_parallel") if parallel else batch_step_py
    fn = numba.njit(cache=True, fastmath=False, nogil=True, parallel=parallel)(src)
    _built[parallel] = fn
    return fn


# ---------------------------------------------------------------- scope
def out_of_scope(env, solo: bool = False) -> str | None:
    """Why the fast path cannot run ``env`` (a ``TimedTasksEnv``) in a batch, or alone
    (``solo``: the single env checks masked-out actions itself, so any
    ``invalid_action`` mode), or None."""
    if getattr(env, "metadata", {}).get("name") != "timed_tasks_v0":
        return "not a timed-task env"
    cfg, wd = env.config, env.world
    return batched.first_failed([
        (wd.compiled, "kernels is 'python'"),
        (solo or cfg.invalid_action == "ignore", "invalid_action is not 'ignore'"),
    ])


def batch_out_of_scope(envs) -> str | None:
    """Why the fast path cannot run the batch ``envs``, or None."""
    return batched.batch_out_of_scope(envs, out_of_scope)


# ---------------------------------------------------------------- the fast path
class TimedFastPath(batched.FastPathBase):
    """The compiled batch step of a timed-task vector env's worlds (module docstring);
    the interface of :class:`alliance_marl.envs.core.batched.FastPath`."""

    def __init__(self, envs, parallel: bool = False) -> None:
        self.envs = envs
        self.parallel = parallel
        B = len(envs)
        self.dt = envs[0].config.dt
        self.times = batched.step_times(self.dt, max(e.config.max_time for e in envs))
        self.wi = np.zeros((B, kernels.N_WI), dtype=np.int64)
        self.wf = np.zeros((B, kernels.N_WF))
        self._entries: list[tuple | None] = [None] * B
        self._seg_rows = np.zeros(B, dtype=np.int64)  # each world's segment buffer rows
        self._list = self._rngs = None  # the entries and the worlds' generators (typed Lists)
        self._go = np.ones(1, dtype=bool)  # step_one's
        self._err = np.full(1, -1, dtype=np.int64)  # a world with an error bit
        self.python_steps = 0
        """Steps run by the env's Python code, since construction."""
        self.compiled_steps = 0

    def rebind(self) -> None:
        """After a copy (pickle, deepcopy): make the worlds' rows views of :attr:`wi` /
        :attr:`wf` again; the values are the worlds'."""
        for b, w in enumerate(self._entries):
            if w is not None:
                bind_rows(self.envs[b].world, "_wi", "_wf", self.wi, self.wf, b)
                self._set_entry(b)
        self._list = None

    def _entry(self, b: int) -> tuple:
        env = self.envs[b]
        wd = env.world
        return (wd._wi, wd._wf, wd._args, wd._seg, wd._completers, wd._radio_args,
                wd._tail, int(wd.n_deployed), env._mask, env._slot_ids,
                np.array([env._w_done, env._w_wait]), bool(env.config.reward.shared),
                int(wd.n_tasks), float(env.config.max_time))

    def _set_entry(self, b: int) -> None:
        w = self._entries[b] = self._entry(b)
        self._seg_rows[b] = len(w[E_SEG])
        if self._list is not None:
            set_item(self._list, b, w)
            set_item(self._rngs, b, self.envs[b].world.rng)

    def attach(self, b: int) -> None:
        """World ``b`` was just reset: its rows join the batch, its arrays the entry."""
        bind_rows(self.envs[b].world, "_wi", "_wf", self.wi, self.wf, b)
        self._set_entry(b)

    def to_python(self, b: int) -> None:
        """Nothing to bring up to date: world ``b``'s scalars are properties over its
        batch rows, and its step reads the arrays the compiled step writes."""

    def from_python(self, b: int) -> None:
        """After a Python step: keep the mask and slot table the compiled step holds as
        the env's, and take in a grown segment buffer and a changed team size."""
        env = self.envs[b]
        w = self._entries[b]
        for pos, attr in ((E_MASK, "_mask"), (E_IDS, "_slot_ids")):
            keep, now = w[pos], getattr(env, attr)
            if now is not keep:
                keep[...] = now
                setattr(env, attr, keep)
        if env.world._seg is not w[E_SEG] or env.world.n_deployed != w[E_N_DEPLOYED]:
            self._set_entry(b)  # a grown segment buffer; a fault changed the team

    def step_one(self, acts: np.ndarray, out: tuple, rewards: np.ndarray, term: np.ndarray,
                 trunc: np.ndarray, invalid: np.ndarray) -> bool:
        """:meth:`step` of a batch of one (the single env's fast path) with less
        bookkeeping; returns whether the step was left to :meth:`python_step`."""
        if self.wi.item(0, WI_NSEG) + 2 * self.envs[0].world.n > self._seg_rows.item(0):
            if self.envs[0].world.segment_room():
                self._set_entry(0)
        self._call(self._go, acts, out, rewards, term, trunc, invalid)
        if self.wi.item(0, WI_PYTHON):
            return True
        self.compiled_steps += 1
        return False

    def _call(self, go, acts, out, rewards, term, trunc, invalid) -> None:
        if self._list is None:
            self._list = typed_list(self._entries)
            self._rngs = typed_list([e.world.rng for e in self.envs])
        err = self._err
        batch_step(self.parallel)(self._list, self._rngs, go, acts, self.times, *out, rewards,
                                  term, trunc, invalid, err)
        if err.item(0) >= 0:
            b = err.item(0)
            raise RuntimeError(f"timed fast path: env {b} broke an invariant "
                               f"(error bits {int(self.wi[b, WI_ERROR])})")

    def step(self, go: np.ndarray, acts: np.ndarray, out: tuple, rewards: np.ndarray,
             term: np.ndarray, trunc: np.ndarray, invalid: np.ndarray) -> np.ndarray:
        """The compiled step of the worlds ``go``; returns the worlds left to
        :meth:`python_step` (untouched)."""
        n = self.envs[0].world.n
        for b in np.flatnonzero(go & (self.wi[:, WI_NSEG] + 2 * n > self._seg_rows)).tolist():
            if self.envs[b].world.segment_room():  # as TimedWorld.step makes it
                self._set_entry(b)
        self._call(go, acts, out, rewards, term, trunc, invalid)
        py = go & (self.wi[:, WI_PYTHON] != 0)
        self.compiled_steps += int(go.sum()) - int(py.sum())
        return np.flatnonzero(py)
