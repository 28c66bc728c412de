"""Learned per-task ALLIANCE parameters, decided on events: the second version of
``rl-params``.

The first version (:mod:`.tuning_env`) set four per-robot multipliers every 5 s,
which apply to every task at once, so it could not say "the nearer robot should be
the more impatient one". This version sets parameters **per (robot, task)**, through
the task parameter functions of :mod:`alliance_marl.policies.alliance.task_params`:

Parameters
    Every behaviour set j of robot i (a task it knows, or a return to base) gets
    three multipliers ``m = max_factor ** a`` with ``a`` in ``[-1, 1]^3``, on the
    ``alliance-eta`` values: activation delay ``(0.2 s + 0.1 s/m x route) x m_delay``,
    ``phi x m_phi`` and ``psi x m_psi`` (the robot's constants φ = ψ = 90 s), within
    :class:`~alliance_marl.policies.alliance.task_params.TaskParamBounds`. ``a = 0``
    everywhere is ``alliance-eta``, bit for bit (tested). A multiplier is held per task
    until the robot decides again; the delay itself still follows the route as the
    robot moves, φ and ψ are fixed when ALLIANCE first weighs them (see
    :mod:`~alliance_marl.policies.alliance.task_params`).

Decisions on events (:class:`EventTeam`)
    Robot i decides when something it senses changes: the list of tasks it knows (a
    basket heard, taken or finished), its own active behaviour set (it activated,
    acquiesced, gave up or went idle), its load (a pickup or a delivery, i.e. an
    arrival) or its status; and at the latest ``max_hold`` seconds after its last
    decision. Only its own observation is read, so the decision times are
    decentralised too.

Observation of one decision (:class:`RowLayout`)
    ``1 + R x (F + 1)`` floats, ``R = n_task_slots + n_bases`` rows: a flag "this
    robot decides now", then one row per behaviour set in the controller's target
    order (known tasks, then bases; padded with zero rows): the task features
    ``route, eta, fit, age, claimed, load, base, is_return`` divided by
    :data:`ROW_SCALES` and clipped to ``[0, 5]``, then a valid flag. The action is
    ``R x 3`` numbers, row by row; padded rows are ignored.

The network (:mod:`.row_policy`, numpy inference in :class:`~.nets.RowActor`) is
one small MLP applied to every row, plus the mean of the valid rows' embeddings as
context, so its output for a task does not depend on the slot the task sits in.

Training env (:class:`RobotTaskParamEnv`)
    A PettingZoo ``ParallelEnv`` for parameter sharing through
    :class:`~.vec_adapter.PettingZooVecEnv`. One step runs the orchard until some
    robot has an event (at most ``max_step`` seconds). Every robot gets a sample per
    step, but only robots whose flag is set decide: the others' actions are not
    applied, and the policy gives them no log-probability (:mod:`.row_policy`), so
    they train the critic only. Reward: the team's waiting, as
    :class:`~.tuning_env.TuningReward` (minus task-minutes waited in the step).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from alliance_marl.envs.obs_layout import (
    S_LOAD,
    S_STATUS,
    STATUS_FAILED,
    T_ID,
    T_VALID,
    TYPE_RETURN,
)
from alliance_marl.policies.alliance.task_params import (
    N_FEATURES,
    TASK_FEATURES,
    LinearTaskParams,
    TaskParamBounds,
)
from alliance_marl.train.tuning_env import EpisodeSeeds, TuningReward, _jsonable

__all__ = ["ROW_SCALES", "N_OUT", "HeldTaskParams", "RowLayout", "EventTeam",
           "RobotTaskParamEnv", "TASK_RL_DEFAULTS"]

ROW_SCALES: dict[str, float] = {"route": 50.0, "eta": 50.0, "fit": 1.0, "age": 60.0,
                                "claimed": 1.0, "load": 1.0, "base": 50.0,
                                "is_return": 1.0}
"""Divisors of the task features in the network's input (metres, seconds, ratios)."""
ROW_CLIP = 5.0
N_OUT = 3
"""Outputs per row: the multipliers' exponents for delay, phi, psi."""
OUT_NAMES = ("delay", "phi", "psi")

