"""End-to-end MARL view of the task-mode envs: flat per-robot features, Discrete
targets, action masks.

:class:`MarlEncoder` turns one robot's observation dict into a flat float32 vector
(clipped to ``[-5, 5]``). It keeps a little memory of the robot's own inbox (which
tasks a teammate claimed within ``tau``), so it must see every step's observation
of its robot, in order; it reads nothing else (decentralised). Layout, in order:

===================  ===========================================================
block                entries
===================  ===========================================================
self (13)            time / max_time, active, busy (loading/unloading), target
                     kind one-hot (none, task, base), load / capacity, load >=
                     threshold, work over, x / W, y / H, cos θ, sin θ (orchard;
                     0 in timed tasks)
proximity (n_rays)   ray distance / ray range (orchard)
bases (3 n_bases)    (dx, dy, dist) / field diagonal (orchard)
mask (n_targets)     the action mask (what the robot may choose now)
tasks (9 n_slots)    per slot: valid, (dx, dy, dist) / diagonal, amount / capacity,
                     age / 60 s, claimed by a teammate within tau, is my current
                     target, own progress / work time (timed tasks)
teammates (1)        teammates heard within tau / (n_robots - 1)
===================  ===========================================================

:class:`MarlEnv` wraps an ``orchard_v0`` or ``timed_tasks_v0`` ParallelEnv (task
mode) for the SB3 adapter: observations ``{"observation": Box, "action_mask":
Box(int8)}``, actions ``Discrete(n_targets)``. Each action is held for
``action_repeat`` env steps (by target identity: a held task follows its task id
when the slot list shifts; a task gone or masked out becomes idle) and the team
rewards of those steps are summed. With ``commit=True`` (default) a robot keeps a
chosen task or base until it is done, gone or masked out: meanwhile the mask given
to the learner allows only that target, so the policy decides only when the robot
is free (idle is re-decided every ``action_repeat`` steps). The team reward is the
wrapped env's (orchard: +1 per task, +0.02 per apple delivered, -0.01 per
basket-second waiting, -0.1 per collision). Unseeded resets draw episode seeds below
:data:`~alliance_marl.train.tuning_env.TRAIN_SEED_LIMIT`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from alliance_marl.envs import obs_layout as L
from alliance_marl.train.tuning_env import EpisodeSeeds

__all__ = ["MarlEncoder", "MarlEnv", "TargetHold", "encoder_layout"]

CLIP = 5.0
N_SELF_F = 13
N_TASK_F = 9


def encoder_layout(env: Any) -> dict[str, int]:
    """Sizes of the encoder blocks for ``env`` (public spaces and config)."""
    a0 = env.possible_agents[0]
    osp = env.observation_space(a0)
    n_rays = int(osp["proximity"].shape[0]) if "proximity" in osp.spaces else 0
    n_bases = int(osp["bases"].shape[0]) if "bases" in osp.spaces else 0
    n_slots = int(osp["tasks"].shape[0])
    n_targets = int(osp["action_mask"].shape[0])
    size = N_SELF_F + n_rays + 3 * n_bases + n_targets + N_TASK_F * n_slots + 1
    return {"n_rays": n_rays, "n_bases": n_bases, "n_slots": n_slots,
            "n_targets": n_targets, "size": size}


class MarlEncoder:
    """Flat features of robot ``index`` (see the module docstring)."""

    def __init__(self, index: int, env: Any) -> None:
        cfg = env.unwrapped.config
        self.index = int(index)
        self.layout = encoder_layout(env)
        self.n_robots = len(env.possible_agents)
        self.max_time = float(cfg.max_time)
        fs = getattr(cfg, "field_size", None)
        self.W, self.H = (float(fs[0]), float(fs[1])) if fs is not None else (1.0, 1.0)
        self.diag = math.hypot(self.W, self.H) if fs is not None else 1.0
        self.ray_range = float(getattr(cfg, "ray_range", 1.0) or 1.0)
        wt = getattr(cfg, "work_time", None)
        self.work_time = float(np.max(np.atleast_1d(wt))) if wt is not None else 1.0
        self.tau = 2.0
        self.size = self.layout["size"]
        self.reset()

    def reset(self) -> None:
        self._claims: dict[int, float] = {}
        self._heard: dict[int, float] = {}

    def encode(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        lay = self.layout
        t = float(obs["time"][0])
        inbox = obs["inbox"]
        valid = inbox[:, L.I_VALID] > 0.5
        if valid.any():
            for row in inbox[valid].tolist():
                sender, kind, typ = int(row[L.I_SENDER]), int(row[L.I_KIND]), int(row[L.I_TYPE])
                if sender == self.index:
                    continue
                self._heard[sender] = t
                if typ == L.TYPE_RETURN:
                    continue
                tid = int(row[L.I_TASK])
                if kind == L.ACTIVATED:
                    self._claims[tid] = t
                else:
                    self._claims.pop(tid, None)
        out = np.zeros(self.size, dtype=np.float32)
        s = obs["self"]
        out[0] = t / self.max_time
        out[1] = float(int(s[L.S_STATUS]) == L.STATUS_ACTIVE)
        out[2] = float(int(s[L.S_PHASE]) in (L.PHASE_LOADING, L.PHASE_UNLOADING))
        kind = int(s[L.S_TARGET_KIND])
        if 0 <= kind <= 2:
            out[3 + kind] = 1.0
        cap = float(s[L.S_CAPACITY])
        if cap > 0:
            out[6] = float(s[L.S_LOAD]) / cap
            out[7] = float(s[L.S_LOAD] >= s[L.S_THRESHOLD])
        out[8] = float(s[L.S_WORK_OVER] > 0.5)
        if lay["n_rays"]:
            out[9] = float(s[L.S_X]) / self.W
            out[10] = float(s[L.S_Y]) / self.H
            out[11] = math.cos(float(s[L.S_HEADING]))
            out[12] = math.sin(float(s[L.S_HEADING]))
        k = N_SELF_F
        if lay["n_rays"]:
            out[k:k + lay["n_rays"]] = obs["proximity"] / self.ray_range
            k += lay["n_rays"]
        if lay["n_bases"]:
            out[k:k + 3 * lay["n_bases"]] = (obs["bases"][:, :3] / self.diag).reshape(-1)
            k += 3 * lay["n_bases"]
        out[k:k + lay["n_targets"]] = obs["action_mask"]
        k += lay["n_targets"]
        tasks = obs["tasks"]
        ns = lay["n_slots"]
        tb = np.zeros((ns, N_TASK_F), dtype=np.float32)
        v = tasks[:, L.T_VALID] > 0.5
        if v.any():
            tb[:, 0] = v
            tb[:, 1:4] = tasks[:, L.T_DX:L.T_DIST + 1] / self.diag
            tb[:, 4] = tasks[:, L.T_AMOUNT] / cap if cap > 0 else 0.0
            tb[:, 5] = tasks[:, L.T_AGE] / 60.0
            live = t - self.tau
            ids = tasks[:, L.T_ID].astype(int).tolist()
            tb[:, 6] = [float(vv and self._claims.get(j, -math.inf) > live)
                        for j, vv in zip(ids, v.tolist(), strict=True)]
            if kind == L.TARGET_TASK:
                tb[:, 7] = v & (tasks[:, L.T_ID] == s[L.S_TARGET_ID])
            tb[:, 8] = tasks[:, L.T_PROGRESS] / self.work_time
            tb[~v] = 0.0
        out[k:k + N_TASK_F * ns] = tb.reshape(-1)
        k += N_TASK_F * ns
        live = t - self.tau
        out[k] = sum(1 for tl in self._heard.values() if tl > live) / max(self.n_robots - 1, 1)
        np.clip(out, -CLIP, CLIP, out=out)
        return out


class TargetHold:
    """Holds one robot's chosen target for several env steps by identity."""

    def __init__(self, n_slots: int) -> None:
        self.n_slots = int(n_slots)
        self.kind = 0  # 0 idle, 1 task id, 2 base index
        self.ref = -1

    def choose(self, action: int, obs: Mapping[str, np.ndarray]) -> None:
        a = int(action)
        if a == 0:
            self.kind, self.ref = 0, -1
        elif a <= self.n_slots:
            row = obs["tasks"][a - 1]
            if row[L.T_VALID] > 0.5:
                self.kind, self.ref = 1, int(row[L.T_ID])
            else:
                self.kind, self.ref = 0, -1
        else:
            self.kind, self.ref = 2, a - 1 - self.n_slots

    def action(self, obs: Mapping[str, np.ndarray]) -> int:
        """The held target as an action for ``obs`` (idle if gone or masked out)."""
        mask = obs["action_mask"]
        if self.kind == 0:
            return 0
        if self.kind == 2:
            a = 1 + self.n_slots + self.ref
        else:
            tasks = obs["tasks"]
            hit = np.flatnonzero((tasks[:, L.T_VALID] > 0.5) & (tasks[:, L.T_ID] == self.ref))
            if not len(hit):
                return 0
            a = 1 + int(hit[0])
        return a if a < len(mask) and mask[a] else 0

    def decision_mask(self, obs: Mapping[str, np.ndarray], commit: bool) -> np.ndarray:
        """The mask the learner sees: with ``commit``, a held task or base that is
        still allowed is the only choice (the robot keeps it until it is done, gone
        or masked out); otherwise the env's action mask."""
        mask = np.asarray(obs["action_mask"], dtype=np.int8)
        if commit and self.kind != 0:
            a = self.action(obs)
            if a:
                forced = np.zeros_like(mask)
                forced[a] = 1
                return forced
        return mask


