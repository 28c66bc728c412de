"""Learned team policies from checkpoints, registered as ``rl-params`` and ``marl``.

``rl-params[:PATH]`` — :class:`RLTaskParamsPolicy` for a version-2 checkpoint
    (algo ``ppo_rows``; the shipped one), :class:`RLParamsPolicy` for a version-1 one.

    Version 2 (:mod:`alliance_marl.train.task_rl`): ALLIANCE with the ``alliance-eta``
    rule whose per-(robot, task) activation delay, φ and ψ are scaled by multipliers
    a shared per-task network chooses for each task the robot knows, on the robot's
    own events (a task heard or finished, a change of active set, of load, of status;
    at least every ``max_hold`` seconds). Decentralised: each robot's copy reads its
    own observation only. The network is applied row by row, so it runs on orchards
    with any number of task slots and bases.

``rl-params-literal[:PATH]`` — the same, trained and run under ALLIANCE's literal
    reading of a teammate's first message (``reset_while_active=True``).

    Version 1: ALLIANCE (the hand-set ``alliance`` policy's options and base parameters, as
    recorded in the checkpoint) whose parameters are set every decision period by
    the trained parameter policy, acting on the same features as in training
    (:mod:`alliance_marl.train.features`). ``robot`` scope: each robot's copy of the
    shared network acts on its own observations and sets its own parameters
    (decentralised). ``team`` scope: one setting from the team summaries of every
    robot's observations (centralised).

``tuned[:PATH]`` — the registry's ``alliance`` policy with the constant parameters of a
    tuned-constants JSON file (:mod:`alliance_marl.train.static_tuning`), the "tuned
    constants" control. Decentralised, like ``alliance``.

``es-params[:PATH]`` — ALLIANCE whose per-(robot, task) activation delay, φ and ψ come
    from a linear function of the robot's own task features
    (:mod:`alliance_marl.policies.alliance.task_params`), with the weights found by
    CMA-ES (:mod:`alliance_marl.train.es_params`). Decentralised.

``marl[:PATH]`` — :class:`MarlPolicy`
    The trained shared-parameter MaskablePPO network acting per robot on the flat
    features of its own observations (:class:`~alliance_marl.train.marl_env.MarlEncoder`),
    choosing targets (masked argmax), each held for ``action_repeat`` steps and, as
    in training with ``commit``, kept until done, gone or masked out.

``mappo[:PATH]`` / ``ippo[:PATH]`` — :class:`SetPolicy`
    The shared actor trained by :mod:`alliance_marl.train.mappo` (MAPPO: centralised
    critic on ``state()`` in training; IPPO: local critic). Each robot decides on its
    own events (:class:`~alliance_marl.train.events.RobotEvents`) from its own
    observation, takes the masked argmax of the permutation-invariant network and
    holds that target until its next decision. Decentralised; the critic is not used.

Without ``PATH`` the checkpoint shipped in ``alliance_marl/train/checkpoints/`` for
the env is used. Inference is numpy only (no torch needed); checkpoints load
without pickle (:mod:`alliance_marl.train.checkpoint`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.policies.base import TeamPolicy
from alliance_marl.train.checkpoint import Checkpoint, load_checkpoint

__all__ = ["RLParamsPolicy", "RLTaskParamsPolicy", "MarlPolicy", "SetPolicy", "FACTORIES",
           "default_checkpoint",
           "CHECKPOINT_DIR", "SHIPPED"]

CHECKPOINT_DIR = os.path.join(os.path.dirname(__file__), "checkpoints")
SHIPPED = {
    ("rl-params", "orchard_v0"): "rl-params-orchard.npz",
    ("rl-params-literal", "orchard_v0"): "rl-params-literal-orchard.npz",
    ("marl", "orchard_v0"): "marl-orchard.npz",
    ("mappo", "orchard_v0"): "mappo-orchard.npz",
    ("ippo", "orchard_v0"): "ippo-orchard.npz",
    ("tuned", "orchard_v0"): "tuned-constants-orchard.json",
    ("es-params", "orchard_v0"): "es-params-orchard.json",
}
"""Shipped checkpoints by (kind, env id); commands and costs in checkpoints/README.md."""

_ENV_CLASSES = {"OrchardEnv": "orchard_v0", "TimedTasksEnv": "timed_tasks_v0"}


def _env_id(env: Any) -> str | None:
    return _ENV_CLASSES.get(type(env.unwrapped).__name__)


def default_checkpoint(kind: str, env: Any) -> str:
    """Path of the shipped ``kind`` checkpoint for ``env``'s env id."""
    eid = _env_id(env)
    name = SHIPPED.get((kind, eid or ""))
    if name is None:
        raise ValueError(f"no shipped {kind!r} checkpoint for env {eid!r} (shipped: "
                         f"{sorted(SHIPPED)}); pass '{kind}:PATH'")
    return os.path.join(CHECKPOINT_DIR, name)


