"""Parameter-tuning environments: an orchard or timed-task env plus an ALLIANCE team,
seen by a learner that sets ALLIANCE parameters once per decision period.

Two scopes share one simulation core (:class:`TuningCore`):

``team`` — :class:`ParamTuningEnv`, a ``gymnasium.Env``.
    One parameter setting for every robot, chosen from team summaries
    (:func:`~alliance_marl.train.features.team_vector`: the mean and max over robots
    of each robot's features). Reading every robot's features is **centralised**:
    a deployed team would need a node that gathers the robots' summaries.

``robot`` — :class:`RobotParamTuningEnv`, a PettingZoo ``ParallelEnv``.
    Every robot has its own copy of one shared-weight policy that acts on features
    from its own observations only (:class:`~alliance_marl.train.features.RobotFeatures`)
    and sets that robot's parameters: **decentralised execution**. Training goes
    through :class:`~alliance_marl.train.vec_adapter.PettingZooVecEnv`, which makes
    every robot a vector slot of one SB3 policy (parameter sharing). The reward is
    the team's, shared by every robot.

Step
    One step = one decision period of ``decision_period`` simulated seconds
    (``round(decision_period / dt)`` env steps; the last one may be shorter). The
    action, bounded log-scaled multipliers in ``[-1, 1]^P``
    (:class:`~alliance_marl.train.param_actions.ParamSpec`), is applied through the
    parameter provider (``AlliancePolicy.set_params``) at the start of the period;
    ALLIANCE then drives the robots every env step.

Observation
    ``team``: ``Box(0, 5, (2 * 18 + P,))`` float32 — team summaries then the previous
    action. ``robot``: ``Box(0, 5, (18 + P,))`` per robot — its own features then its
    previous action. (The previous action lies in ``[-1, 1]``, so those entries'
    lower bound is -1.) Feature list: :data:`~alliance_marl.train.features.ROBOT_FEATURES`.

Reward (configurable, :class:`TuningReward`)
    By default minus the waiting over the period, in task-minutes: the integral of
    the number of published, uncompleted tasks (orchard: waiting pickers' baskets).
    Summed over an episode it is minus Σ_j T_task_j / 60, so maximising the return
    minimises μ(T_task), picker waiting and task latency together; tasks still open
    keep costing until the episode ends. Extra terms: ``completed`` (per task),
    ``latency`` (per second of T_task, paid when a task completes), ``collision``.

Episode end
    ``terminated`` when the wrapped env terminates (all work done, or every robot
    failed); ``truncated`` when it truncates (``max_time``) or after ``max_periods``.

Seeding
    ``reset(seed=s)`` resets the wrapped env and the ALLIANCE team with ``s`` itself,
    exactly as :func:`alliance_marl.policies.rollout.run_episode` does, so an all-zero
    action reproduces the hand-set ALLIANCE episode of that seed. Unseeded resets
    draw episode seeds in ``[0, TRAIN_SEED_LIMIT)`` from the env's generator; seeds
    from ``TRAIN_SEED_LIMIT`` (10 000) on are held out for evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from alliance_marl.train.features import (
    FEATURE_HIGH,
    N_ROBOT,
    ROBOT_FEATURES,
    RobotFeatures,
    scales_from_env,
    team_feature_names,
    team_vector,
)
from alliance_marl.train.param_actions import DEFAULT_NAMES, ParamSpec

__all__ = ["TuningReward", "TuningCore", "ParamTuningEnv", "RobotParamTuningEnv",
           "TRAIN_SEED_LIMIT", "make_tuning_env", "alliance_options"]

TRAIN_SEED_LIMIT = 10_000
"""Training episodes use seeds below this; evaluation seeds start here."""


class EpisodeSeeds:
    """Episode seeds of a multi-agent training env: ``reset(seed=s)`` runs episode ``s``
    and restarts the stream from ``s``; ``reset()`` draws the next episode seed (below
    :data:`TRAIN_SEED_LIMIT`) from the stream, unseeded if never seeded."""

    def __init__(self) -> None:
        self._rng: np.random.Generator | None = None

    def next(self, seed: int | None) -> int:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            return int(seed)
        if self._rng is None:
            self._rng = np.random.default_rng()
        return int(self._rng.integers(TRAIN_SEED_LIMIT))


def alliance_options(extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Options of the hand-set ``alliance`` policy of the registry (its
    ``ALLIANCE_PRESET``: rate jitter), updated with ``extra``."""
    from alliance_marl.policies.registry import ALLIANCE_PRESET

    return {**ALLIANCE_PRESET, **dict(extra or {})}