TASK_RL_DEFAULTS: dict[str, Any] = {
    "max_factor": 4.0, "max_hold": 30.0, "max_step": 60.0,
    "base_delay": 0.2, "per_metre": 0.1,
}
"""Defaults of the event-driven per-task parameter policy (see the module docstring)."""


class HeldTaskParams:
    """One robot's task parameter function: the ``alliance-eta`` values times the
    multipliers last chosen for each set (1 for a set never decided on).

    ``phi`` and ``psi`` are the robot's constant φ, ψ [s]; ``base`` the delay rule."""

    outputs = OUT_NAMES

    def __init__(self, base: LinearTaskParams, phi: float, psi: float,
                 max_factor: float = 4.0) -> None:
        from alliance_marl.train.param_actions import MAX_FACTOR

        if not (isinstance(max_factor, (int, float)) and not isinstance(max_factor, bool)
                and 1.0 < max_factor <= MAX_FACTOR):
            raise ValueError(f"max_factor = {max_factor!r}: expected a number in "
                             f"(1, {MAX_FACTOR:g}]")
        if tuple(base.outputs) != ("delay",):
            raise ValueError("HeldTaskParams: the base function must give 'delay' only")
        self.base = base
        self.phi = float(phi)
        self.psi = float(psi)
        self.max_factor = float(max_factor)
        self._log = math.log(self.max_factor)
        self.reset()

    def reset(self) -> None:
        self._mult: dict[Any, tuple[float, float, float]] = {}

    def set(self, keys: Sequence[Any], actions: np.ndarray) -> None:
        """Hold ``max_factor ** clip(actions[r])`` for ``keys[r]`` (``actions``:
        ``(len(keys), 3)``); keys not listed keep their multipliers."""
        a = np.clip(np.asarray(actions, dtype=np.float64)[: len(keys)], -1.0, 1.0)
        if a.shape != (len(keys), N_OUT) or not np.all(np.isfinite(a)):
            raise ValueError(f"task parameter actions of shape {a.shape}: expected "
                             f"({len(keys)}, {N_OUT}) finite values")
        m = np.exp(a * self._log).tolist()
        for k, row in zip(keys, m, strict=True):
            self._mult[k] = (row[0], row[1], row[2])

    def multipliers(self, key: Any) -> tuple[float, float, float]:
        return self._mult.get(key, (1.0, 1.0, 1.0))

    def eval_key(self, key: Any, row: list[float]) -> dict[str, float]:
        md, mp, ms = self._mult.get(key, (1.0, 1.0, 1.0))
        delay = self.base.eval_row(row)["delay"]
        return {"delay": delay * md, "phi": self.phi * mp, "psi": self.psi * ms}

    def as_dict(self) -> dict[str, Any]:
        return {"kind": "held", "base": self.base.as_dict(), "phi": self.phi,
                "psi": self.psi, "max_factor": self.max_factor}


