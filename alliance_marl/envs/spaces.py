"""Gymnasium spaces shared by the envs (built once per env)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs.config import INVALID_ACTION_MODES  # noqa: F401 - also exported here


class TargetTwistSpace(spaces.Dict):
    """Velocity-mode action: ``{"target": Discrete(n), "twist": Box(-1, 1, (2,))}``.

    ``sample(mask=action_mask)`` accepts the observation's ``action_mask`` array and
    applies it to the target (gymnasium's ``Dict`` would want a dict of masks).
    """

    def __init__(self, n_targets: int, seed: int | None = None) -> None:
        super().__init__({"target": spaces.Discrete(n_targets),
                          "twist": spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)}, seed=seed)

    def sample(self, mask: Any = None, probability: Any = None) -> dict[str, Any]:
        if isinstance(mask, np.ndarray):
            mask = {"target": mask.astype(np.int8), "twist": None}
        return super().sample(mask=mask, probability=probability)


def observation_space(n_self: int, n_rays: int, n_slots: int, n_bases: int, inbox: int,
                      n_targets: int, max_time: float) -> spaces.Dict:
    """The per-agent observation space; ``n_rays``/``n_bases`` of 0 omit those keys."""
    big = np.float32(1e9)
    d: dict[str, spaces.Space] = {
        "self": spaces.Box(-big, big, (n_self,), dtype=np.float32),
    }
    if n_rays:
        d["proximity"] = spaces.Box(0.0, big, (n_rays,), dtype=np.float32)
    d["tasks"] = spaces.Box(-big, big, (n_slots, L.N_TASK), dtype=np.float32)
    if n_bases:
        d["bases"] = spaces.Box(-big, big, (n_bases, L.N_BASE), dtype=np.float32)
    d["inbox"] = spaces.Box(-big, big, (inbox, L.N_INBOX), dtype=np.float32)
    d["time"] = spaces.Box(0.0, np.float32(max_time * 2 + 1), (1,), dtype=np.float32)
    d["action_mask"] = spaces.Box(0, 1, (n_targets,), dtype=np.int8)
    return spaces.Dict(d)


_ONE_F32 = np.zeros(1, dtype=np.float32)


def time_array(t: float) -> np.ndarray:
    """The observations' ``time`` entry: ``t`` as a float32 array of shape ``(1,)``."""
    out = _ONE_F32.copy()
    out[0] = t
    return out


def check_discrete_action(agent: str, a: Any, n: int, space: spaces.Space) -> int:
    """Return ``a`` as int, or raise naming the agent and the space."""
    if type(a) is int and 0 <= a < n:  # the common case, without the ABC checks below
        return a
    if isinstance(a, (int, np.integer)) and not isinstance(a, bool) and 0 <= a < n:
        return int(a)
    if isinstance(a, np.ndarray) and a.shape in ((), (1,)) and a.dtype.kind in "iu":
        v = int(a.reshape(()))
        if 0 <= v < n:
            return v
    raise ValueError(f"action for agent {agent!r} is {a!r}: expected an element of {space}")


def check_twist_action(agent: str, a: Any, n: int, space: spaces.Space) -> tuple[int, np.ndarray]:
    if not isinstance(a, dict) or set(a) != {"target", "twist"}:
        raise ValueError(f"action for agent {agent!r} is {a!r}: expected a dict with keys "
                         f"'target' and 'twist', an element of {space}")
    tgt = check_discrete_action(agent, a["target"], n, space)
    tw = np.asarray(a["twist"], dtype=np.float64)
    if tw.shape != (2,) or not np.all(np.isfinite(tw)) or np.any(np.abs(tw) > 1.0 + 1e-6):
        raise ValueError(f"action for agent {agent!r}: twist {a['twist']!r} must be 2 finite "
                         f"numbers in [-1, 1] (v/v_max, w/w_max); space {space}")
    return tgt, tw


class InvalidActionError(ValueError):
    """An action outside the agent's ``action_mask`` with ``invalid_action="raise"``."""


class InvalidActionWarning(UserWarning):
    """An action outside the agent's ``action_mask`` with ``invalid_action="warn"``
    (once per episode)."""


class MaskFeedback:
    """What an env does with actions outside the ``action_mask`` the agent was given.

    Every such action marks ``infos[agent]["invalid_action"] = True`` on that step
    (the key is absent otherwise) and is treated as idle. ``mode`` (the config field
    ``invalid_action``): ``"ignore"`` nothing more; ``"warn"`` one
    :class:`InvalidActionWarning` per episode, at the first one; ``"raise"`` an
    :class:`InvalidActionError` naming the agent, its action and the allowed ones,
    before the world moves (the env state is unchanged, so the step can be retried).
    """

    __slots__ = ("mode", "warned")

    def __init__(self, mode: str) -> None:
        self.mode = mode
        self.warned = False

    def reset(self) -> None:
        self.warned = False

    def check(self, bad: list[tuple[str, int]], mask: np.ndarray, index: dict[str, int],
              t: float) -> None:
        """``bad``: ``(agent, action index)`` pairs outside the mask this step."""
        if not bad or self.mode == "ignore":
            return
        agent, a = bad[0]
        allowed = np.flatnonzero(mask[index[agent]]).tolist()
        msg = (f"{agent}: action {a} is outside its action_mask at t={t:g} s (allowed: "
               f"{allowed}); it is treated as idle")
        if self.mode == "raise":
            more = f" ({len(bad) - 1} other agent(s) too)" if len(bad) > 1 else ""
            raise InvalidActionError(msg + more + "; invalid_action='raise'")
        if not self.warned:
            import warnings

            self.warned = True
            warnings.warn(msg + "; further ones this episode are not reported (see "
                          "infos[agent]['invalid_action'])", InvalidActionWarning, stacklevel=3)


def step_dicts(agents: list[str], possible_agents: list[str], rew: list[float],
               shared: bool, done: bool, trunc: bool, info: dict,
               bad: list[tuple[int, int]]) -> tuple[dict, dict, dict, dict]:
    """A PettingZoo step's ``(rewards, terminations, truncations, infos)`` for
    ``agents`` from an env's ``_advance`` results (``rew`` one reward per robot, all
    equal when ``shared``). Every agent shares ``info``, except the robots of ``bad``
    (``(robot, action)`` outside the mask), which get their own copy with
    ``invalid_action=True``."""
    rewards = (dict.fromkeys(agents, rew[0]) if shared
               else dict(zip(agents, rew, strict=True)))
    infos = {a: info for a in agents}
    for i, _ in bad:
        a = possible_agents[i]
        if a in infos:
            infos[a] = {**info, "invalid_action": True}
    return rewards, dict.fromkeys(agents, done), dict.fromkeys(agents, trunc), infos
