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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.registry import make_policy

__all__ = ["BatchedTeamPolicy"]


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
        self._fresh[:] = False
        keys = [k for k in obs if k != "time"]
        target = np.zeros((B, R), dtype=np.int64)
        twist = np.zeros((B, R, 2), dtype=np.float32) if self.velocity else None
        for b, pol in enumerate(self.policies):
            if skipped[b]:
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

    def record(self) -> dict[str, Any]:
        return {"policy": "BatchedTeamPolicy", "num_envs": self.num_envs,
                "each": self.policies[0].record()}