class RowLayout:
    """The observation of one robot's decision (see the module docstring)."""

    def __init__(self, n_task_slots: int, n_bases: int) -> None:
        self.n_task_slots = int(n_task_slots)
        self.n_bases = int(n_bases)
        self.n_rows = self.n_task_slots + self.n_bases
        self.n_cols = N_FEATURES + 1
        self.size = 1 + self.n_rows * self.n_cols
        self._inv = np.array([1.0 / ROW_SCALES[f] for f in TASK_FEATURES])

    def encode(self, F: np.ndarray, decides: bool) -> np.ndarray:
        """``(size,)`` float32 from the feature rows ``F (n, N_FEATURES)``."""
        x = np.zeros((self.n_rows, self.n_cols), dtype=np.float64)
        n = len(F)
        if n:
            x[:n, :N_FEATURES] = np.clip(F * self._inv, 0.0, ROW_CLIP)
            x[:n, N_FEATURES] = 1.0
        return np.concatenate([[1.0 if decides else 0.0], x.ravel()]).astype(np.float32)

    def space(self) -> spaces.Box:
        high = np.full(self.size, ROW_CLIP, dtype=np.float32)
        return spaces.Box(np.zeros(self.size, np.float32), high, dtype=np.float32)

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.n_rows * N_OUT,), dtype=np.float32)

    def as_dict(self) -> dict[str, Any]:
        return {"n_task_slots": self.n_task_slots, "n_bases": self.n_bases,
                "features": list(TASK_FEATURES), "scales": dict(ROW_SCALES),
                "clip": ROW_CLIP, "outputs": list(OUT_NAMES)}