class MarlEnv(ParallelEnv):
    """Task-mode env for shared-parameter MARL (see the module docstring)."""

    metadata = {"name": "marl_task_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, env_id: str = "orchard_v0", preset: str | None = None,
                 overrides: Mapping[str, Any] | None = None, action_repeat: int = 5,
                 commit: bool = True) -> None:
        from alliance_marl.envs.factory import DEFAULT_PRESETS, make_env
        from alliance_marl.policies.alliance.policy import robot_index

        ov = dict(overrides or {})
        if ov.get("action_mode", "task") != "task":
            raise ValueError("MARL runs in task mode; drop action_mode="
                             f"{ov['action_mode']!r}")
        if not (isinstance(action_repeat, int) and action_repeat >= 1):
            raise ValueError(f"action_repeat = {action_repeat!r}: expected an integer >= 1")
        self.env_id, self.preset, self.overrides = env_id, preset or DEFAULT_PRESETS[env_id], ov
        self.env = make_env(env_id, self.preset, ov)
        self.action_repeat = action_repeat
        self.commit = bool(commit)
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        self.encoders = {a: MarlEncoder(robot_index(a, i), self.env)
                         for i, a in enumerate(self.possible_agents)}
        lay = encoder_layout(self.env)
        self.layout = lay
        self.holds = {a: TargetHold(lay["n_slots"]) for a in self.possible_agents}
        box = spaces.Box(-CLIP, CLIP, (lay["size"],), dtype=np.float32)
        self._obs_space = spaces.Dict({
            "observation": box,
            "action_mask": spaces.Box(0, 1, (lay["n_targets"],), dtype=np.int8)})
        self._act_space = spaces.Discrete(lay["n_targets"])
        self.render_mode = None
        self.total_env_steps = 0
        self._seeds = EpisodeSeeds()
        self._raw: dict | None = None

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    def _encode(self, obs: dict) -> dict:
        return {a: {"observation": self.encoders[a].encode(obs[a]),
                    "action_mask": self.holds[a].decision_mask(obs[a], self.commit)}
                for a in self.possible_agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        ep_seed = self._seeds.next(seed)
        obs, _ = self.env.reset(seed=ep_seed)
        for e in self.encoders.values():
            e.reset()
        for h in self.holds.values():
            h.kind, h.ref = 0, -1
        self._raw = obs
        self.agents = list(self.possible_agents)
        return self._encode(obs), {a: {"episode_seed": ep_seed} for a in self.agents}

    def step(self, actions: Mapping[str, Any]):
        if not self.agents or self._raw is None:
            raise RuntimeError("step() called after the episode ended; call reset()")
        obs = self._raw
        for a in self.possible_agents:
            self.holds[a].choose(int(np.asarray(actions.get(a, 0)).reshape(())), obs[a])
        total = dict.fromkeys(self.possible_agents, 0.0)
        terms = truncs = infos = {}
        for k in range(self.action_repeat):
            act = {a: self.holds[a].action(obs[a]) for a in self.possible_agents}
            obs, rew, terms, truncs, infos = self.env.step(act)
            self.total_env_steps += 1
            for a in self.possible_agents:
                total[a] += float(rew.get(a, 0.0))
            if not self.env.agents:
                break
            if k < self.action_repeat - 1:  # the encoders see every step's observation
                for a in self.possible_agents:
                    self.encoders[a].encode(obs[a])
        self._raw = obs
        out = self._encode(obs)
        infos = {a: dict(infos.get(a, {})) for a in self.possible_agents}
        if not self.env.agents:
            m = dict(self.env.unwrapped.metrics())
            for a in self.possible_agents:
                infos[a]["metrics"] = m
            self.agents = []
        return (out, total, {a: bool(terms.get(a, False)) for a in self.possible_agents},
                {a: bool(truncs.get(a, False)) for a in self.possible_agents}, infos)

    def close(self) -> None:
        self.env.close()
