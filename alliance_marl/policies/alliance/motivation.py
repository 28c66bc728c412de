"""Motivational behaviours of one ALLIANCE robot, over all its behaviour sets at once.

One :class:`Motivation` per robot holds the motivation of every behaviour set the
robot currently has (one per known task, one per base) as one vector, aligned with
:attr:`Motivation.keys`; there is no object per task. Each env step computes,
literally as in :ref:`model §2.1 <model-2-1>` (all rates in motivation/s, times in s, ``dt``
the env step)::

    m_ij(t) = [m_ij(t-1) + impatience_ij(t) * dt] * sensory_feedback_ij(t)
              * activity_suppression_ij(t) * impatience_reset_ij(t) * acquiescence_ij(t)

- ``impatience``: ``min_k delta_slow(k, j, t)`` over teammates k with
  C1 (an ACTIVATED message from k about j arrived in ``(t - tau, t]``) and
  C2 (k's first-ever ACTIVATED message about j arrived less than ``phi(k, j, t)``
  ago); otherwise ``delta_fast(j, t)``.
- ``impatience_reset`` = 0 iff a teammate's first-ever message about j arrived this
  step (the check interval is one env step). At most once per teammate and task per
  mission, because the first-ever time is kept for the whole episode.
- ``acquiescence`` = 0 iff the set has been active longer than ``psi`` and a
  teammate was heard about j within ``tau``, or active longer than ``lam``.
- ``activity_suppression`` = 0 for every other set while one is active (within this
  robot only; other robots are never touched). A set is active from the step its
  motivation reaches ``theta`` until a factor above is 0 (then m = 0).

Message times are **arrival** times (the step the message is in the inbox).
Comparisons of times treat values within ``EPS_T`` as equal, and a motivation
within a relative ``1e-9`` of ``theta`` as reaching it.

**The robot's own messages** (it hears itself) never enter the teammate terms: a
message whose sender is this robot is ignored for C1, C2, the reset and the ψ
test; an own FINISHED message only marks the robot's own attempt as finished.
Only ACTIVATED messages count as "heard about j"; a teammate's FINISHED message
ends its claim at once. Teammates' messages about **return-to-base** tasks do not
affect this robot: each robot has its own return set per base, so another robot
returning to base b is not working on this robot's return task (they are still
logged as teammate attempts).

**After acquiescence** (or any other deactivation) the set's motivation is 0 and
it regrows from 0 by the formula; it is not taken again until it reaches ``theta``
again (e.g. ``theta / delta_fast`` later if nobody is heard on the task, longer if
a teammate's claim still slows it). The other sets start growing on the same step.

Order within a step: the active set (if any) is evaluated first; if it deactivates,
the other sets are updated on the same step without suppression.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import ACTIVATED, TYPE_RETURN
from alliance_marl.policies.alliance.changes import counted
from alliance_marl.policies.alliance.options import AllianceOptions
from alliance_marl.policies.alliance.params import AllianceParams, TaskKey

__all__ = ["AllianceOptions", "Motivation", "EPS_T"]  # AllianceOptions re-exported

EPS_T = 1e-6
"""Tolerance of time comparisons [s]."""
_REL_TOL = 1e-9
_EMPTY: dict = {}
_PENDING_OUTCOMES = ("gone", "infeasible")


class Motivation:
    """Motivational behaviours of robot ``index`` (see the module docstring).

    Per step: :meth:`hear` each inbox message, :meth:`set_sets` with the current
    behaviour sets (keys in target order), then :meth:`step`.
    """

    def __init__(self, index: int, params: AllianceParams | None = None, dt: float = 0.1,
                 options: AllianceOptions | None = None,
                 rng: np.random.Generator | None = None, trace: bool = False) -> None:
        if not dt > 0:
            raise ValueError(f"Motivation: dt = {dt!r}: expected an env step > 0 [s]")
        self.index = int(index)
        self.params = params if params is not None else AllianceParams()
        self.dt = float(dt)
        self.options = options if options is not None else AllianceOptions()
        self._trace_on = trace
        self.reset(rng if rng is not None else np.random.default_rng())

    params = counted("_params", "The parameter provider (:class:`AllianceParams`, with "
                     "the attempt log); settable.")
    options = counted("_options", "The ambiguity options (:class:`AllianceOptions`); "
                      "settable.")

    # ------------------------------------------------------------------ state
    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Start a new mission: motivations 0, no message history (the parameter
        provider and its attempt log are kept; clear the log yourself if needed)."""
        if rng is not None:
            self.rng = rng
        self.keys: tuple[TaskKey, ...] = ()
        self._pos: dict[TaskKey, int] = {}
        self._m: list[float] = []
        self._akey: TaskKey | None = None
        self._apos = -1
        self._ma = 0.0
        self._since = 0.0
        self.first: dict[tuple[TaskKey, int], float] = {}
        """(task key, teammate) -> arrival time of its first-ever ACTIVATED message [s]."""
        self.last: dict[tuple[TaskKey, int], float] = {}
        """(task key, teammate) -> arrival time of its latest ACTIVATED message [s]."""
        self._recent: dict[TaskKey, dict[int, float]] = {}  # key -> {k: last arrival}
        self._sweep_at = 0.0
        self._resets: list[TaskKey] = []
        self._own_fin: list[tuple[TaskKey, float]] = []
        self._pending: dict[TaskKey, tuple[float, str]] = {}
        self._pending_t0 = math.inf  # a lower bound of the pending attempts' end times
        self._tm: dict[tuple[int, TaskKey], tuple[float, float]] = {}
        self._tm_next = 0.0
        j = self._options.rate_jitter
        self.jitter = 1.0 + float(self.rng.uniform(-j, j)) if j > 0 else 1.0
        """This robot's ``delta_fast`` factor (1 unless ``rate_jitter`` > 0)."""
        self.counts = {"activations": 0, "resets": 0, "finished": 0, "acquiesced": 0,
                       "gave_up": 0, "reset": 0, "infeasible": 0, "gone": 0}
        """Event counters: ``resets`` = impatience resets applied to a known set;
        the others count activations and deactivations by outcome."""
        self.trace: list[dict[str, Any]] | None = [] if self._trace_on else None
        """Per-step records when ``trace=True`` (see :meth:`step`)."""

    @property
    def active_key(self) -> TaskKey | None:
        """Key of the active behaviour set, or None."""
        return self._akey

    @property
    def active_pos(self) -> int:
        """Position of the active set in :attr:`keys` (-1: none or not listed)."""
        return self._apos

    @property
    def active_since(self) -> float | None:
        return self._since if self._akey is not None else None

    def motivation(self, key: TaskKey) -> float:
        """Current motivation of ``key`` (0 for unknown sets)."""
        if key == self._akey:
            return self._ma
        i = self._pos.get(key)
        return 0.0 if i is None else self._m[i]

    @property
    def motivations(self) -> np.ndarray:
        """Motivations aligned with :attr:`keys`, shape ``(len(keys),)``."""
        m = np.array(self._m, dtype=float)
        if self._apos >= 0:
            m[self._apos] = self._ma
        return m

    # ------------------------------------------------------------------ inputs
    def hear(self, t: float, sender: int, key: TaskKey, kind: int, t_sent: float) -> None:
        """Record one received message (arrival time ``t``, sender stamp ``t_sent``)."""
        if sender == self.index:
            if kind != ACTIVATED:
                self._own_fin.append((key, t_sent))
            return
        tm_key = (sender, key)
        if kind == ACTIVATED:
            if tm_key not in self._tm:
                self._params.attempts.open(sender, key, t_sent)
            self._tm[tm_key] = (t, t_sent)
            if key[0] == TYPE_RETURN:
                return
            pair = (key, sender)
            if pair not in self.first:
                self.first[pair] = t
                self._resets.append(key)
            self.last[pair] = t
            rec = self._recent.get(key)
            if rec is None:
                self._recent[key] = {sender: t}
            else:
                rec[sender] = t
        else:
            if self._tm.pop(tm_key, None) is not None:
                self._params.attempts.close(sender, key, t_sent, "finished")
            rec = self._recent.get(key)
            if rec is not None:
                rec.pop(sender, None)

    def set_sets(self, keys: tuple[TaskKey, ...]) -> None:
        """The robot's behaviour sets now, in target order. Sets that disappear lose
        their motivation (their sensory feedback is 0); new ones start at 0."""
        if keys == self.keys:
            return
        if self._akey is None:
            old = dict(zip(self.keys, self._m, strict=True))
            self._m = [old.get(k, 0.0) for k in keys]
        else:
            self._m = [0.0] * len(keys)
        self.keys = keys
        self._pos = {k: i for i, k in enumerate(keys)}
        self._apos = self._pos.get(self._akey, -1) if self._akey is not None else -1

    # ------------------------------------------------------------------ step
    def step(self, t: float, sf: list[int], busy: bool = False) -> int:
        """Advance to time ``t`` [s]; ``sf`` = sensory feedback (0/1) per set in
        :attr:`keys`. ``busy``: the robot is loading/unloading its active task, so the
        active set is held (grows, is not reset, does not acquiesce). Returns the
        position of the active set in :attr:`keys`, or -1 (none, or not listed)."""
        p = self._params
        recent = self._recent
        if recent and t >= self._sweep_at:
            self._sweep(t)
        resets = self._resets
        event = None
        skip = -1
        if self._own_fin:
            skip = self._own_finished(t)
            if skip != -1:
                event = "finished"
        if self._pending and t - self._pending_t0 >= max(p.tau, 2 * self.dt) - EPS_T:
            self._resolve_pending(t)
        if self._tm and t >= self._tm_next:
            self._prune_teammates(t)
        key = self._akey
        slow: dict[TaskKey, float] = _EMPTY
        if key is not None:
            rate, heard = self._claim(key, t) if key in recent else (None, False)
            if rate is None:
                fast = p.const_delta_fast
                rate = (fast if fast is not None else p.delta_fast(key, t)) * self.jitter
            a = self._apos
            outcome = None
            if not busy:  # any zero factor ends the set; the label says which
                dur = t - self._since
                if a < 0:
                    outcome = "gone"
                elif not sf[a]:
                    outcome = "infeasible"
                elif heard and dur > (p.psi(key, t) if (psi := p.const_psi) is None
                                      else psi) + EPS_T:
                    outcome = "acquiesced"
                elif dur > (p.lam(key, t) if (lam := p.const_lam) is None else lam) + EPS_T:
                    outcome = "gave_up"
                elif resets and self._options.reset_while_active and key in resets:
                    outcome = "reset"
            if outcome is None:
                self._ma += rate * self.dt
                if self._options.clamp_at_theta and self._ma > p.theta:
                    self._ma = p.theta
                if self.trace is not None:
                    self._record(t, {key: rate}, resets, event)
                resets.clear()
                return a
            self._deactivate(t, outcome)
            skip, event = a, outcome
        if recent:
            pos = self._pos
            slow = {}
            for k in [k for k in recent if k in pos]:
                r, _ = self._claim(k, t)
                if r is not None:
                    slow[k] = r
        return self._step_idle(t, sf, slow, resets, skip, event)

    def _step_idle(self, t: float, sf: list[int], slow: dict, resets: list, skip: int,
                   event: str | None) -> int:
        p = self._params
        m = self._m
        n = len(m)
        if n == 0:
            if self.trace is not None:
                self._record(t, {}, resets, event)
            resets.clear()
            return -1
        dt = self.dt
        fast = p.const_delta_fast
        if fast is not None:
            inc: Any = fast * self.jitter * dt
            # a list comprehension beats numpy here even for hundreds of sets (the
            # conversions from and to lists cost more than the arithmetic)
            new = [(v + inc) * s for v, s in zip(m, sf, strict=True)]
        else:
            jit = self.jitter  # same operation order as the constant case
            inc = [p.delta_fast(k, t) * jit * dt for k in self.keys]
            new = [(v + i) * s for v, i, s in zip(m, inc, sf, strict=True)]
        pos = self._pos
        for key, r in slow.items():
            i = pos.get(key)
            if i is not None:
                new[i] = (m[i] + r * dt) * sf[i]
        for key in resets:
            i = pos.get(key)
            if i is not None:
                new[i] = 0.0
                self.counts["resets"] += 1
        if skip >= 0:
            new[skip] = 0.0
        if self.trace is not None:
            rates = {k: slow[k] if k in slow else (inc[i] if isinstance(inc, list) else inc) / dt
                     for i, k in enumerate(self.keys)}
        mx = max(new)
        theta = p.theta
        if mx >= theta * (1.0 - _REL_TOL):
            lo = mx - theta * _REL_TOL
            cands = [i for i, v in enumerate(new) if v >= lo]
            if len(cands) == 1 or self._options.tie_break == "lowest_id":
                i = cands[0]
            else:
                i = cands[int(self.rng.integers(len(cands)))]
            v = new[i]
            if self._options.clamp_at_theta and v > theta:
                v = theta
            self._activate(i, v, t)
            event = "activated"
            self._m = [0.0] * n
        else:
            self._m = new
        if self.trace is not None:
            self._record(t, rates, resets, event)
        resets.clear()
        return self._apos

    # ------------------------------------------------------------------ helpers
    def _claim(self, key: TaskKey, t: float) -> tuple[float | None, bool]:
        """Teammate claims on ``key``: ``(min delta_slow over teammates with C1 and C2
        or None, whether any teammate was heard within tau (C1))``."""
        p = self._params
        rec = self._recent[key]
        tau = p.tau - EPS_T
        phi_c, slow_c = p.const_phi, p.const_delta_slow
        best = None
        heard = False
        dead = None
        for k, tl in rec.items():
            if t - tl >= tau:
                if dead is None:
                    dead = []
                dead.append(k)
                continue
            heard = True
            phi = phi_c if phi_c is not None else p.phi(k, key, t)
            if t - self.first[(key, k)] < phi - EPS_T:
                r = slow_c if slow_c is not None else p.delta_slow(k, key, t)
                if best is None or r < best:
                    best = r
        if dead:
            for k in dead:
                del rec[k]
        if not rec:
            del self._recent[key]
        return best, heard

    def _sweep(self, t: float) -> None:
        """Drop claims older than tau on tasks not looked at (every tau / 2)."""
        tau = self._params.tau - EPS_T
        self._sweep_at = t + 0.5 * self._params.tau
        for key in list(self._recent):
            rec = self._recent[key]
            for k in [k for k, tl in rec.items() if t - tl >= tau]:
                del rec[k]
            if not rec:
                del self._recent[key]

    def _activate(self, i: int, v: float, t: float) -> None:
        key = self.keys[i]
        log = self._params.attempts
        if key in self._pending:
            te, oc = self._pending.pop(key)
            log.close(self.index, key, te, oc)
        log.open(self.index, key, t)
        self._akey, self._apos, self._ma, self._since = key, i, v, t
        self.counts["activations"] += 1

    def _deactivate(self, t: float, outcome: str, t_end: float | None = None) -> None:
        key = self._akey
        assert key is not None
        if outcome in _PENDING_OUTCOMES:  # may still turn out finished (own FINISHED)
            self._pending[key] = (t, outcome)
            self._pending_t0 = min(self._pending_t0, t)
        else:
            self._params.attempts.close(self.index, key, t if t_end is None else t_end, outcome)
            self.counts[outcome] += 1
        self._akey, self._apos, self._ma = None, -1, 0.0
        self._m = [0.0] * len(self.keys)

    def _own_finished(self, t: float) -> int:
        """Own FINISHED messages: finish the active set or a pending attempt."""
        skip = -1
        log = self._params.attempts
        for key, ts in self._own_fin:
            if key == self._akey:
                skip = self._apos
                self._deactivate(t, "finished", t_end=ts)
            elif key in self._pending:
                self._pending.pop(key)
                log.close(self.index, key, ts, "finished")
                self.counts["finished"] += 1
        self._own_fin.clear()
        return skip

    def _resolve_pending(self, t: float) -> None:
        grace = max(self._params.tau, 2 * self.dt)
        done = [k for k, (te, _) in self._pending.items() if t - te >= grace - EPS_T]
        for key in done:
            te, oc = self._pending.pop(key)
            self._params.attempts.close(self.index, key, te, oc)
            self.counts[oc] += 1
        self._pending_t0 = min((te for te, _ in self._pending.values()), default=math.inf)

    def _prune_teammates(self, t: float) -> None:
        tau = self._params.tau
        self._tm_next = t + 0.5 * tau
        gone = [tk for tk, (ta, _) in self._tm.items() if t - ta >= tau - EPS_T]
        for tk in gone:
            _, ts = self._tm.pop(tk)
            self._params.attempts.close(tk[0], tk[1], ts, "silent")

    def _record(self, t: float, rates: dict, resets: list, event: str | None) -> None:
        assert self.trace is not None
        m = dict(zip(self.keys, self._m, strict=True))
        if self._akey is not None:
            m[self._akey] = self._ma
        self.trace.append({"t": t, "active": self._akey, "m": m, "rate": rates,
                           "resets": list(resets), "event": event})
