"""The ALLIANCE controller of one robot: its observation in, its action out.

Per step (:meth:`AllianceController.act`):

1. ``t = obs["time"]`` snapped to the env's step grid (``round(t / dt) * dt``; the
   observation is float32).
2. Behaviour sets = the valid task slots (key ``(slot type, T_ID)``, in slot order)
   then one return set per base (key ``(TYPE_RETURN, b)``); target of slot ``k`` is
   ``1 + k``, of base ``b`` ``1 + n_task_slots + b``.
3. Every valid inbox row goes to :meth:`Motivation.hear` (arrival time ``t``; the
   sender's timestamp is snapped to the step grid too).
4. Sensory feedback of each set = ``action_mask`` at its target. Own knowledge on
   top: while the robot is **busy** with its active task, the set is held (it is
   still working on it: grows, is not reset, does not acquiesce). Busy = status
   ACTIVE and phase LOADING or UNLOADING, or (option ``hold_on_idle_mask``, off by
   default) the mask allows only idle while the active set is still listed. Busy
   robots output the same target (and a zero twist); the env ignores it meanwhile.
   An own FINISHED message ends the set at once (own knowledge).
5. With a task parameter function (``task_params``, :mod:`.task_params`): the
   per-set ``delta_fast``, ``phi`` and ``psi`` from this observation's features.
6. :meth:`Motivation.step`; the active set's target is the action (0 = idle).

Task mode returns the target ``int``; velocity mode returns
``{"target": int, "twist": float32 (2,)}`` with the twist from the :class:`Arbiter`
(Bug0 by default) towards the active set's goal: ``(T_DX, T_DY)`` of its slot or
``(B_DX, B_DY)`` of its base, stopping within ``stop_fraction`` of the pickup or
base radius.

The controller reads nothing but the observation dict it is given. Malformed inputs get
one behaviour on both paths: a time that is not finite and >= 0, or a task or sender
id that is not an integer in ``[0, MAX_ID]``, raises :class:`ObservationError` naming
the robot and the field. The Python step checks them as it reads them (task ids when
the slot list changes, inbox rows as they are heard); the compiled step's own input
check (:mod:`.kernel`) refuses the same values, and the observation then goes to the
Python step, which raises. Neither path sizes an array from an unchecked value.

**Compiled step.** With ``kernels="auto"`` (the default) or ``"numba"``, a task-mode
controller (either env; the orchard's return-to-base sets included) runs steps 1 to 5
as one numba call (:mod:`.kernel`, state in :class:`.compiled.CompiledMotivation`), with the
same decisions, event counts, attempt log and motivation state as the Python code.
It is chosen at :meth:`AllianceController.reset` when no trace is
recorded and no task parameter function is given (those are callables, evaluated per
step from the observation). A step whose parameters are not all constants (a callable
or a per-task override), whose attempt log has a listener, or whose observation the
kernel does not model hands the rest of the episode to the Python code, which
continues from the same state. :attr:`AllianceController.compiled` tells which code runs;
``kernels="python"`` always uses the Python code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import (
    B_DX,
    B_DY,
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
    T_DX,
    T_DY,
    T_ID,
    T_VALID,
    TYPE_COLLECTION,
    TYPE_RETURN,
    TYPE_TIMED,
)
from alliance_marl.policies.alliance import kernel as K
from alliance_marl.policies.alliance.behaviours import (
    Arbiter,
    Behaviour,
    RobotGeometry,
    build_behaviours,
)
from alliance_marl.policies.alliance.changes import CHANGES, counted
from alliance_marl.policies.alliance.compiled import CompiledMotivation
from alliance_marl.policies.alliance.motivation import Motivation
from alliance_marl.policies.alliance.options import AllianceOptions
from alliance_marl.policies.alliance.params import AllianceParams, TaskKey
from alliance_marl.policies.alliance.task_params import TaskParamProvider

__all__ = ["AllianceController", "BUSY_PHASES", "KERNEL_CHOICES", "ObservationError",
           "MAX_ID"]

MAX_ID = K.MAX_ID
"""Largest task or robot id an observation may carry (2**24; the compiled step sizes
its per-task and per-robot arrays by the largest id it has seen)."""


class ObservationError(ValueError):
    """An observation given to an ALLIANCE controller is malformed."""


def _check_id(index: int, field: str, v: float) -> None:
    if not (0.0 <= v <= MAX_ID and v.is_integer()):
        raise ObservationError(f"robot {index}: observation {field} {v!r}: expected an "
                               f"integer in [0, {MAX_ID}]")


def _bad_time(index: int, field: str, t: float) -> None:
    raise ObservationError(f"robot {index}: observation {field} = {t!r}: expected a "
                           "finite time >= 0 [s]")


def _check_row(index: int, task: float, sender: float, t: float) -> None:
    """One inbox row's ids and time (plain floats; NaN fails every comparison)."""
    _check_id(index, "'inbox' task id", task)
    _check_id(index, "'inbox' sender id", sender)
    if not 0.0 <= t < math.inf:
        _bad_time(index, "'inbox' time", t)