@dataclass(frozen=True)
class TuningReward:
    """Weights of the per-period reward terms (see the module docstring)."""

    wait: float = -1.0 / 60.0
    """Per task-second of waiting (published, not completed) [1/s]."""
    completed: float = 0.0
    """Per completed task."""
    latency: float = 0.0
    """Per second of T_task of each task completed in the period."""
    collision: float = 0.0
    """Per collision (orchard)."""

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"TuningReward.{k} = {v!r}: expected a finite number")


class TuningCore:
    """The simulation behind both tuning envs: wrapped env + ALLIANCE team + one
    :class:`RobotFeatures` per robot. Not an env itself."""

    def __init__(self, env_id: str = "orchard_v0", preset: str | None = None,
                 overrides: Mapping[str, Any] | None = None, *,
                 decision_period: float = 5.0,
                 params: Sequence[str] = DEFAULT_NAMES,
                 max_factor: float | Mapping[str, float] = 4.0,
                 base_params: Mapping[str, Any] | None = None,
                 alliance_kwargs: Mapping[str, Any] | None = None,
                 reward: TuningReward | Mapping[str, float] | None = None,
                 age_scale: float = 60.0, max_periods: int | None = None) -> None:
        from alliance_marl.envs.factory import DEFAULT_PRESETS, make_env
        from alliance_marl.policies.alliance.policy import AlliancePolicy

        self.env_id = env_id
        self.preset = preset or DEFAULT_PRESETS.get(env_id)
        self.overrides = dict(overrides or {})
        if self.overrides.get("action_mode", "task") != "task":
            raise ValueError("the tuning env runs ALLIANCE in task mode; drop "
                             f"action_mode={self.overrides['action_mode']!r}")
        self.env = make_env(env_id, self.preset, self.overrides)
        cfg = self.env.unwrapped.config
        self.dt = float(cfg.dt)
        if not (isinstance(decision_period, (int, float)) and decision_period >= self.dt):
            raise ValueError(f"decision_period = {decision_period!r}: expected a time >= the "
                             f"env step dt = {self.dt} [s]")
        self.decision_period = float(decision_period)
        self.period_steps = max(1, int(round(self.decision_period / self.dt)))
        self.spec = ParamSpec(params, max_factor, base_params)
        self.alliance_kwargs = alliance_options(alliance_kwargs)
        team_kw = {**self.alliance_kwargs,
                   **{k: v for k, v in self.spec.base.items() if v is not None}}
        self.team = AlliancePolicy.from_env(self.env, **team_kw)
        self.n_bases = int(getattr(cfg, "n_bases", 0) or 0)
        if isinstance(reward, Mapping):
            reward = TuningReward(**reward)
        self.reward = reward or TuningReward()
        self.agents = list(self.env.possible_agents)
        self.scales = scales_from_env(self.env, age_scale=age_scale,
                                      tau=float(self.spec.base["tau"]))
        from alliance_marl.policies.alliance.policy import robot_index

        self.trackers = [RobotFeatures(robot_index(a, i), self.scales)
                         for i, a in enumerate(self.agents)]
        self.max_periods = max_periods
        self.total_env_steps = 0
        """Env steps simulated since construction (training cost)."""
        self.episodes = 0
        self._obs: dict | None = None
        self._prev = np.zeros((len(self.agents), self.spec.size), dtype=np.float32)

    # ------------------------------------------------------------------ API
    def reset(self, seed: int) -> np.ndarray:
        """New episode with ``seed`` (env and team); per-robot features ``(n, F)``."""
        self.team.reset(seed=seed)
        obs, _ = self.env.reset(seed=seed)
        self._obs = obs
        self._periods = 0
        self._done = False
        self._prev[:] = 0.0
        self._completed_seen: set[int] = set()
        for tr, a in zip(self.trackers, self.agents, strict=True):
            tr.reset()
            tr.observe(obs[a])
        self.episodes += 1
        return self.robot_features()

    def robot_features(self) -> np.ndarray:
        """``(n_robots, N_ROBOT)`` float32 features of the period just observed."""
        return np.stack([tr.vector() for tr in self.trackers])

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``actions`` (``(P,)`` for the whole team or ``(n_robots, P)``), run one
        decision period; returns ``(features (n, F), reward, terminated, truncated,
        info)``."""
        if self._obs is None or self._done:
            raise RuntimeError("TuningCore.step() before reset() or after the episode ended")
        a = np.asarray(actions, dtype=np.float64)
        n = len(self.agents)
        if a.shape == (self.spec.size,):
            values = self.spec.apply(self.team, a, None, self.n_bases)
            self._prev[:] = np.clip(a, -1, 1)
        elif a.shape == (n, self.spec.size):
            values = {}
            for i, ag in enumerate(self.agents):
                values[ag] = self.spec.apply(self.team, a[i], ag, self.n_bases)
            self._prev[:] = np.clip(a, -1, 1)
        else:
            raise ValueError(f"parameter actions of shape {a.shape}: expected "
                             f"({self.spec.size},) or ({n}, {self.spec.size})")
        for tr in self.trackers:
            tr.start_period()
        env, team, agents, trackers = self.env, self.team, self.agents, self.trackers
        obs = self._obs
        wait = coll = 0.0
        terminated = truncated = False
        steps = 0
        for _ in range(self.period_steps):
            obs, _, terms, truncs, infos = env.step(team.act(obs))
            steps += 1
            rt = infos[agents[0]]["reward_terms"] if infos else {}
            wait += float(rt.get("picker_wait", rt.get("task_wait", 0.0)))
            coll += float(rt.get("collision", 0.0))
            for tr, ag in zip(trackers, agents, strict=True):
                tr.observe(obs[ag])
            if not env.agents:
                terminated = any(terms.values())
                truncated = not terminated and any(truncs.values())
                break
        self._obs = obs
        self.total_env_steps += steps
        self._periods += 1
        if not (terminated or truncated) and self.max_periods is not None \
                and self._periods >= self.max_periods:
            truncated = True
        completed, latency = self._completions()
        w = self.reward
        reward = (w.wait * wait + w.completed * completed + w.latency * latency
                  + w.collision * coll)
        self._done = terminated or truncated
        info = {"env_steps": steps, "wait": wait, "completed": completed,
                "latency": latency, "params": values}
        if self._done:
            info["metrics"] = dict(env.unwrapped.metrics())
        return self.robot_features(), float(reward), bool(terminated), bool(truncated), info

    def prev_actions(self) -> np.ndarray:
        return self._prev.copy()

    def _completions(self) -> tuple[int, float]:
        """Tasks completed since the last call and the sum of their T_task [s]
        (reward bookkeeping; reads the env's task times, never given to a policy)."""
        u = self.env.unwrapped
        if hasattr(u, "task_times"):
            t_pub, t_done = u.task_times()
        else:  # timed tasks: the world keeps the same arrays
            wd = u.world
            t_pub = wd.t_publish[: wd.n_published]
            t_done = np.where(wd.completions[: wd.n_published] > 0,
                              wd.t_complete[: wd.n_published], np.nan)
        done = np.flatnonzero(~np.isnan(t_done))
        if len(done) == len(self._completed_seen):
            return 0, 0.0
        new = [j for j in done.tolist() if j not in self._completed_seen]
        self._completed_seen.update(new)
        return len(new), float(np.sum(t_done[new] - t_pub[new]))

    def describe(self) -> dict[str, Any]:
        """YAML/JSON-safe description (resolved config) for checkpoints."""
        from alliance_marl.envs.config import to_dict

        return {"env_id": self.env_id, "preset": self.preset,
                "overrides": _jsonable(self.overrides),
                "env_config": _jsonable(to_dict(self.env.unwrapped.config)),
                "decision_period": self.decision_period, "period_steps": self.period_steps,
                "spec": self.spec.as_dict(), "alliance_kwargs": dict(self.alliance_kwargs),
                "reward": asdict(self.reward), "scales": self.scales.as_dict(),
                "max_periods": self.max_periods}

    def close(self) -> None:
        self.env.close()


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def _obs_box(n_feat: int, n_act: int) -> spaces.Box:
    low = np.concatenate([np.zeros(n_feat), -np.ones(n_act)]).astype(np.float32)
    high = np.full(n_feat + n_act, FEATURE_HIGH, dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class ParamTuningEnv(gymnasium.Env):
    """Team-scope tuning env (centralised; see the module docstring).

    Arguments as :class:`TuningCore`; ``scope`` must be ``"team"`` (the ``robot``
    scope is :class:`RobotParamTuningEnv`, or :func:`make_tuning_env`).
    """

    metadata = {"render_modes": []}

    def __init__(self, env_id: str = "orchard_v0", preset: str | None = None,
                 overrides: Mapping[str, Any] | None = None, scope: str = "team",
                 **kw: Any) -> None:
        if scope != "team":
            raise ValueError(f"ParamTuningEnv: scope = {scope!r}; this class is the 'team' "
                             "scope, use RobotParamTuningEnv (or make_tuning_env) for "
                             "'robot'")
        self.core = TuningCore(env_id, preset, overrides, **kw)
        self.scope = "team"
        p = self.core.spec.size
        self.observation_space = _obs_box(2 * N_ROBOT, p)
        self.action_space = spaces.Box(-1.0, 1.0, (p,), dtype=np.float32)
        self.feature_names = team_feature_names() + tuple(
            f"prev_{n}" for n in self.core.spec.names)
        self.render_mode = None

    @property
    def total_env_steps(self) -> int:
        return self.core.total_env_steps

    def _obs(self, feats: np.ndarray) -> np.ndarray:
        prev = self.core.prev_actions()[0]
        return np.concatenate([team_vector(feats), prev]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        ep_seed = seed if seed is not None else int(self.np_random.integers(TRAIN_SEED_LIMIT))
        feats = self.core.reset(ep_seed)
        return self._obs(feats), {"episode_seed": ep_seed}

    def step(self, action):
        feats, r, term, trunc, info = self.core.step(np.asarray(action).reshape(-1))
        return self._obs(feats), r, term, trunc, info

    def close(self) -> None:
        self.core.close()


class RobotParamTuningEnv(ParallelEnv):
    """Robot-scope tuning env, a PettingZoo ``ParallelEnv`` (decentralised execution;
    see the module docstring). Agents are the wrapped env's robots."""

    metadata = {"name": "param_tuning_robot_v0", "render_modes": [],
                "is_parallelizable": True}

    def __init__(self, env_id: str = "orchard_v0", preset: str | None = None,
                 overrides: Mapping[str, Any] | None = None, **kw: Any) -> None:
        self.core = TuningCore(env_id, preset, overrides, **kw)
        self.scope = "robot"
        self.possible_agents = list(self.core.agents)
        self.agents: list[str] = []
        p = self.core.spec.size
        self._obs_space = _obs_box(N_ROBOT, p)
        self._act_space = spaces.Box(-1.0, 1.0, (p,), dtype=np.float32)
        self.observation_spaces = dict.fromkeys(self.possible_agents, self._obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self._act_space)
        self.feature_names = ROBOT_FEATURES + tuple(f"prev_{n}" for n in self.core.spec.names)
        self.render_mode = None
        self._seeds = EpisodeSeeds()

    @property
    def total_env_steps(self) -> int:
        return self.core.total_env_steps

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def _obs(self, feats: np.ndarray) -> dict[str, np.ndarray]:
        prev = self.core.prev_actions()
        return {a: np.concatenate([feats[i], prev[i]]).astype(np.float32)
                for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        ep_seed = self._seeds.next(seed)
        feats = self.core.reset(ep_seed)
        self.agents = list(self.possible_agents)
        return self._obs(feats), {a: {"episode_seed": ep_seed} for a in self.agents}

    def step(self, actions: Mapping[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        missing = set(self.possible_agents) - set(actions)
        if missing:
            raise KeyError(f"RobotParamTuningEnv.step: no action for {sorted(missing)}")
        mat = np.stack([np.asarray(actions[a], dtype=np.float64).reshape(-1)
                        for a in self.possible_agents])
        feats, r, term, trunc, info = self.core.step(mat)
        obs = self._obs(feats)
        rewards = dict.fromkeys(self.agents, r)
        terms = dict.fromkeys(self.agents, term)
        truncs = dict.fromkeys(self.agents, trunc)
        infos = {a: info for a in self.agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        return team_vector(self.core.robot_features())

    def close(self) -> None:
        self.core.close()


def make_tuning_env(scope: str = "team", **kw: Any):
    """``ParamTuningEnv`` (``team``) or ``RobotParamTuningEnv`` (``robot``)."""
    if scope == "team":
        return ParamTuningEnv(**kw)
    if scope == "robot":
        return RobotParamTuningEnv(**kw)
    raise ValueError(f"scope = {scope!r}: expected 'team' or 'robot'")
