"""Tiny scenarios and fakes for the training tests."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

TINY_TIMED = {"n_robots": 2, "n_tasks": 4, "max_time": 200.0}
"""A timed-task scenario whose episodes take a fraction of a second."""

# Clearly poor defaults for the learning test: impatience far too slow, phi/psi far
# too large (a free task waits theta / delta_fast = 25 s before anyone takes it).
POOR_BASE = {"phi": 300.0, "psi": 300.0, "delta_fast": 4.0}
POOR_SCENARIO = {"n_robots": 2, "n_tasks": 6, "max_time": 400.0}


def tuning_kwargs(**kw):
    base = {"env_id": "timed_tasks_v0", "preset": "thesis-1", "overrides": TINY_TIMED,
            "decision_period": 2.0}
    base.update(kw)
    return base


class CountingEnv(ParallelEnv):
    """Deterministic fake ParallelEnv for adapter tests.

    Agents ``a0, a1, a2``; observation of agent i = ``[i, t, episode, seed_draw]``;
    reward = i + action; Discrete(3) actions, mask forbids action 2 for agent 1.
    Episode ends at ``t == horizon``: terminated if ``terminate`` else truncated.
    """

    metadata = {"name": "counting_v0", "render_modes": []}

    def __init__(self, horizon: int = 3, terminate: bool = True, masked: bool = False,
                 n_agents: int = 3) -> None:
        self.possible_agents = [f"a{i}" for i in range(n_agents)]
        self.agents = []
        self.horizon, self.terminate, self.masked = horizon, terminate, masked
        box = spaces.Box(-1e6, 1e6, (4,), dtype=np.float32)
        self._obs_space = (spaces.Dict({"observation": box,
                                        "action_mask": spaces.Box(0, 1, (3,), np.int8)})
                           if masked else box)
        self.render_mode = None
        self.episode = 0
        self.resets_seen: list = []
        self.custom = "hello"
        self._rng = np.random.default_rng(0)
        self.last_actions: dict = {}

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return spaces.Discrete(3)

    def _obs(self):
        out = {}
        for i, a in enumerate(self.possible_agents):
            v = np.array([i, self.t, self.episode, self.draw], dtype=np.float32)
            if self.masked:
                m = np.ones(3, dtype=np.int8)
                if i == 1:
                    m[2] = 0
                out[a] = {"observation": v, "action_mask": m}
            else:
                out[a] = v
        return out

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.resets_seen.append(seed)
        self.draw = float(self._rng.integers(1000))
        self.t = 0
        self.episode += 1
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {"reset": True} for a in self.agents}

    def step(self, actions):
        self.last_actions = dict(actions)
        self.t += 1
        rew = {a: float(i + int(actions[a])) for i, a in enumerate(self.possible_agents)}
        end = self.t >= self.horizon
        terms = dict.fromkeys(self.possible_agents, end and self.terminate)
        truncs = dict.fromkeys(self.possible_agents, end and not self.terminate)
        infos = {a: {"t": self.t} for a in self.possible_agents}
        obs = self._obs()
        if end:
            self.agents = []
        return obs, rew, terms, truncs, infos

    def per_agent(self, k):
        return {a: (i, k) for i, a in enumerate(self.possible_agents)}

    def whole(self):
        return self.t
