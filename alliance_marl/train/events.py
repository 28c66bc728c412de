"""Event-driven decisions and set features for end-to-end MARL on a batch of orchards.

:class:`RobotEvents` follows ``B`` orchards of ``R`` robots (the arrays of
:mod:`alliance_marl.envs.vector`, or one env's observations stacked by
:meth:`RobotEvents.stack`) and says, after every env step, which robots decide now.
Everything it reads is the robot's own observation: its ``self`` row, the tasks it
knows, its bases, its action mask, the time and its inbox. It is decentralised: row
``(b, i)`` of every array it computes depends only on robot ``i``'s observations of
env ``b``.

Decisions on events
    A robot holds the target it chose (a task by its id, so it follows the task when
    the slot list shifts; a base by index). It decides again when one of these
    happens:

    - its held target is done or gone (the task left its list, or the target is no
      longer in its mask while it is not loading or unloading);
    - the set of tasks it knows changed (a basket heard, taken or finished);
    - its action mask changed (a load, a delivery, the end-of-work announcement);
    - it holds nothing and ``idle_period`` seconds passed since its last decision;
    - its episode started.

    An event leads to a decision only if the robot is active and its mask allows at
    least two targets: steps with no choice cost the learner no sample. Between
    decisions the held target is sent every step (idle while loading or unloading,
    which the mask then requires).

Features (all float32, unitless)
    ``self`` (``N_SELF_F``): load / capacity, free capacity / capacity, load at or
    above the threshold, end of work heard, loading or unloading, x / W, y / H,
    cos θ, sin θ, holds nothing / a task / a base, time / ``max_time``, teammates
    heard within ``tau`` / (R − 1), known tasks / slots, active.

    ``tasks`` (slots × ``N_TASK_F``), one row per known task, zero rows for unused
    slots: valid, (dx, dy, distance) / field diagonal, amount / capacity, fits in the
    free capacity, age / 60 s (clipped to 5), claimed by a teammate, teammates
    claiming it / (R − 1), claimed by a teammate with priority, is the held target,
    in the mask, lane-route length / field diagonal.

    ``bases`` (bases × ``N_BASE_F``): (dx, dy, distance) / field diagonal, in the
    mask, lane-route length / field diagonal.

    Claims come from the inbox: the env broadcasts an ACTIVATED message for every
    robot with a target every 0.2–0.4 s, and a robot hears its own. Per teammate the
    robot remembers the subject it last declared, the stamp of its first message
    about it and when it was last heard; a claim is live while it was heard within
    ``tau``. A teammate's live claim on a task has *priority* over the robot unless
    the robot holds that task and its own first claim (the echo of its broadcast; its
    decision time before the echo) is older, or as old and the robot's index is lower:
    both robots compare the same two stamps. Route lengths come from the orchard's
    lane map in the public config (:mod:`alliance_marl.policies.field_map`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.envs import obs_layout as L
from alliance_marl.policies.field_map import field_map

__all__ = ["RobotEvents", "N_SELF_F", "N_TASK_F", "N_BASE_F", "team_layout"]

N_SELF_F = 16
N_TASK_F = 13
N_BASE_F = 5

HOLD_NONE, HOLD_TASK, HOLD_BASE = 0, 1, 2


def team_layout(env: Any) -> dict[str, Any]:
    """The sizes and scales :class:`RobotEvents` needs, from an orchard env (single or
    one world of a vector env): robots, slots, bases, targets, field size,
    ``max_time``."""
    u = getattr(env, "unwrapped", env)
    cfg = u.config
    if getattr(cfg, "action_mode", "task") != "task":
        raise ValueError("event-driven decisions need action_mode='task'")
    fs = getattr(cfg, "field_size", None)
    if fs is None:
        raise ValueError("event-driven MARL runs on orchard_v0 (the env has no field_size)")
    a0 = u.possible_agents[0]
    osp = u.observation_space(a0)
    return {"n_robots": len(u.possible_agents), "n_slots": int(osp["tasks"].shape[0]),
            "n_bases": int(osp["bases"].shape[0]),
            "n_targets": int(osp["action_mask"].shape[0]),
            "width": float(fs[0]), "height": float(fs[1]),
            "max_time": float(cfg.max_time), "field": field_map(cfg)}


class RobotEvents:
    """Holds, events and features of ``num_envs`` × ``n_robots`` robots (module
    docstring). ``tau`` [s]: how long a heard claim counts; ``idle_period`` [s]: how
    often a robot holding nothing re-decides without another event."""

    def __init__(self, layout: Mapping[str, Any], num_envs: int, *, tau: float = 2.0,
                 idle_period: float = 5.0) -> None:
        self.layout = dict(layout)
        self.B, self.R = int(num_envs), int(layout["n_robots"])
        self.n_slots, self.n_bases = int(layout["n_slots"]), int(layout["n_bases"])
        self.n_targets = int(layout["n_targets"])
        if self.n_targets != 1 + self.n_slots + self.n_bases:
            raise ValueError(f"n_targets = {self.n_targets}: expected 1 + {self.n_slots} "
                             f"slots + {self.n_bases} bases")
        if not (tau > 0 and idle_period > 0):
            raise ValueError(f"tau = {tau!r}, idle_period = {idle_period!r}: expected > 0")
        self.tau, self.idle_period = float(tau), float(idle_period)
        self.W, self.H = float(layout["width"]), float(layout["height"])
        self.diag = math.hypot(self.W, self.H)
        self.max_time = float(layout["max_time"])
        self.field = layout.get("field")
        B, R = self.B, self.R
        self.hold_kind = np.zeros((B, R), np.int64)
        self.hold_ref = np.full((B, R), -1, np.int64)
        self.last_decision = np.zeros((B, R))
        self.prev_ids = np.full((B, R, self.n_slots), -1.0, np.float32)
        self.prev_mask = np.zeros((B, R, self.n_targets), np.int8)
        self.subj = np.full((B, R, R), -1, np.int64)
        self.subj_first = np.zeros((B, R, R))
        self.subj_last = np.full((B, R, R), -np.inf)
        self.heard_t = np.full((B, R, R), -np.inf)
        self.hold_since = np.zeros((B, R))
        self.my_first = np.full((B, R), np.nan)
        self.fresh = np.ones((B, R), bool)
        self._eye = np.eye(R, dtype=bool)
        self._ar = np.arange(R)

    # ------------------------------------------------------------------ state
    def reset(self, envs: np.ndarray | Sequence[int] | None = None) -> None:
        """Forget everything about the envs ``envs`` (all by default): their robots
        start a new episode and decide on their first observation."""
        idx = slice(None) if envs is None else np.asarray(envs)
        self.hold_kind[idx] = HOLD_NONE
        self.hold_ref[idx] = -1
        self.last_decision[idx] = 0.0
        self.prev_ids[idx] = -1.0
        self.prev_mask[idx] = 0
        self.subj[idx] = -1
        self.subj_first[idx] = 0.0
        self.subj_last[idx] = -np.inf
        self.heard_t[idx] = -np.inf
        self.hold_since[idx] = 0.0
        self.my_first[idx] = np.nan
        self.fresh[idx] = True

    @staticmethod
    def stack(observations: Mapping[str, Mapping[str, np.ndarray]],
              agents: Sequence[str]) -> dict[str, np.ndarray]:
        """One env's ``{agent: obs}`` as vector-env arrays with ``B = 1``."""
        keys = ("self", "tasks", "bases", "inbox", "action_mask")
        out = {k: np.stack([np.asarray(observations[a][k]) for a in agents])[None]
               for k in keys}
        out["time"] = np.asarray(observations[agents[0]]["time"], np.float32).reshape(1, 1)
        return out

    def _held_action(self, obs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """``(B, R)`` action of every hold and whether the hold is still live."""
        tasks, mask = obs["tasks"], obs["action_mask"]
        kind, ref = self.hold_kind, self.hold_ref
        valid = tasks[..., L.T_VALID] > 0.5
        hit = valid & (tasks[..., L.T_ID] == ref[..., None]) & (kind == HOLD_TASK)[..., None]
        has = hit.any(-1)
        act = np.zeros(kind.shape, np.int64)
        act = np.where(has, 1 + hit.argmax(-1), act)
        act = np.where(kind == HOLD_BASE, 1 + self.n_slots + np.maximum(ref, 0), act)
        allowed = np.take_along_axis(mask, act[..., None], -1)[..., 0] > 0
        busy = obs["self"][..., L.S_BUSY_LEFT] > 0
        live = np.where(kind == HOLD_TASK, has & (allowed | busy),
                        np.where(kind == HOLD_BASE, allowed | busy, True))
        return np.where(allowed & live, act, 0), live

    def observe(self, obs: Mapping[str, np.ndarray],
                episode_start: np.ndarray | None = None) -> np.ndarray:
        """Read one step's observations; returns ``(B, R)`` bool: the robots that
        decide now. ``episode_start`` ``(B,)`` resets those envs first."""
        if episode_start is not None and np.any(episode_start):
            self.reset(np.flatnonzero(episode_start))
        t = obs["time"][:, 0].astype(np.float64)
        self._read_inbox(obs["inbox"], t)
        tasks, mask = obs["tasks"], obs["action_mask"]
        ids = np.where(tasks[..., L.T_VALID] > 0.5, tasks[..., L.T_ID], -1.0)
        ids_changed = (ids != self.prev_ids).any(-1)
        mask_changed = (mask != self.prev_mask).any(-1)
        _, live = self._held_action(obs)
        released = ~live
        self.hold_kind[released] = HOLD_NONE
        self.hold_ref[released] = -1
        free = self.hold_kind == HOLD_NONE
        timer = free & (t[:, None] - self.last_decision >= self.idle_period - 1e-9)
        event = self.fresh | released | ids_changed | mask_changed | timer
        active = obs["self"][..., L.S_STATUS] == L.STATUS_ACTIVE
        choice = (mask > 0).sum(-1) >= 2
        self.prev_ids[...] = ids
        self.prev_mask[...] = mask
        self.fresh[...] = False
        deciding = event & active & choice
        self.last_decision[deciding] = np.broadcast_to(t[:, None], deciding.shape)[deciding]
        return deciding

    def _read_inbox(self, inbox: np.ndarray, t: np.ndarray) -> None:
        """Per teammate: the subject it last declared (a task id, or ``-2 - base``),
        the stamp of its first message about it and when it was last heard; per robot,
        the stamp of the echo of its own first claim of its held task."""
        b, i, m = np.nonzero(inbox[..., L.I_VALID] > 0.5)
        if not len(b):
            return
        rows = inbox[b, i, m].astype(np.float64)
        s = rows[:, L.I_SENDER].astype(np.int64)
        ok = (s >= 0) & (s < self.R)
        b, i, s, rows = b[ok], i[ok], s[ok], rows[ok]
        stamp = rows[:, L.I_TIME]
        task = rows[:, L.I_TASK].astype(np.int64)
        kind = rows[:, L.I_KIND].astype(np.int64)
        typ = rows[:, L.I_TYPE].astype(np.int64)
        subject = np.where(typ == L.TYPE_RETURN, -2 - task, task)
        own = s == i
        echo = (own & (kind == L.ACTIVATED) & (typ == L.TYPE_COLLECTION)
                & (self.hold_kind[b, i] == HOLD_TASK) & (self.hold_ref[b, i] == task)
                & np.isnan(self.my_first[b, i]) & (stamp >= self.hold_since[b, i] - 1e-6))
        self.my_first[b[echo], i[echo]] = stamp[echo]
        mate = ~own
        b, i, s, stamp, subject, kind = (b[mate], i[mate], s[mate], stamp[mate],
                                         subject[mate], kind[mate])
        self.heard_t[b, i, s] = np.maximum(self.heard_t[b, i, s], stamp)
        act = kind == L.ACTIVATED
        ab, ai, as_, ast, asub = b[act], i[act], s[act], stamp[act], subject[act]
        new = self.subj[ab, ai, as_] != asub
        self.subj[ab[new], ai[new], as_[new]] = asub[new]
        self.subj_first[ab[new], ai[new], as_[new]] = ast[new]
        self.subj_last[ab, ai, as_] = t[ab]
        fin = (kind == L.FINISHED) & (subject >= 0)
        for bb, ii, sub in zip(b[fin].tolist(), i[fin].tolist(), subject[fin].tolist(),
                                  strict=True):
            gone = self.subj[bb, ii] == sub
            self.subj[bb, ii, gone] = -1
            self.subj_last[bb, ii, gone] = -np.inf

    # ------------------------------------------------------------------ decisions
    def features(self, obs: Mapping[str, np.ndarray], b: np.ndarray, i: np.ndarray
                 ) -> dict[str, np.ndarray]:
        """The actor's inputs of robots ``(b[k], i[k])``: ``self`` (N, N_SELF_F),
        ``tasks`` (N, slots, N_TASK_F), ``bases`` (N, bases, N_BASE_F), ``mask``
        (N, n_targets) bool."""
        me = obs["self"][b, i].astype(np.float64)
        tasks = obs["tasks"][b, i].astype(np.float64)
        bases = obs["bases"][b, i].astype(np.float64)
        mask = obs["action_mask"][b, i] > 0
        t = obs["time"][b, 0].astype(np.float64)
        n = len(b)
        cap = np.maximum(me[:, L.S_CAPACITY], 1.0)
        load = me[:, L.S_LOAD]
        free_cap = cap - load
        R1 = max(self.R - 1, 1)
        heard = (t[:, None] - self.heard_t[b, i]) <= self.tau
        heard[:, :] &= ~self._eye[i]
        valid = tasks[..., L.T_VALID] > 0.5
        kind = self.hold_kind[b, i]
        sf = np.empty((n, N_SELF_F))
        sf[:, 0] = load / cap
        sf[:, 1] = free_cap / cap
        sf[:, 2] = load >= me[:, L.S_THRESHOLD]
        sf[:, 3] = me[:, L.S_WORK_OVER]
        sf[:, 4] = me[:, L.S_BUSY_LEFT] > 0
        sf[:, 5] = me[:, L.S_X] / self.W
        sf[:, 6] = me[:, L.S_Y] / self.H
        sf[:, 7] = np.cos(me[:, L.S_HEADING])
        sf[:, 8] = np.sin(me[:, L.S_HEADING])
        sf[:, 9] = kind == HOLD_NONE
        sf[:, 10] = kind == HOLD_TASK
        sf[:, 11] = kind == HOLD_BASE
        sf[:, 12] = t / self.max_time
        sf[:, 13] = heard.sum(-1) / R1
        sf[:, 14] = valid.sum(-1) / self.n_slots
        sf[:, 15] = me[:, L.S_STATUS] == L.STATUS_ACTIVE
        # live teammate claims per slot: (n, slots, teammates)
        tid = np.where(valid, tasks[..., L.T_ID], -1).astype(np.int64)
        subj = self.subj[b, i]                                   # (n, R)
        live = (t[:, None] - self.subj_last[b, i]) <= self.tau
        live &= ~self._eye[i]
        claim = (subj[:, None, :] == tid[:, :, None]) & live[:, None, :] & valid[..., None]
        held = (kind == HOLD_TASK)[:, None] & (tid == self.hold_ref[b, i][:, None])
        mine = np.where(np.isnan(self.my_first[b, i]), self.hold_since[b, i] + 1e-6,
                        self.my_first[b, i])
        first = self.subj_first[b, i]                            # (n, R)
        older = (first < mine[:, None] - 1e-9) | ((np.abs(first - mine[:, None]) <= 1e-9)
                                                  & (self._ar[None, :] < i[:, None]))
        prior = claim & np.where(held[..., None], older[:, None, :], True)
        fmap = self.field
        here = me[:, [L.S_X, L.S_Y]]
        goal = here[:, None, :] + tasks[..., [L.T_DX, L.T_DY]]
        route = fmap.route_length(here[:, None, :], goal) if fmap is not None else \
            tasks[..., L.T_DIST]
        bgoal = here[:, None, :] + bases[..., [L.B_DX, L.B_DY]]
        broute = fmap.route_length(here[:, None, :], bgoal) if fmap is not None else \
            bases[..., L.B_DIST]
        tf = np.zeros((n, self.n_slots, N_TASK_F))
        tf[..., 0] = valid
        tf[..., 1] = tasks[..., L.T_DX] / self.diag
        tf[..., 2] = tasks[..., L.T_DY] / self.diag
        tf[..., 3] = tasks[..., L.T_DIST] / self.diag
        tf[..., 4] = tasks[..., L.T_AMOUNT] / cap[:, None]
        tf[..., 5] = tasks[..., L.T_AMOUNT] <= free_cap[:, None]
        tf[..., 6] = np.minimum(tasks[..., L.T_AGE] / 60.0, 5.0)
        tf[..., 7] = claim.any(-1)
        tf[..., 8] = claim.sum(-1) / R1
        tf[..., 9] = prior.any(-1)
        tf[..., 10] = held
        tf[..., 11] = mask[:, 1:1 + self.n_slots]
        tf[..., 12] = route / self.diag
        tf *= valid[..., None]
        bf = np.zeros((n, self.n_bases, N_BASE_F))
        bf[..., 0] = bases[..., L.B_DX] / self.diag
        bf[..., 1] = bases[..., L.B_DY] / self.diag
        bf[..., 2] = bases[..., L.B_DIST] / self.diag
        bf[..., 3] = mask[:, 1 + self.n_slots:]
        bf[..., 4] = broute / self.diag
        return {"self": sf.astype(np.float32), "tasks": tf.astype(np.float32),
                "bases": bf.astype(np.float32), "mask": mask}

    def choose(self, obs: Mapping[str, np.ndarray], b: np.ndarray, i: np.ndarray,
               actions: np.ndarray) -> None:
        """Hold targets ``actions`` (ints) of robots ``(b[k], i[k])``."""
        a = np.asarray(actions, np.int64)
        kind = np.full(a.shape, HOLD_NONE)
        ref = np.full(a.shape, -1, np.int64)
        is_task = (a >= 1) & (a <= self.n_slots)
        k = np.clip(a - 1, 0, self.n_slots - 1)
        rows = obs["tasks"][b, i, k]
        ok = is_task & (rows[:, L.T_VALID] > 0.5)
        kind[ok] = HOLD_TASK
        ref[ok] = rows[ok, L.T_ID].astype(np.int64)
        is_base = a > self.n_slots
        kind[is_base] = HOLD_BASE
        ref[is_base] = a[is_base] - 1 - self.n_slots
        changed = (self.hold_kind[b, i] != kind) | (self.hold_ref[b, i] != ref)
        t = obs["time"][b, 0].astype(np.float64)
        self.hold_since[b[changed], i[changed]] = t[changed]
        self.my_first[b[changed], i[changed]] = np.nan
        self.hold_kind[b, i] = kind
        self.hold_ref[b, i] = ref

    def actions(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """``(B, R)`` the held targets as env actions (idle if masked out)."""
        return self._held_action(obs)[0]

    def decide(self, obs: Mapping[str, np.ndarray], actor: Any,
               episode_start: np.ndarray | None = None, *,
               rng: np.random.Generator | None = None, skip: np.ndarray | None = None,
               by_env: bool = False) -> tuple[np.ndarray, tuple | None]:
        """One step of the team with ``actor`` (``act(features, rng) -> (actions,
        log_probs)``): :meth:`observe`, then the robots that decide get their features,
        choose (masked argmax without ``rng``, a sample with it) and hold the choice.
        ``skip`` ``(B,)``: envs whose robots do not decide. ``by_env``: the features
        and the actor run env by env, on the rows that env's deciders give alone (a
        matrix product's rounding may depend on how many rows it has), so each env
        acts as it does in a batch of one; it takes no ``rng`` (a sample would draw in
        another order). Returns the ``(B, R)`` env actions and ``(b, i, features,
        choices, log_probs)`` of the deciders (``None`` if nobody decided)."""
        if by_env and rng is not None:
            raise ValueError("decide: by_env=True acts by masked argmax; it takes no rng")
        deciding = self.observe(obs, episode_start)
        if skip is not None:
            deciding &= ~np.asarray(skip, bool)[:, None]
        decided = None
        if deciding.any():
            b, i = np.nonzero(deciding)
            if by_env:  # b is sorted, so each env's deciders are one run of rows
                parts = []
                for env in np.unique(b).tolist():
                    k = b == env
                    f = self.features(obs, b[k], i[k])
                    parts.append((f, *actor.act(f, None)))
                fs, acts, logps = zip(*parts, strict=True)
                feats = {key: np.concatenate([f[key] for f in fs]) for key in fs[0]}
                a, logp = np.concatenate(acts), np.concatenate(logps)
            else:
                feats = self.features(obs, b, i)
                a, logp = actor.act(feats, rng)
            self.choose(obs, b, i, a)
            decided = (b, i, feats, a, logp)
        return self.actions(obs), decided