def _check_env(ck: Checkpoint, env: Any, allow_other_env: bool) -> None:
    want = ck.config.get("env_id")
    got = _env_id(env)
    if want != got and not allow_other_env:
        raise ValueError(f"checkpoint {ck.path} was trained on {want!r}, the env is {got!r}; "
                         "pass allow_other_env=True to use it anyway")
    mode = getattr(env.unwrapped.config, "action_mode", "task")
    if mode != "task":
        raise ValueError(f"{ck.kind} policies run in task mode; the env has action_mode="
                         f"{mode!r}")


class RLParamsPolicy(TeamPolicy):
    """ALLIANCE with learned parameter settings (see the module docstring)."""

    def __init__(self, env: Any, checkpoint: Checkpoint, *, allow_other_env: bool = False,
                 trace: bool = False) -> None:
        from alliance_marl.policies.alliance.policy import AlliancePolicy, robot_index
        from alliance_marl.train.features import RobotFeatures, scales_from_env
        from alliance_marl.train.param_actions import ParamSpec

        if checkpoint.kind != "rl-params":
            raise ValueError(f"{checkpoint.path} is a {checkpoint.kind!r} checkpoint, "
                             "expected 'rl-params'")
        _check_env(checkpoint, env, allow_other_env)
        tun = checkpoint.config["tuning"]
        self.checkpoint = checkpoint
        self.scope = tun.get("scope")
        if self.scope not in ("team", "robot"):
            raise ValueError(f"{checkpoint.path}: scope = {self.scope!r}: expected 'team' or "
                             "'robot'")
        self.spec = ParamSpec.from_dict(tun["spec"])
        self.actor = checkpoint.actor()
        cfg = env.unwrapped.config
        self.dt = float(cfg.dt)
        period = tun.get("decision_period")
        if isinstance(period, bool) or not isinstance(period, (int, float)) or not (
                self.dt <= period <= 3600.0):
            raise ValueError(f"{checkpoint.path}: decision_period = {period!r}: expected a "
                             f"time in [{self.dt}, 3600] [s]")
        self.period_steps = max(1, int(round(float(period) / self.dt)))
        self.n_bases = int(getattr(cfg, "n_bases", 0) or 0)
        kw = {**tun["alliance_kwargs"], **{k: v for k, v in self.spec.base.items()
                                            if v is not None}}
        self.team = AlliancePolicy.from_env(env, trace=trace, **kw)
        self.possible_agents = list(env.possible_agents)
        sc = tun["scales"]
        scales = scales_from_env(env, age_scale=float(sc["age_scale"]), tau=float(sc["tau"]))
        self.trackers = {a: RobotFeatures(robot_index(a, i), scales)
                         for i, a in enumerate(self.possible_agents)}
        n_in = self.actor.in_dim
        from alliance_marl.train.features import N_ROBOT

        expect = (2 if self.scope == "team" else 1) * N_ROBOT + self.spec.size
        if n_in != expect or self.actor.out_dim != self.spec.size:
            raise ValueError(f"{checkpoint.path}: actor {n_in} -> {self.actor.out_dim} does "
                             f"not match the {self.scope} features ({expect}) and "
                             f"{self.spec.size} parameters")
        self.history: list[dict[str, Any]] = []
        self.keep_history = trace
        self._calls = 0
        self._prev = np.zeros((len(self.possible_agents), self.spec.size))

    def reset(self, seed: int | None = None) -> None:
        self.team.reset(seed)
        for tr in self.trackers.values():
            tr.reset()
        self._calls = 0
        self._prev[:] = 0.0
        self.history = []

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        trs = self.trackers
        for a, o in observations.items():
            trs[a].observe(o)
        if self._calls % self.period_steps == 0:
            self._decide()
        self._calls += 1
        return self.team.act(observations)

    def _decide(self) -> None:
        from alliance_marl.train.features import team_vector

        agents = self.possible_agents
        feats = np.stack([self.trackers[a].vector() for a in agents])
        if self.scope == "team":
            x = np.concatenate([team_vector(feats), self._prev[0]]).astype(np.float32)
            a = self.actor.act(x)
            vals = self.spec.apply(self.team, a, None, self.n_bases)
            self._prev[:] = a
            rec = {"all": vals}
        else:
            x = np.concatenate([feats, self._prev], axis=1).astype(np.float32)
            acts = self.actor.act(x)
            rec = {}
            for i, ag in enumerate(agents):
                rec[ag] = self.spec.apply(self.team, acts[i], ag, self.n_bases)
            self._prev[:] = acts
        for tr in self.trackers.values():
            tr.start_period()
        if self.keep_history:
            self.history.append({"step": self._calls, "params": rec})

    def record(self) -> dict[str, Any]:
        s = self.checkpoint.summary()
        return {"policy": "rl-params", "checkpoint": self.checkpoint.path,
                "sha256": self.checkpoint.meta["sha256"], "algo": s["algo"],
                "scope": self.scope, "params": list(self.spec.names),
                "alliance": self.team.record()}


