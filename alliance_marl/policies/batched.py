"""Team policies over a vector env: one team policy per env of the batch.

``BatchedTeamPolicy.from_vector_env("alliance", venv)`` builds the registered policy
once per env (each from that env's public surface, as :func:`make_policy` does) and
turns the batch's ``(B, R, ...)`` observation arrays into actions ``(B, R)``::

    from alliance_marl.envs import orchard_v0
    from alliance_marl.policies.batched import BatchedTeamPolicy

    venv = orchard_v0.vector_env(64, "default")
    pol = BatchedTeamPolicy.from_vector_env("alliance", venv)
    pol.reset(seed=0)
    obs, _ = venv.reset(seed=0)
    for _ in range(1000):
        actions = pol.act(obs, venv.episode_start, venv.awaiting_reset)
        obs, rewards, terminated, truncated, infos = venv.step(actions)

Each robot's controller still sees only its own row of the arrays (its own
observation), so a decentralised policy stays decentralised. When env ``b`` starts a
new episode (``episode_start[b]``) its policy is reset without a seed, continuing its
own random streams, and while env ``b`` waits for its autoreset (``awaiting_reset[b]``:
its next action is ignored) its policy is not asked at all. So env ``b`` plays exactly
the episodes of the single env and the single policy seeded with ``seed + b`` (tested
for ALLIANCE, ``alliance-eta`` and ``greedy`` on both envs).

For ALLIANCE itself (the envs whose policy is an :class:`AlliancePolicy` in task mode;
the others of a mixed batch act env by env) the batch steps every compiled controller
of those envs in one kernel call (``kernel.batch_step_py``), each on its own row of the
arrays; a controller that runs
its Python code (a callable parameter, a trace, an attempt-log listener, an input the
kernel hands back) steps on its own, so the decisions and attempt logs are those of
the per-env policies (tested with mixed teams and a parameter changed mid-episode).
Whether a controller's kernel can run is checked robot by robot only after something
that decides it changed (:mod:`alliance_marl.policies.alliance.changes`: parameters,
options, ``hold_on_idle_mask``, attempt-log listeners, a reset or a hand-over to the
Python code), and the kernel keeps each robot's last target itself, so a step in
which nothing changed costs the kernel call and a few array operations, not a Python
call per robot (tested: each kind of change, made mid-episode, reaches the next step).

Policies that define ``batch_key()`` and ``batched(policies)`` act as one group per
key: the MAPPO / IPPO set policies of one checkpoint
(:class:`~alliance_marl.train.policies.SetPolicyBatch`) track their robots' events in
one array over the group's rows and call the actor env by env on that env's deciding
robots, so each env plays its per-env episode (tested with two checkpoints and a
baseline in one batch).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.registry import make_policy

__all__ = ["BatchedTeamPolicy"]

_NOT_STEPPED, _DONE = -100, -101  # _act_alliance's codes besides the kernel's


class BatchedTeamPolicy:
    """``policies[b]`` acts for env ``b`` of a
    :class:`~alliance_marl.envs.vector.MultiAgentVectorEnv`."""

    def __init__(self, policies: Sequence[TeamPolicy], possible_agents: Sequence[str],
                 velocity: bool = False) -> None:
        if not policies:
            raise ValueError("policies: expected at least one team policy")
        self.policies = list(policies)
        self.possible_agents = list(possible_agents)
        self.velocity = velocity
        self._fresh = np.ones(len(self.policies), dtype=bool)
        self._ctrls: list | None = None  # per robot, robot-major: its ALLIANCE controller
        self._ally: np.ndarray | None = None  # ... whether env b's policy is ALLIANCE
        self._states = None  # their kernel states (a numba typed List), and who holds each
        self._held: list | None = None
        self._ready: np.ndarray | None = None  # the controllers ready for the kernel ...
        self._ready_at: tuple | None = None  # ... at this (change count, inbox rows, skip)
        self._groups: list | None = None  # policies that act as one (_batches)

    @classmethod
    def from_vector_env(cls, name: str, venv: Any, **kw: Any) -> BatchedTeamPolicy:
        """The registered policy ``name`` (with options ``kw``) for every env."""
        return cls([make_policy(name, e, **kw) for e in venv.envs], venv.possible_agents,
                   velocity=venv.velocity)

    @property
    def num_envs(self) -> int:
        return len(self.policies)

    def reset(self, seed: int | Sequence[int] | None = None) -> None:
        """Reset every policy: ``seed`` an int gives policy ``b`` the seed ``seed + b``
        (as the vector env seeds env ``b``), a sequence one seed each."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + b for b in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed = {seed!r}: expected None, an int, or {n} seeds")
        for p, s in zip(self.policies, seeds, strict=True):
            p.reset(seed=s)
        self._fresh[:] = True

    def act(self, obs: Mapping[str, np.ndarray], episode_start: np.ndarray | None = None,
            skip: np.ndarray | None = None) -> Any:
        """Actions for the batch: ``(B, R)`` ints, or in velocity mode
        ``{"target": (B, R), "twist": (B, R, 2)}``. ``episode_start`` (the vector
        env's attribute of that name) resets the policy of every env that starts a
        new episode, except right after :meth:`reset`. ``skip[b]`` (pass the vector
        env's ``awaiting_reset``) leaves policy ``b`` out: its env ignores this action,
        and its actions are 0."""
        B, R = self.num_envs, len(self.possible_agents)
        flags = []
        for name, v in (("episode_start", episode_start), ("skip", skip)):
            f = np.zeros(B, dtype=bool) if v is None else np.asarray(v, dtype=bool)
            if f.shape != (B,):
                raise ValueError(f"{name} has shape {f.shape}: expected ({B},)")
            flags.append(f)
        start, skipped = flags
        for b in np.flatnonzero(start & ~self._fresh):
            self.policies[b].reset()
        begins = start | self._fresh
        self._fresh[:] = False
        keys = [k for k in obs if k != "time"]
        target = np.zeros((B, R), dtype=np.int64)
        ally = self._alliance_envs()
        if ally.any():
            self._act_alliance(obs, keys, skipped | ~ally, target)
            if ally.all():
                return target
        together = ally.copy()
        for envs, group in self._batches():
            sel = np.asarray(envs)
            got = group.act({k: v[sel] for k, v in obs.items()}, begins[sel], skipped[sel])
            target[sel] = np.where(skipped[sel][:, None], 0, got)
            together[sel] = True
        if together.all():
            return target
        twist = np.zeros((B, R, 2), dtype=np.float32) if self.velocity else None
        for b, pol in enumerate(self.policies):
            if skipped[b] or together[b]:
                continue
            t = obs["time"][b]
            rows = {a: {**{k: obs[k][b, i] for k in keys}, "time": t}
                    for i, a in enumerate(self.possible_agents)}
            acts = pol.act(rows)
            for i, a in enumerate(self.possible_agents):
                if a not in acts:
                    continue
                v = acts[a]
                if twist is not None:
                    target[b, i] = int(v["target"])
                    twist[b, i] = v["twist"]
                else:
                    target[b, i] = int(v)
        return target if twist is None else {"target": target, "twist": twist}

    def _batches(self) -> list[tuple[list[int], Any]]:
        """``(envs, group)`` per set of policies that act as one (task mode): those
        with a ``batch_key()`` (equal keys group) and a ``batched(policies)`` that
        makes the group, ``group.act(obs, episode_start, skip) -> (n, R)`` on the
        rows of its envs (the MAPPO / IPPO set policies, ``SetPolicy``)."""
        if self._groups is None:
            found: dict[Any, list[int]] = {}
            for b, p in enumerate(self.policies):
                key = getattr(p, "batch_key", None)
                if not self.velocity and key is not None and hasattr(p, "batched"):
                    found.setdefault(key(), []).append(b)
            self._groups = [(envs, type(self.policies[envs[0]]).batched(
                [self.policies[b] for b in envs])) for envs in found.values()]
        return self._groups

    # ------------------------------------------------------------------ ALLIANCE
    def _alliance_envs(self) -> np.ndarray:
        """``(B,)``: whether env ``b``'s policy is a task-mode :class:`AlliancePolicy`
        whose ``act`` is its controllers' (:meth:`_act_alliance` steps those)."""
        if self._ally is None:
            from alliance_marl.policies.alliance.policy import AlliancePolicy

            R = len(self.possible_agents)
            self._ally = np.array([
                not self.velocity and isinstance(p, AlliancePolicy)
                and type(p).act is AlliancePolicy.act
                and list(p.controllers) == self.possible_agents for p in self.policies],
                dtype=bool)
            self._ctrls = [c for p, ok in zip(self.policies, self._ally.tolist(), strict=True)
                           for c in (p.controllers.values() if ok else [None] * R)]
        return self._ally

    def _act_alliance(self, obs, keys, skipped, target) -> None:
        """Every controller's step of the envs not ``skipped`` (all ALLIANCE), the
        compiled ones in one kernel call (``kernel.batch_step_py``); each still reads
        only its own row. The others (Python controllers, inputs the kernel hands back)
        step on their own, in the same robot order, so attempt logs get the same
        operations in the same order."""
        from alliance_marl.policies.alliance import kernel as K

        B, R = target.shape
        ctrls = self._ctrls
        which = self._which_ready(skipped, obs["inbox"].shape[2])
        flat = {k: obs[k].reshape(B * R, *obs[k].shape[2:]) for k in keys}
        codes = np.full(len(ctrls), _NOT_STEPPED, dtype=np.int64)
        codes[np.repeat(skipped, R)] = _DONE  # its env ignores this action
        if len(which):
            got = np.zeros(len(which), dtype=np.int64)
            n_ev = np.zeros(len(which), dtype=np.int64)
            K.compiled_batch()(self._states, which, np.repeat(obs["time"], R, axis=0),
                               flat["tasks"], flat["inbox"], flat["action_mask"],
                               flat["self"], got, n_ev)
            codes[which] = got
            plain = (got >= 0) & (n_ev == 0)  # a target and nothing to replay
            done = which[plain]
            target.reshape(-1)[done] = got[plain]  # the kernel keeps it too (SC_TARGET)
            codes[done] = _DONE
        for q in np.flatnonzero(codes != _DONE).tolist():
            b, i = divmod(q, R)
            c, code = ctrls[q], int(codes[q])
            if code >= K.PICK:  # a tie-break to draw, or operations to replay
                target[b, i] = c.took(c.compiled_state.after_step(code))
            else:  # not compiled, or the kernel changed nothing (grow, hand over)
                row = {**{k: flat[k][q] for k in keys}, "time": obs["time"][b]}
                target[b, i] = int(c.act(row))

    def _which_ready(self, skipped: np.ndarray, n_rows: int) -> np.ndarray:
        """The controllers of the envs not ``skipped`` whose next step can run in the
        kernel (:meth:`CompiledMotivation.ready`), their states in ``self._states``.
        Checked robot by robot only when something that decides it may have changed
        (:data:`~alliance_marl.policies.alliance.changes.CHANGES` moved, or the inbox
        rows or the skipped envs differ from the last check)."""
        from alliance_marl.policies.alliance.changes import CHANGES

        at = (CHANGES.value, n_rows, skipped.tobytes())
        if at == self._ready_at:
            return self._ready
        from alliance_marl.envs.core.typed_lists import set_item, typed_list
        from alliance_marl.policies.alliance import kernel as K

        ctrls, R = self._ctrls, len(self.possible_agents)
        if self._states is None:
            blank = (*K.new_state(1, 1, 1, 1), np.zeros(K.N_PAR))
            self._states = typed_list([blank] * len(ctrls))
            self._held = [None] * len(ctrls)
        states, held = self._states, self._held
        skip = skipped.tolist()
        ready = []
        for q, c in enumerate(ctrls):
            if skip[q // R]:
                continue
            f = c.compiled_state
            if f is None or not f.ready(n_rows):
                continue
            h = held[q]
            if h is None or h[0] is not f or h[1] != f.state_version:
                set_item(states, q, f.state())
                held[q] = (f, f.state_version)
            ready.append(q)
        self._ready = np.array(ready, dtype=np.int64)
        self._ready_at = (CHANGES.value, n_rows, skipped.tobytes())  # after any resize
        return self._ready

    def record(self) -> dict[str, Any]:
        return {"policy": "BatchedTeamPolicy", "num_envs": self.num_envs,
                "each": self.policies[0].record()}
