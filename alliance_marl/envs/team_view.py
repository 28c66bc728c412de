"""Centralised single-agent Gymnasium view of a task-mode team env.

:class:`CentralisedTeamEnv` wraps an ``orchard_v0`` or ``timed_tasks_v0``
``ParallelEnv`` (task mode) as one ``gymnasium.Env`` in which **one agent acts for
the whole team**: it sees every robot's observation at once and picks every robot's
target. It is a *centralised* controller, unlike the decentralised policies of this
package (ALLIANCE, the per-robot learners), where each robot sees only its own
observation. Use it for single-agent RL libraries (SB3 ``PPO``, sb3-contrib
``MaskablePPO``) or as a centralised upper-bound baseline.

Usage::

    from alliance_marl.envs.team_view import CentralisedTeamEnv
    env = CentralisedTeamEnv("small", max_time=300.0)     # preset + config overrides
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    # or through Gymnasium's registry
    import gymnasium as gym, alliance_marl.envs
    env = gym.make("alliance_marl/OrchardTeam-v0", preset="small")

Arguments
    ``preset`` the wrapped env's preset (default ``"default"`` for the orchard,
    ``"thesis-1"`` for timed tasks); any config field by name as an override, as for
    ``orchard_v0.parallel_env``. ``env_id`` ``"orchard_v0"`` (default) or
    ``"timed_tasks_v0"``. ``env`` an already built ``ParallelEnv`` instead of
    ``preset``/overrides. ``observation`` ``"robots"`` (default) or ``"state"``.
    ``team_reward`` ``"auto"`` (default), ``"sum"`` or ``"mean"``. ``render_mode``
    passed to the wrapped env (``"rgb_array"`` needs the ``render`` extra).
    A bad value raises ``ValueError``/``TypeError`` naming the argument.

Robot slots
    Slot ``i`` is always ``possible_agents[i]`` (``robot_i``). The orchard keeps every
    robot in ``agents`` for the whole episode (a failed or not yet joined robot says
    so in its ``self`` status column and may only idle). A wrapped env whose
    ``agents`` list shrinks or grows mid-episode is padded to the fixed size: an
    absent robot's observation block is zeros, its mask allows only idle, its
    ``present`` flag is 0, and its action is ignored (not sent to the env).

Action
    ``MultiDiscrete([n_targets] * n_robots)``: entry ``i`` is robot ``i``'s target as
    in the wrapped env (``0`` idle, ``1 + k`` task slot ``k``, then the bases). A
    target masked out by the robot's ``action_mask`` is treated as idle by the env
    (and counted in its ``invalid_actions`` metric); use the masks to avoid them.

Observation (``Box(float32)``, flat)
    :attr:`CentralisedTeamEnv.layout` gives the slice of every block. ``"robots"``:
    each robot's own observation flattened (its ``Dict`` keys in the space's order:
    ``action_mask``, ``bases``, ``inbox``, ``proximity``, ``self``, ``tasks``,
    ``time`` for the orchard), robot after robot, then the ``n_robots`` presence
    flags. Values are raw (metres, seconds, ids): normalise them
    (e.g. SB3's ``VecNormalize``) before an MLP. ``"state"``: the wrapped env's
    global ``state()`` (true robot and task state, no radio effects), then every
    robot's action mask, then the presence flags: a smaller input that ignores
    what the robots actually know.

Masks
    ``info["action_mask"]`` is the ``(n_robots, n_targets)`` int8 array of the robots'
    masks; :meth:`CentralisedTeamEnv.action_masks` returns them flattened as bool (the
    layout sb3-contrib's ``MaskablePPO`` expects for a ``MultiDiscrete`` space).
    ``info["present"]`` is the ``(n_robots,)`` bool presence vector.

Reward
    The team reward. ``"auto"``: with a team-shared env reward (the default config)
    the shared value, otherwise the sum over robots (which the package's envs make
    equal to the team reward). ``"sum"`` / ``"mean"`` over the robots of the step.
    ``info["reward_terms"]`` holds the env's named raw terms.

Episode end
    ``terminated`` / ``truncated`` are the wrapped env's (every basket collected and
    delivered / ``max_time`` reached); at the end ``info["metrics"]`` holds
    ``env.unwrapped.metrics()`` of the wrapped env (``F_ratio``, ``T_mission``, ...).

Determinism
    ``reset(seed=s)`` resets the wrapped env with ``s``; the same seed and actions give
    the same observations, rewards and infos. Unseeded resets continue the wrapped
    env's reproducible stream.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["CentralisedTeamEnv", "GYM_ID", "OBSERVATIONS", "TEAM_REWARDS"]

GYM_ID = "alliance_marl/OrchardTeam-v0"
"""Gymnasium id of :class:`CentralisedTeamEnv` (``gymnasium.make(GYM_ID, preset=...)``)."""

OBSERVATIONS = ("robots", "state")
TEAM_REWARDS = ("auto", "sum", "mean")
_ENV_IDS = ("orchard_v0", "timed_tasks_v0")
_BIG = np.float32(1e9)


def _build(env_id: str, preset: str | None, overrides: Mapping[str, Any]):
    if env_id == "orchard_v0":
        from alliance_marl.envs import orchard_v0

        return orchard_v0.parallel_env(preset or "default", **overrides)
    from alliance_marl.envs import timed_tasks_v0

    return timed_tasks_v0.parallel_env(preset or "thesis-1", **overrides)


class CentralisedTeamEnv(gym.Env):
    """Centralised single-agent view of a team ``ParallelEnv``: one agent sees all
    robots and acts for all of them (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, preset: str | None = None, *, env: Any = None,
                 env_id: str = "orchard_v0", observation: str = "robots",
                 team_reward: str = "auto", render_mode: str | None = None,
                 **overrides: Any) -> None:
        name = type(self).__name__
        if observation not in OBSERVATIONS:
            raise ValueError(f"{name}: observation = {observation!r}: expected one of "
                             f"{list(OBSERVATIONS)}")
        if team_reward not in TEAM_REWARDS:
            raise ValueError(f"{name}: team_reward = {team_reward!r}: expected one of "
                             f"{list(TEAM_REWARDS)}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"{name}: render_mode = {render_mode!r}: expected None or one "
                             f"of {self.metadata['render_modes']}")
        if env is None:
            if env_id not in _ENV_IDS:
                raise ValueError(f"{name}: env_id = {env_id!r}: expected one of "
                                 f"{list(_ENV_IDS)}")
            if preset is not None and not isinstance(preset, str):
                raise TypeError(f"{name}: preset = {preset!r}: expected a preset name "
                                "(str) or None")
            if render_mode is not None:
                overrides = {**overrides, "render_mode": render_mode}
            env = _build(env_id, preset, overrides)
        else:
            if preset is not None or overrides:
                given = (["preset"] if preset is not None else []) + sorted(overrides)
                raise ValueError(f"{name}: env is given, so {given} cannot be: configure "
                                 "the env you pass instead")
            if not (hasattr(env, "possible_agents") and hasattr(env, "action_space")
                    and hasattr(env, "observation_space") and hasattr(env, "step")):
                raise TypeError(f"{name}: env = {env!r}: expected a PettingZoo ParallelEnv "
                                "(possible_agents, observation_space(), action_space(), "
                                "step())")
        self.env = env
        self.possible_agents = list(env.possible_agents)
        if not self.possible_agents:
            raise ValueError(f"{name}: env has no possible_agents")
        self.n_robots = len(self.possible_agents)
        self.observation_mode = observation
        self.team_reward = team_reward
        self.render_mode = getattr(env, "render_mode", None)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}

        # ---- actions: one Discrete(n) per robot, the same n for all
        a0 = self.possible_agents[0]
        act0 = env.action_space(a0)
        if not isinstance(act0, spaces.Discrete) or int(act0.start) != 0:
            cfg = getattr(getattr(env, "unwrapped", env), "config", None)
            mode = getattr(cfg, "action_mode", None)
            hint = (f" (action_mode = {mode!r}: the team view needs action_mode='task')"
                    if mode not in (None, "task") else "")
            raise ValueError(f"{name}: env action space {act0}{hint}: expected "
                             "Discrete(n) targets starting at 0")
        for a in self.possible_agents[1:]:
            if env.action_space(a) != act0 or env.observation_space(a) != env.observation_space(a0):
                raise ValueError(f"{name}: agent {a!r} has other spaces than {a0!r}; "
                                 "the team view needs identical robots' spaces")
        self.n_targets = int(act0.n)
        self.action_space = spaces.MultiDiscrete(np.full(self.n_robots, self.n_targets,
                                                         dtype=np.int64))

        # ---- observations
        osp = env.observation_space(a0)
        if isinstance(osp, spaces.Dict):
            for k, sp in osp.spaces.items():
                if not isinstance(sp, spaces.Box):
                    raise ValueError(f"{name}: observation key {k!r} is {sp}: expected Box "
                                     "entries")
            self._keys: list[str] | None = list(osp.spaces)
            parts = [osp.spaces[k] for k in self._keys]
            self._masked = "action_mask" in osp.spaces
        elif isinstance(osp, spaces.Box):
            self._keys, parts, self._masked = None, [osp], False
        else:
            raise ValueError(f"{name}: observation space {osp}: expected a Dict of Boxes or "
                             "a Box")
        self._robot_low = np.concatenate([np.asarray(p.low, np.float32).ravel() for p in parts])
        self._robot_high = np.concatenate([np.asarray(p.high, np.float32).ravel()
                                           for p in parts])
        self._robot_size = int(self._robot_low.size)
        R, n = self.n_robots, self.n_targets
        layout: dict[str, slice] = {}
        if observation == "robots":
            k = 0
            for a in self.possible_agents:
                for key, p in zip(self._keys or ["obs"], parts, strict=True):
                    size = int(np.prod(p.shape))
                    layout[f"{a}/{key}"] = slice(k, k + size)
                    k += size
            low = [np.tile(self._robot_low, R)]
            high = [np.tile(self._robot_high, R)]
        else:
            if not (hasattr(env, "state") and hasattr(env, "state_space")):
                raise ValueError(f"{name}: observation = 'state' needs an env with state() "
                                 "and state_space")
            m = int(np.prod(env.state_space.shape))
            layout["state"] = slice(0, m)
            k = m
            for a in self.possible_agents:
                layout[f"{a}/action_mask"] = slice(k, k + n)
                k += n
            low = [np.full(m, -_BIG, np.float32), np.zeros(R * n, np.float32)]
            high = [np.full(m, _BIG, np.float32), np.ones(R * n, np.float32)]
        layout["present"] = slice(k, k + R)
        low.append(np.zeros(R, np.float32))
        high.append(np.ones(R, np.float32))
        self.layout = layout
        """Slice of the flat observation for each block: ``"robot_i/<key>"`` (robots
        mode: each key of the robot's observation; state mode: ``"robot_i/action_mask"``),
        ``"state"`` (state mode) and ``"present"``."""
        self.observation_space = spaces.Box(np.concatenate(low), np.concatenate(high),
                                            dtype=np.float32)
        self._idle_mask = np.zeros(n, dtype=np.int8)
        self._idle_mask[0] = 1
        self._mask = np.tile(self._idle_mask, (R, 1))
        self._present = np.zeros(R, dtype=bool)
        self._started = False

    # ------------------------------------------------------------------ helpers
    def _robot_vector(self, o: Any) -> np.ndarray:
        if self._keys is None:
            return np.asarray(o, dtype=np.float32).ravel()
        return np.concatenate([np.asarray(o[k], dtype=np.float32).ravel() for k in self._keys])

    def _observe(self, obs: Mapping[str, Any]) -> np.ndarray:
        R = self.n_robots
        live = list(self.env.agents)
        for a in live:
            if a not in self._index:
                raise RuntimeError(f"{type(self).__name__}: the env's agents include {a!r}, "
                                   f"which is not in possible_agents {self.possible_agents}")
        # present: observed and still in the episode (at its end: observed in the last step)
        live_set = set(live) if live else set(obs)
        present = np.array([a in obs and a in live_set for a in self.possible_agents])
        mask = np.tile(self._idle_mask, (R, 1))
        for i, a in enumerate(self.possible_agents):
            if present[i] and self._masked:
                mask[i] = np.asarray(obs[a]["action_mask"], dtype=np.int8)
            elif present[i]:
                mask[i] = 1
        self._mask, self._present = mask, present
        if self.observation_mode == "robots":
            blocks = [self._robot_vector(obs[a]) if present[i]
                      else np.zeros(self._robot_size, np.float32)
                      for i, a in enumerate(self.possible_agents)]
        else:
            blocks = [np.asarray(self.env.state(), dtype=np.float32).ravel(),
                      mask.astype(np.float32).ravel()]
        blocks.append(present.astype(np.float32))
        return np.concatenate(blocks)

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self._mask.copy(), "present": self._present.copy()}

    def _team(self, rewards: Mapping[str, float]) -> float:
        vals = [float(rewards[a]) for a in self.possible_agents if a in rewards]
        if not vals:
            return 0.0
        if self.team_reward == "auto":
            cfg = getattr(getattr(self.env, "unwrapped", self.env), "config", None)
            if getattr(getattr(cfg, "reward", None), "shared", False):
                return vals[0]
            return float(sum(vals))
        if self.team_reward == "sum":
            return float(sum(vals))
        return float(sum(vals) / len(vals))

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.env.reset(seed=seed, options=options)
        self._started = True
        return self._observe(obs), self._info()

    def step(self, action: Any):
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}: step() before reset(); call reset() "
                               "first")
        if not self.env.agents:
            raise RuntimeError(f"{type(self).__name__}: step() after the episode ended; "
                               "call reset()")
        a = np.asarray(action)
        if (a.shape != (self.n_robots,) or a.dtype.kind not in "iu"
                or np.any(a < 0) or np.any(a >= self.n_targets)):
            raise ValueError(f"{type(self).__name__}: action = {action!r}: expected "
                             f"{self.n_robots} integers in [0, {self.n_targets}) (an element "
                             f"of {self.action_space})")
        acts = a.tolist()
        live = {ag: acts[self._index[ag]] for ag in self.env.agents}
        obs, rewards, terms, truncs, infos = self.env.step(live)
        reward = self._team(rewards)
        ended = not self.env.agents
        terminated = ended and any(bool(v) for v in terms.values())
        truncated = ended and any(bool(v) for v in truncs.values())
        if ended and not (terminated or truncated):
            terminated = True  # every agent left without a flag: the team is gone
        out = self._observe(obs)
        info = self._info()
        first = next((infos[ag] for ag in self.possible_agents if ag in infos), {})
        if "reward_terms" in first:
            info["reward_terms"] = dict(first["reward_terms"])
        if ended and hasattr(self.env.unwrapped, "metrics"):
            info["metrics"] = dict(self.env.unwrapped.metrics())
        return out, reward, bool(terminated), bool(truncated), info

    def action_masks(self) -> np.ndarray:
        """The robots' current masks, flattened: ``(n_robots * n_targets,)`` bool, the
        layout sb3-contrib's ``MaskablePPO`` expects for ``MultiDiscrete``."""
        return self._mask.astype(bool).ravel()

    def render(self):
        return self.env.render() if self.render_mode is not None else None

    def close(self) -> None:
        self.env.close()


def _register_gym() -> None:
    from alliance_marl.envs.registration import register_gym

    register_gym(GYM_ID, f"{__name__}:CentralisedTeamEnv")


_register_gym()