class RLTaskParamsPolicy(TeamPolicy):
    """ALLIANCE with per-task parameters chosen on events (``rl-params`` version 2;
    see the module docstring). Built from a checkpoint, or (during training) from
    an ``actor`` (:class:`~alliance_marl.train.nets.RowActor`) and the
    :class:`~alliance_marl.train.task_rl.EventTeam` ``options`` it was trained with."""

    def __init__(self, env: Any, checkpoint: Checkpoint | None = None, *, actor: Any = None,
                 options: Mapping[str, Any] | None = None, allow_other_env: bool = False,
                 trace: bool = False, kernels: str = "auto") -> None:
        from alliance_marl.train.task_rl import EventTeam

        if checkpoint is not None:
            if checkpoint.kind != "rl-params" or checkpoint.algo != "ppo_rows":
                raise ValueError(f"{checkpoint.path}: a {checkpoint.kind!r} {checkpoint.algo!r} "
                                 "checkpoint, expected 'rl-params' with algo 'ppo_rows'")
            _check_env(checkpoint, env, allow_other_env)
            opts = checkpoint.config.get("task_rl")
            if not isinstance(opts, Mapping):
                raise ValueError(f"{checkpoint.path}: config has no 'task_rl' options")
            actor = checkpoint.actor()
            options = opts
        if actor is None or options is None:
            raise ValueError("RLTaskParamsPolicy: pass a checkpoint, or actor= and options=")
        known = ("alliance_kwargs", "max_factor", "max_hold", "base_delay", "per_metre")
        kw = {k: options[k] for k in known if k in options}
        if not isinstance(kw.get("alliance_kwargs", {}), Mapping):
            raise ValueError("rl-params v2: options 'alliance_kwargs' must be a mapping")
        self.checkpoint = checkpoint
        self.events = EventTeam(env, trace=trace, kernels=kernels, **kw)
        lay = self.events.layout
        if hasattr(actor, "with_rows") and getattr(actor, "n_cols", None) == lay.n_cols:
            actor = actor.with_rows(lay.n_rows)  # per-row weights: any slot count
        if (actor.in_dim, actor.out_dim) != (lay.size, lay.n_rows * 3):
            where = checkpoint.path if checkpoint is not None else "actor"
            raise ValueError(f"{where}: network {actor.in_dim} -> {actor.out_dim} does not "
                             f"fit this env's rows ({lay.size} -> {lay.n_rows * 3}): the "
                             f"rows need {lay.n_cols} columns")
        self.actor = actor
        self.possible_agents = list(env.possible_agents)

    def reset(self, seed: int | None = None) -> None:
        self.events.reset(seed)

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        ev = self.events
        flags = ev.observe(observations)
        if flags.any():
            who = np.flatnonzero(flags).tolist()
            X = ev.inputs(observations, flags, who)
            acts = self.actor.act(X[who])
            for i, a in zip(who, acts, strict=True):
                ev.apply(i, a)
        return ev.act(observations)

    def record(self) -> dict[str, Any]:
        rec = {"policy": "rl-params", "version": 2,
               "options": {k: v for k, v in self.events.options.items()},
               "decisions": self.events.decisions, "alliance": self.events.team.record()}
        if self.checkpoint is not None:
            rec.update(checkpoint=self.checkpoint.path,
                       sha256=self.checkpoint.meta["sha256"], algo=self.checkpoint.algo)
        return rec