KERNEL_CHOICES = ("auto", "numba", "python")

BUSY_PHASES = frozenset((PHASE_LOADING, PHASE_UNLOADING))
"""Phases in which the robot cannot do anything but its current task."""

assert T_ID == T_VALID + 1 and T_VALID % 2 == 0, "T_VALID, T_ID are read as one column pair"

Action = int | dict[str, Any]


class AllianceController:
    """ALLIANCE for robot ``index`` (its robot index, as in inbox ``I_SENDER``).

    ``n_bases`` = 0 for the timed-task env (slot type ``TYPE_TIMED``), else slot type
    ``TYPE_COLLECTION`` (override with ``slot_type``). ``dt`` [s] is the env step.
    """

    def __init__(self, index: int, *, n_task_slots: int, n_bases: int = 0, dt: float = 0.1,
                 action_mode: str = "task", params: AllianceParams | None = None,
                 options: AllianceOptions | None = None,
                 rng: np.random.Generator | None = None,
                 geometry: RobotGeometry | None = None,
                 behaviours: Sequence[str | Callable[[], Behaviour]] | None = None,
                 trace: bool = False, slot_type: int | None = None,
                 stop_fraction: float = 0.8, kernels: str = "auto",
                 task_params: TaskParamProvider | None = None) -> None:
        if action_mode not in ("task", "velocity"):
            raise ValueError(f"AllianceController: action_mode = {action_mode!r}: expected "
                             "'task' or 'velocity'")
        if n_task_slots < 1 or n_bases < 0:
            raise ValueError(f"AllianceController: n_task_slots = {n_task_slots}, n_bases = "
                             f"{n_bases}: expected >= 1 and >= 0")
        if kernels not in KERNEL_CHOICES:
            raise ValueError(f"AllianceController: kernels = {kernels!r}: expected one of "
                             f"{KERNEL_CHOICES}")
        self.kernels = kernels
        self.index = int(index)
        self.n_task_slots = int(n_task_slots)
        self.n_bases = int(n_bases)
        self.dt = float(dt)
        f = round(1.0 / self.dt)
        self._steps_per_s = f if f >= 1 and abs(f * self.dt - 1.0) < 1e-12 else 0
        self.action_mode = action_mode
        self.options = options if options is not None else AllianceOptions()
        self._hold = self.options.hold_on_idle_mask
        self.slot_type = (slot_type if slot_type is not None
                          else TYPE_COLLECTION if self.n_bases > 0 else TYPE_TIMED)
        self.geometry = geometry if geometry is not None else RobotGeometry()
        self.stop_fraction = float(stop_fraction)
        self._mot = Motivation(self.index, params, self.dt, self.options, rng, trace)
        self.task_params = task_params
        """Per-(robot, task) parameters from the observation (:mod:`.task_params`), or
        None for the parameters as set."""
        if task_params is not None:
            task_params.install(self._mot.params)
        s = self.n_task_slots
        self._base_keys: tuple[TaskKey, ...] = tuple((TYPE_RETURN, b) for b in range(n_bases))
        self._base_targets = [1 + s + b for b in range(n_bases)]
        self.arbiter = (Arbiter(build_behaviours(behaviours), self.geometry, self.dt)
                        if action_mode == "velocity" else None)
        self.reset()

    # ------------------------------------------------------------------ access
    hold_on_idle_mask = counted("_hold", "The ``hold_on_idle_mask`` option of this robot "
                                "(from ``options``; settable).")

    @property
    def motivation(self) -> Motivation:
        """The robot's motivational behaviours. While the compiled step runs
        (:attr:`compiled`), this is brought up to date from the kernel's state on every
        read; drive a :class:`Motivation` by hand only with ``kernels="python"``."""
        if self._fast is not None:
            self._fast.export(self._mot)
        return self._mot

    @property
    def compiled(self) -> bool:
        """Whether this episode's steps run compiled so far (see the module docstring)."""
        return self._fast is not None

    @property
    def params(self) -> AllianceParams:
        return self._mot.params

    @property
    def active_key(self) -> TaskKey | None:
        if self._fast is not None:
            return self._fast.active_key()
        return self._mot.active_key

    @property
    def trace(self) -> list[dict[str, Any]] | None:
        """Per-step motivation records (``trace=True``): ``t``, ``active``, ``m``
        ({key: motivation}), ``rate`` ({key: impatience rate used [1/s]}),
        ``resets`` (keys reset this step), ``event`` (``"activated"``,
        ``"acquiesced"``, ``"gave_up"``, ``"reset"``, ``"infeasible"``, ``"gone"``,
        ``"finished"`` or None)."""
        return self._mot.trace

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """New episode (optionally with a new RNG)."""
        self._mot.reset(rng)
        if self.task_params is not None:
            self.task_params.reset()
        self._tp_active: TaskKey | None = None
        self._fast: CompiledMotivation | None = None
        CHANGES.bump()
        if self.kernels != "python" and self._kernel_eligible():
            self._fast = CompiledMotivation(self._mot, self.n_task_slots, self.dt,
                                            self._steps_per_s, self.slot_type, self,
                                            n_bases=self.n_bases)
        self._sig: bytes | None = None
        self._targets: list[int] = []
        self._slot_of: list[int] = []  # slot index, or -1 - b for base b
        self._compact = True
        self._n_slots_valid = 0
        self._mask_sig: bytes | None = None
        self._sf: list[int] = []
        self._idle_only = False
        self._target = 0
        self._akey_prev: TaskKey | None = None
        if self.arbiter is not None:
            self.arbiter.start()

    # ------------------------------------------------------------------ step
    def act(self, obs: dict[str, np.ndarray]) -> Action:
        """This robot's action for its observation ``obs`` (see the module docstring)."""
        if self._fast is not None:
            target = self._fast.act(obs)
            if target >= 0:
                return self.took(target)
            self._to_python()  # the kernel changed nothing: the Python code takes over
        mot = self._mot
        snap = self._snap
        t = obs["time"].item()
        if not 0.0 <= t < math.inf:
            _bad_time(self.index, "'time'", t)
        t = snap(t)
        tasks = obs["tasks"]
        sig = self._signature(tasks)
        if sig != self._sig:
            self._new_sets(tasks, sig)
            self._mask_sig = None
        inbox = obs["inbox"]
        rows = inbox[:, I_VALID].nonzero()[0]
        n_msg = len(rows)
        if n_msg:
            st = self.slot_type
            # the envs fill the inbox from row 0; slicing a prefix is cheaper than gathering
            msgs = inbox[:n_msg] if rows[-1] == n_msg - 1 else inbox[rows]
            for row in msgs.tolist():
                _check_row(self.index, row[I_TASK], row[I_SENDER], row[I_TIME])
                typ = int(row[I_TYPE])
                key = (TYPE_RETURN if typ == TYPE_RETURN else st, int(row[I_TASK]))
                mot.hear(t, int(row[I_SENDER]), key, int(row[I_KIND]), snap(row[I_TIME]))
        mask = obs["action_mask"]
        msig = mask.tobytes()
        if msig != self._mask_sig:
            self._mask_sig = msig
            mk = mask.tolist()
            if self._compact:
                n = self._n_slots_valid
                sf = mk[1:1 + n] + mk[1 + self.n_task_slots:] if self.n_bases else mk[1:1 + n]
            else:
                sf = [mk[i] for i in self._targets]
            self._sf = sf
            self._idle_only = not any(mk[1:])
        if self.task_params is not None:
            self.task_params.update(obs, mot.keys, self._slot_of, t)
        busy = False
        if mot.active_key is not None:
            sv = obs["self"]
            if int(sv[S_STATUS]) == STATUS_ACTIVE:
                if int(sv[S_PHASE]) in BUSY_PHASES:
                    busy = True
                elif self.hold_on_idle_mask and mot.active_pos >= 0 and self._idle_only:
                    busy = True
        pos = mot.step(t, self._sf, busy)
        akey = mot.active_key
        if self.task_params is not None and akey != self._tp_active:
            self._tp_active = akey
            self.task_params.on_activate(akey)
        if akey is None:
            target = 0
        elif pos >= 0:
            target = self._targets[pos]
        else:  # busy with a task no longer listed: keep declaring it
            target = self._target
        self._target = target
        if self.arbiter is None:
            return target
        return {"target": target, "twist": self._twist(obs, akey, pos, busy)}

    @property
    def compiled_state(self) -> CompiledMotivation | None:
        """The compiled step's state while it runs this episode (:attr:`compiled`)."""
        return self._fast

    def took(self, target: int) -> int:
        """Record the compiled step's ``target``; returns it. (The kernel keeps its own
        copy, which a batch that steps many controllers at once, ``BatchedTeamPolicy``,
        leaves there; :meth:`_to_python` reads it.)"""
        self._target = target
        return target

    # ------------------------------------------------------------------ helpers
    def _snap(self, t: float) -> float:
        """Snap a time [s] to the step grid (``k / f`` is exact when ``dt = 1 / f``)."""
        f = self._steps_per_s
        if f:
            return round(t * f) / f
        return round(t / self.dt) * self.dt

    @staticmethod
    def _signature(tasks: np.ndarray) -> bytes:
        """Bytes of the (T_VALID, T_ID) column pair: changes iff the slot list does."""
        if tasks.flags.c_contiguous and tasks.shape[1] % 2 == 0:
            return tasks.view(np.float64)[:, T_VALID // 2].tobytes()  # both float32 at once
        return tasks[:, T_VALID:T_ID + 1].tobytes()

    def _new_sets(self, tasks: np.ndarray, sig: bytes) -> None:
        valid = tasks[:, T_VALID].tolist()
        ids = tasks[:, T_ID].tolist()
        slots = [k for k, v in enumerate(valid) if v > 0.5]
        for k in slots:
            _check_id(self.index, "'tasks' id", ids[k])
        self._sig = sig
        st = self.slot_type
        keys = tuple((st, int(ids[k])) for k in slots) + self._base_keys
        self._targets = [1 + k for k in slots] + self._base_targets
        self._slot_of = slots + [-1 - b for b in range(self.n_bases)]
        self._n_slots_valid = len(slots)
        self._compact = slots == list(range(len(slots)))
        self._mot.set_sets(keys)

    def _kernel_eligible(self) -> bool:
        """Whether the compiled step can run: task mode, no trace, no task parameter
        function."""
        return self.arbiter is None and not self._mot._trace_on and self.task_params is None

    def _to_python(self) -> None:
        """Hand the episode to the Python code: the kernel's state into the Motivation,
        and the controller's set caches (rebuilt on the next step)."""
        fast = self._fast
        assert fast is not None
        fast.export(self._mot)
        self._target = int(fast.sc[K.SC_TARGET])
        self._fast = None
        CHANGES.bump()
        self._sig = None
        self._mask_sig = None

    def _twist(self, obs: dict[str, np.ndarray], akey: TaskKey | None, pos: int,
               busy: bool) -> np.ndarray:
        arb = self.arbiter
        assert arb is not None
        if akey != self._akey_prev:
            arb.start()  # stops the previous set's behaviours (post_stop), fresh start
            self._akey_prev = akey
        if akey is None or busy or pos < 0:
            return np.zeros(2, dtype=np.float32)
        slot = self._slot_of[pos]
        g = self.geometry
        if slot >= 0:
            row = obs["tasks"][slot]
            dx, dy, radius = float(row[T_DX]), float(row[T_DY]), g.pickup_radius
        else:
            row = obs["bases"][-1 - slot]
            dx, dy, radius = float(row[B_DX]), float(row[B_DY]), g.base_radius
        return arb.step(obs, dx, dy, self.stop_fraction * radius)