class EventTeam:
    """An ALLIANCE team whose per-task parameters are set on each robot's events.

    Shared by the training env and the registered policy, so both decide at the same
    times from the same inputs. Per env step: :meth:`observe` (which robots decide),
    :meth:`inputs` (their network inputs), :meth:`apply` for each deciding robot,
    then :meth:`act`.
    """

    def __init__(self, env: Any, *, alliance_kwargs: Mapping[str, Any] | None = None,
                 max_factor: float = TASK_RL_DEFAULTS["max_factor"],
                 max_hold: float = TASK_RL_DEFAULTS["max_hold"],
                 base_delay: float = TASK_RL_DEFAULTS["base_delay"],
                 per_metre: float = TASK_RL_DEFAULTS["per_metre"],
                 bounds: TaskParamBounds | None = None, trace: bool = False,
                 kernels: str = "auto") -> None:
        from alliance_marl.policies.alliance.params import DEFAULTS
        from alliance_marl.policies.alliance.policy import AlliancePolicy
        from alliance_marl.policies.alliance.task_params import eta_rule
        from alliance_marl.policies.registry import ETA_OPTIONS

        kw = {**ETA_OPTIONS, **dict(alliance_kwargs or {})}
        if not (isinstance(max_hold, (int, float)) and not isinstance(max_hold, bool)
                and 0 < max_hold <= 3600):
            raise ValueError(f"max_hold = {max_hold!r}: expected a time in (0, 3600] [s]")
        self.agents = list(env.possible_agents)
        phi = float(kw.get("phi", DEFAULTS["phi"]))
        psi = float(kw.get("psi", DEFAULTS["psi"]))
        self.fns = [HeldTaskParams(eta_rule(base_delay, per_metre), phi, psi, max_factor)
                    for _ in self.agents]
        self.team = AlliancePolicy.from_env(env, task_params=self.fns, task_bounds=bounds,
                                            trace=trace, kernels=kernels, **kw)
        cfg = env.unwrapped.config
        self.dt = float(cfg.dt)
        n_bases = int(getattr(cfg, "n_bases", 0) or 0)
        n_slots = int(env.observation_space(self.agents[0])["tasks"].shape[0])
        self.layout = RowLayout(n_slots, n_bases)
        self.max_hold = float(max_hold)
        self.options = {"alliance_kwargs": kw, "max_factor": float(max_factor),
                        "max_hold": self.max_hold, "base_delay": float(base_delay),
                        "per_metre": float(per_metre)}
        self._ctrl = [self.team.controllers[a] for a in self.agents]
        self._base_keys = tuple((TYPE_RETURN, b) for b in range(n_bases))
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.team.reset(seed)
        for f in self.fns:
            f.reset()
        n = len(self.agents)
        self._sig: list[Any] = [None] * n
        self._last = [-math.inf] * n
        self._keys: list[tuple] = [()] * n
        self.decisions = 0

    def observe(self, obs: Mapping[str, Any]) -> np.ndarray:
        """``(n,)`` bool: which robots decide at this observation (their event
        signatures are updated)."""
        n = len(self.agents)
        flags = np.zeros(n, dtype=bool)
        for i, a in enumerate(self.agents):
            o = obs.get(a)
            if o is None:
                continue
            ctrl = self._ctrl[i]
            s = o["self"]
            status = int(s[S_STATUS])
            if status == STATUS_FAILED:
                continue
            t = ctrl._snap(float(o["time"][0]))
            sig = (o["tasks"][:, [T_VALID, T_ID]].tobytes(), ctrl.active_key,
                   float(s[S_LOAD]), status)
            if sig != self._sig[i] or t - self._last[i] >= self.max_hold - 1e-9:
                self._sig[i] = sig
                self._last[i] = t
                flags[i] = True
        return flags

    def inputs(self, obs: Mapping[str, Any], flags: np.ndarray,
               robots: Sequence[int] | None = None) -> np.ndarray:
        """``(n, layout.size)`` float32 network inputs of ``robots`` (default all;
        the other rows stay zero) at this observation, with ``flags`` as the "decides"
        entry. The sets of the deciding robots are remembered for :meth:`apply`."""
        n = len(self.agents)
        X = np.zeros((n, self.layout.size), dtype=np.float32)
        for i in (range(n) if robots is None else robots):
            o = obs.get(self.agents[i])
            if o is None:
                continue
            ctrl = self._ctrl[i]
            t = ctrl._snap(float(o["time"][0]))
            tasks = o["tasks"]
            slots = np.flatnonzero(tasks[:, T_VALID] > 0.5).tolist()
            F = ctrl.task_params.features.matrix(o, slots, self.layout.n_bases, t)
            X[i] = self.layout.encode(F, bool(flags[i]))
            if flags[i]:
                st = ctrl.slot_type
                self._keys[i] = tuple((st, int(tasks[k, T_ID])) for k in slots) + \
                    self._base_keys
        return X

    def apply(self, i: int, action: np.ndarray) -> None:
        """Hold robot ``i``'s ``action`` (``R x 3`` numbers) for the sets it observed at
        its last decision."""
        keys = self._keys[i]
        a = np.asarray(action, dtype=np.float64).reshape(self.layout.n_rows, N_OUT)
        self.fns[i].set(keys, a[: len(keys)])
        self.decisions += 1

    def act(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        return self.team.act(obs)


class RobotTaskParamEnv(ParallelEnv):
    """Event-driven per-task parameter env for training (see the module docstring).

    ``alliance_kwargs`` go to ALLIANCE (``reset_while_active`` etc.; default the
    ``alliance-eta`` options); ``max_step`` [s] caps one step's simulated time.
    """

    metadata = {"name": "task_param_robot_v0", "render_modes": [],
                "is_parallelizable": True}

    def __init__(self, env_id: str = "orchard_v0", preset: str | None = None,
                 overrides: Mapping[str, Any] | None = None, *,
                 alliance_kwargs: Mapping[str, Any] | None = None,
                 max_factor: float = TASK_RL_DEFAULTS["max_factor"],
                 max_hold: float = TASK_RL_DEFAULTS["max_hold"],
                 max_step: float = TASK_RL_DEFAULTS["max_step"],
                 reward: TuningReward | Mapping[str, float] | None = None) -> None:
        from alliance_marl.envs.factory import DEFAULT_PRESETS, make_env

        self.env_id = env_id
        self.preset = preset or DEFAULT_PRESETS.get(env_id)
        self.overrides = dict(overrides or {})
        if self.overrides.get("action_mode", "task") != "task":
            raise ValueError("the task parameter env runs ALLIANCE in task mode; drop "
                             f"action_mode={self.overrides['action_mode']!r}")
        self.env = make_env(env_id, self.preset, self.overrides)
        self.core = EventTeam(self.env, alliance_kwargs=alliance_kwargs,
                              max_factor=max_factor, max_hold=max_hold)
        if not (isinstance(max_step, (int, float)) and max_step >= self.core.dt):
            raise ValueError(f"max_step = {max_step!r}: expected a time >= dt [s]")
        self.max_step = float(max_step)
        self._max_steps = max(1, int(round(self.max_step / self.core.dt)))
        if isinstance(reward, Mapping):
            reward = TuningReward(**reward)
        self.reward = reward or TuningReward()
        other = {k: v for k, v in asdict(self.reward).items() if k != "wait" and v}
        if other:
            raise ValueError(f"RobotTaskParamEnv: reward terms {sorted(other)} are not "
                             "supported; its reward is the waiting term ('wait') only")
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        self._obs_space = self.core.layout.space()
        self._act_space = self.core.layout.action_space()
        self.observation_spaces = dict.fromkeys(self.possible_agents, self._obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self._act_space)
        self.render_mode = None
        self._seeds = EpisodeSeeds()
        self.total_env_steps = 0
        self.episodes = 0
        self.decisions = 0
        """Robot decisions applied since construction (training cost)."""

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def _out(self, X: np.ndarray) -> dict[str, np.ndarray]:
        return {a: X[i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        ep_seed = self._seeds.next(seed)
        self.core.reset(ep_seed)
        obs, _ = self.env.reset(seed=ep_seed)
        self._obs = obs
        self._flags = self.core.observe(obs)
        X = self.core.inputs(obs, self._flags)
        self.agents = list(self.possible_agents)
        self.episodes += 1
        return self._out(X), {a: {"episode_seed": ep_seed} for a in self.agents}

    def step(self, actions: Mapping[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset()")
        missing = set(self.possible_agents) - set(actions)
        if missing:
            raise KeyError(f"RobotTaskParamEnv.step: no action for {sorted(missing)}")
        core, env = self.core, self.env
        for i in np.flatnonzero(self._flags).tolist():
            core.apply(i, actions[self.possible_agents[i]])
            self.decisions += 1
        obs = self._obs
        wait = 0.0
        term = trunc = False
        steps = 0
        a0 = self.possible_agents[0]
        flags = None
        while True:
            obs, _, terms, truncs, infos = env.step(core.act(obs))
            steps += 1
            rt = infos[a0]["reward_terms"] if a0 in infos else {}
            wait += float(rt.get("picker_wait", rt.get("task_wait", 0.0)))
            if not env.agents:
                term = any(terms.values())
                trunc = not term and any(truncs.values())
                break
            flags = core.observe(obs)
            if flags.any() or steps >= self._max_steps:
                break
        self.total_env_steps += steps
        self._obs = obs
        if flags is None:  # the episode ended: nobody decides again
            flags = np.zeros(len(self.possible_agents), dtype=bool)
        X = core.inputs(obs, flags)
        self._flags = flags
        r = float(self.reward.wait * wait)
        info = {"env_steps": steps, "wait": wait}
        if term or trunc:
            info["metrics"] = dict(env.unwrapped.metrics())
        out = self._out(X)
        rewards = dict.fromkeys(self.agents, r)
        terms_o = dict.fromkeys(self.agents, term)
        truncs_o = dict.fromkeys(self.agents, trunc)
        infos_o = {a: info for a in self.agents}
        if term or trunc:
            self.agents = []
        return out, rewards, terms_o, truncs_o, infos_o

    def describe(self) -> dict[str, Any]:
        from alliance_marl.envs.config import to_dict

        return {"env_id": self.env_id, "preset": self.preset,
                "overrides": _jsonable(self.overrides),
                "env_config": _jsonable(to_dict(self.env.unwrapped.config)),
                "layout": self.core.layout.as_dict(), **_jsonable(self.core.options),
                "max_step": self.max_step, "reward": asdict(self.reward)}

    def close(self) -> None:
        self.env.close()