class MarlPolicy(TeamPolicy):
    """End-to-end shared-parameter policy (see the module docstring)."""

    def __init__(self, env: Any, checkpoint: Checkpoint, *, allow_other_env: bool = False
                 ) -> None:
        from alliance_marl.policies.alliance.policy import robot_index
        from alliance_marl.train.marl_env import MarlEncoder, TargetHold, encoder_layout

        if checkpoint.kind != "marl":
            raise ValueError(f"{checkpoint.path} is a {checkpoint.kind!r} checkpoint, "
                             "expected 'marl'")
        _check_env(checkpoint, env, allow_other_env)
        self.checkpoint = checkpoint
        self.actor = checkpoint.actor()
        lay = encoder_layout(env)
        if self.actor.in_dim != lay["size"] or self.actor.out_dim != lay["n_targets"]:
            raise ValueError(f"{checkpoint.path}: network {self.actor.in_dim} -> "
                             f"{self.actor.out_dim} does not fit this env's features "
                             f"({lay['size']}) and targets ({lay['n_targets']}); same "
                             "n_task_slots and bases as in training are needed")
        rep = checkpoint.config["marl"].get("action_repeat")
        if isinstance(rep, bool) or not isinstance(rep, int) or not 1 <= rep <= 10_000:
            raise ValueError(f"{checkpoint.path}: action_repeat = {rep!r}: expected an "
                             "integer in [1, 10000]")
        self.action_repeat = rep
        self.commit = bool(checkpoint.config["marl"].get("commit", False))
        self.possible_agents = list(env.possible_agents)
        self.encoders = {a: MarlEncoder(robot_index(a, i), env)
                         for i, a in enumerate(self.possible_agents)}
        self.holds = {a: TargetHold(lay["n_slots"]) for a in self.possible_agents}
        self._calls = 0

    def reset(self, seed: int | None = None) -> None:
        for e in self.encoders.values():
            e.reset()
        for h in self.holds.values():
            h.kind, h.ref = 0, -1
        self._calls = 0

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        agents = [a for a in self.possible_agents if a in observations]
        x = np.stack([self.encoders[a].encode(observations[a]) for a in agents])
        if self._calls % self.action_repeat == 0:
            masks = np.stack([self.holds[a].decision_mask(observations[a], self.commit)
                              for a in agents]).astype(bool)
            choice = self.actor.act(x, masks)
            for a, c in zip(agents, choice.tolist(), strict=True):
                self.holds[a].choose(int(c), observations[a])
        self._calls += 1
        return {a: self.holds[a].action(observations[a]) for a in agents}

    def record(self) -> dict[str, Any]:
        return {"policy": "marl", "checkpoint": self.checkpoint.path,
                "sha256": self.checkpoint.meta["sha256"], "algo": self.checkpoint.algo,
                "action_repeat": self.action_repeat, "commit": self.commit}


class SetPolicy(TeamPolicy):
    """A MAPPO / IPPO actor on events (see the module docstring)."""

    def __init__(self, env: Any, checkpoint: Checkpoint, *, allow_other_env: bool = False
                 ) -> None:
        from alliance_marl.train.events import RobotEvents, team_layout

        if checkpoint.kind not in ("mappo", "ippo"):
            raise ValueError(f"{checkpoint.path} is a {checkpoint.kind!r} checkpoint, "
                             "expected 'mappo' or 'ippo'")
        _check_env(checkpoint, env, allow_other_env)
        self.checkpoint = checkpoint
        self.actor = checkpoint.actor()
        settings = checkpoint.config.get("mappo", {})
        tau, idle = settings.get("tau"), settings.get("idle_period")
        for name, v in (("tau", tau), ("idle_period", idle)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 1e4:
                raise ValueError(f"{checkpoint.path}: {name} = {v!r}: expected a number "
                                 "in (0, 10000]")
        self.possible_agents = list(env.possible_agents)
        self.team = RobotEvents(team_layout(env), 1, tau=float(tau), idle_period=float(idle))
        self._start = True

    def reset(self, seed: int | None = None) -> None:
        self.team.reset()
        self._start = True

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        agents = self.possible_agents
        if any(a not in observations for a in agents):
            missing = [a for a in agents if a not in observations]
            raise ValueError(f"{self.checkpoint.kind}: observations lack agents {missing}")
        obs = self.team.stack(observations, agents)
        acts, _ = self.team.decide(obs, self.actor, np.array([self._start]))
        self._start = False
        acts = acts[0]
        return {a: int(acts[k]) for k, a in enumerate(agents)}

    def record(self) -> dict[str, Any]:
        return {"policy": self.checkpoint.kind, "checkpoint": self.checkpoint.path,
                "sha256": self.checkpoint.meta["sha256"], "algo": self.checkpoint.algo,
                "tau": self.team.tau, "idle_period": self.team.idle_period}

    def batch_key(self) -> tuple:
        """Set policies with equal keys (the same actor weights, event settings and env
        layout) act together in a
        :class:`~alliance_marl.policies.batched.BatchedTeamPolicy`, as one
        :class:`SetPolicyBatch` (:meth:`batched`)."""
        lay = self.team.layout
        return ("set", self.checkpoint.meta["sha256"], self.team.tau, self.team.idle_period,
                tuple((k, v) for k, v in sorted(lay.items()) if k != "field"),
                lay.get("field"))

    @staticmethod
    def batched(policies: Sequence[SetPolicy]) -> SetPolicyBatch:
        """One :class:`SetPolicyBatch` for ``policies`` (equal :meth:`batch_key`)."""
        return SetPolicyBatch(policies)


class SetPolicyBatch:
    """The set policies of several envs of a batch, as one: one
    :class:`~alliance_marl.train.events.RobotEvents` over their ``(n, R)`` rows (its
    events, holds and inbox memory are elementwise, row by row), deciding with
    ``RobotEvents.decide(by_env=True)``: the actor runs env by env on that env's
    deciding robots, the rows it gets alone. Each env plays the episode
    its policy plays alone; the members' own event state is not used."""

    def __init__(self, policies: Sequence[SetPolicy]) -> None:
        from alliance_marl.train.events import RobotEvents

        keys = {p.batch_key() for p in policies}
        if len(keys) != 1:
            raise ValueError("SetPolicyBatch: the policies differ in checkpoint, event "
                             "settings or env layout")
        first = policies[0]
        self.actor = first.actor
        self.team = RobotEvents(first.team.layout, len(policies), tau=first.team.tau,
                                idle_period=first.team.idle_period)

    def act(self, obs: Mapping[str, np.ndarray], episode_start: np.ndarray,
            skip: np.ndarray) -> np.ndarray:
        """``(n, R)`` actions for the members' rows ``obs`` (vector-env arrays);
        ``episode_start`` ``(n,)`` forgets those envs first, ``skip`` ``(n,)``: envs
        whose robots do not decide (their actions are to be ignored)."""
        return self.team.decide(obs, self.actor, episode_start, skip=skip, by_env=True)[0]


def _mappo(env: Any, path: str | None = None, **kw: Any) -> SetPolicy:
    return SetPolicy(env, load_checkpoint(path or default_checkpoint("mappo", env),
                                          kind="mappo"), **kw)


def _ippo(env: Any, path: str | None = None, **kw: Any) -> SetPolicy:
    return SetPolicy(env, load_checkpoint(path or default_checkpoint("ippo", env),
                                          kind="ippo"), **kw)


def _rl_params(env: Any, path: str | None = None, **kw: Any) -> TeamPolicy:
    ck = load_checkpoint(path or default_checkpoint("rl-params", env), kind="rl-params")
    if ck.algo == "ppo_rows":
        return RLTaskParamsPolicy(env, ck, **kw)
    return RLParamsPolicy(env, ck, **kw)


def _rl_params_literal(env: Any, path: str | None = None, **kw: Any) -> TeamPolicy:
    """``rl-params`` version 2 trained under ALLIANCE's literal reading
    (``reset_while_active=True``); by default the shipped file."""
    return _rl_params(env, path or default_checkpoint("rl-params-literal", env), **kw)


def _marl(env: Any, path: str | None = None, **kw: Any) -> MarlPolicy:
    ck = load_checkpoint(path or default_checkpoint("marl", env), kind="marl")
    return MarlPolicy(env, ck, **kw)


def _tuned(env: Any, path: str | None = None, **kw: Any) -> TeamPolicy:
    from alliance_marl.policies.registry import make_policy
    from alliance_marl.train.static_tuning import tuned_alliance_kwargs

    return make_policy("alliance", env,
                       **{**tuned_alliance_kwargs(path or default_checkpoint("tuned", env)),
                          **kw})


def _es_params(env: Any, path: str | None = None, function: Mapping[str, Any] | None = None,
               **kw: Any) -> TeamPolicy:
    """ALLIANCE with the task parameter function of an ``es-params`` file (or, during
    training, the candidate ``function`` given as a dict)."""
    from alliance_marl.policies.alliance.policy import AlliancePolicy
    from alliance_marl.policies.alliance.task_params import LinearTaskParams, TaskParamBounds
    from alliance_marl.train.es_params import ES_ALLIANCE_KWARGS, load_es

    if function is not None:
        if path is not None:
            raise ValueError("es-params: pass a file (es-params:PATH) or function=, not both")
        fn, akw, bounds = LinearTaskParams.from_dict(function), dict(ES_ALLIANCE_KWARGS), {}
    else:
        art = load_es(path or default_checkpoint("es-params", env))
        fn, akw = LinearTaskParams.from_dict(art["function"]), dict(art["alliance_kwargs"])
        bounds = art.get("bounds", {})
    return AlliancePolicy.from_env(env, task_params=fn, task_bounds=TaskParamBounds(**bounds),
                                   **{**akw, **kw})


FACTORIES: dict[str, Callable[..., TeamPolicy]] = {
    "rl-params": _rl_params, "rl-params-literal": _rl_params_literal, "marl": _marl,
    "tuned": _tuned, "es-params": _es_params, "mappo": _mappo, "ippo": _ippo}
"""``factory(env, path=None, **kw)`` by registry name. Each is declared as an entry
point of the group ``alliance_marl.policies`` in ``setup.cfg``, through which the
registry (:mod:`alliance_marl.policies.registry`, which does not import this package)
finds them and imports this module when one is first made; it passes ``path`` for
names written ``rl-params:PATH`` / ``marl:PATH`` / ``tuned:PATH``."""
