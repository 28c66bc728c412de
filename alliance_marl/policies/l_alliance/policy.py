"""L-ALLIANCE for a whole team: ALLIANCE controllers whose φ, ψ and δ_fast come from
one :class:`~alliance_marl.policies.l_alliance.learner.RobotLearner` per robot.

Each step, every robot's learner reads that robot's observation (task positions
for the classes), then the ALLIANCE controllers act; the learners learn from the
controllers' attempt logs. Nothing else is read: like :class:`AlliancePolicy`,
:meth:`LAlliancePolicy.from_env` uses only the env's public surface.

Knowledge carries across missions: :meth:`~LAlliancePolicy.reset` starts a new
mission but keeps the statistics; :meth:`~LAlliancePolicy.stats` /
:meth:`~LAlliancePolicy.save` export them (plain JSON) and ``from_env(env,
stats=path_or_obj)`` loads them. :func:`learn_over_missions` runs whole missions to
learn (the policy itself never touches an env).
"""

from __future__ import annotations

import copy
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Any

from alliance_marl.policies.alliance.policy import AlliancePolicy
from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.l_alliance.classes import (
    Classifier,
    SingleClass,
    classifier_name,
    default_classifier,
)
from alliance_marl.policies.l_alliance.learner import RobotLearner
from alliance_marl.policies.l_alliance.persistence import (
    FORMAT,
    VERSION,
    StatsFormatError,
    load_stats,
    save_stats,
)
from alliance_marl.policies.l_alliance.regression import (
    RegressionLearner,
    RegressionParams,
    TaskTimeModel,
)
from alliance_marl.policies.l_alliance.settings import LAllianceSettings

__all__ = ["LAlliancePolicy", "learn_over_missions", "make_l_alliance", "L_ALLIANCE_PRESET"]

_SETTING_NAMES = tuple(f.name for f in fields(LAllianceSettings))

L_ALLIANCE_PRESET = {"rate_jitter": 0.3}
"""Defaults of the registered ``l-alliance`` policy, the same as the registered
``alliance`` policy's (per-robot δ factor from the seed,
:ref:`model §2.5 <model-2-5>`: symmetry breaking)."""


class LAlliancePolicy(TeamPolicy):
    """L-ALLIANCE team policy. Build it with :meth:`from_env`."""

    def __init__(self, alliance: AlliancePolicy, learners: Mapping[str, RobotLearner],
                 settings: LAllianceSettings, classifier: Classifier) -> None:
        self.alliance = alliance
        """The underlying :class:`AlliancePolicy` (controllers, parameter providers)."""
        self.learners = dict(learners)
        """``{agent: RobotLearner}``."""
        self.settings = settings
        self.classifier = classifier
        self.possible_agents = list(alliance.possible_agents)
        self.missions = 0
        """Missions started with :meth:`reset`."""

    # ------------------------------------------------------------------ building
    @classmethod
    def from_env(cls, env: Any, *, seed: int | None = None,
                 stats: str | os.PathLike | Mapping[str, Any] | None = None,
                 classifier: Classifier | str | None = None, n_bands: int = 3,
                 **kw: Any) -> LAlliancePolicy:
        """Build from an env's public surface.

        ``stats``: statistics to start from (path or :meth:`stats` object).
        ``classifier``: a callable (:mod:`.classes`), or ``"base"`` (default:
        ``n_bands`` distance bands from the base), ``"robot"`` (bands of the distance
        from the robot) or ``"single"`` (one collection class; default when
        normalising). L-ALLIANCE options: ``mu, min_trials, censored, std_ddof,
        phi_source, min_delay, max_delay, normalise, min_distance, learn``
        (:class:`LAllianceSettings`). Everything else goes to
        :meth:`AlliancePolicy.from_env` (constant parameters used while learning,
        ``theta``, ``lam``, ``tau``, and the ALLIANCE options); ``delta_slow`` is
        derived (θ/φ) and may not be given.
        """
        if kw.get("delta_slow") is not None:
            raise TypeError("LAlliancePolicy.from_env: delta_slow is derived (theta / phi) "
                            "and cannot be set")
        kw.pop("delta_slow", None)
        settings = LAllianceSettings(**{k: kw.pop(k) for k in list(kw) if k in _SETTING_NAMES})
        cfg = env.unwrapped.config
        if classifier is None:
            classifier = "single" if settings.normalise else "base"
        if isinstance(classifier, str):
            if classifier == "single":
                classifier = SingleClass()
            elif classifier in ("base", "robot"):
                classifier = default_classifier(cfg, n_bands, measure=classifier)
            else:
                raise ValueError(f"LAlliancePolicy: classifier = {classifier!r}: expected a "
                                 "callable or 'base', 'robot', 'single'")
        elif not callable(classifier):
            raise TypeError(f"LAlliancePolicy: classifier = {classifier!r}: expected a "
                            "callable(TaskInfo) -> str | None")
        if settings.estimator == "regression":
            alliance, learners = _regression_team(env, seed, settings, kw)
        else:
            alliance = AlliancePolicy.from_env(env, seed=seed, **kw)
            team = [c.index for c in alliance.controllers.values()]
            learners = {a: RobotLearner(c.index, c.params, teammates=team, settings=settings,
                                        classifier=classifier, slot_type=c.slot_type,
                                        n_bases=c.n_bases)
                        for a, c in alliance.controllers.items()}
        pol = cls(alliance, learners, settings, classifier)
        if stats is not None:
            pol.load_stats(stats)
        return pol

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None) -> None:
        """New mission: controllers reset (reseeded with ``seed``), attempt logs and
        per-mission task knowledge cleared; learned statistics kept."""
        for a, lr in self.learners.items():
            lr.new_mission()
            self.alliance.controllers[a].params.attempts.clear()
        self.alliance.reset(seed)
        self.missions += 1

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        learners = self.learners
        for a, o in observations.items():
            learners[a].observe(o)
        actions = self.alliance.act(observations)
        ctrl = self.alliance.controllers
        for a in observations:
            learners[a].after_act(ctrl[a].active_key)
        return actions

    @property
    def controllers(self) -> dict[str, Any]:
        return self.alliance.controllers

    def params(self, agent: str):
        """The parameter provider of ``agent`` (its φ, ψ, δ_fast are the learner's)."""
        return self.alliance.params(agent)

    # ------------------------------------------------------------------ statistics
    def stats(self) -> dict[str, Any]:
        """Learned statistics as plain data (JSON-safe; see :mod:`.persistence`):
        per robot, its monitors (own and heard teammates, per class: trials, counts,
        mean, std, task_time), its phase and its learned parameters per class."""
        robots = {}
        for a, lr in self.learners.items():
            if isinstance(lr, RegressionLearner):
                robots[a] = {"index": lr.index, "phase": lr.phase, "monitors": {},
                             "regression": lr.model.as_dict()}
            else:
                robots[a] = {"index": lr.index, "phase": lr.phase,
                             "monitors": lr.monitor.to_dict(),
                             "classes": lr.class_parameters()}
        return {"format": FORMAT, "version": VERSION,
                "settings": {**self.settings.as_dict(),
                             "classifier": classifier_name(self.classifier)},
                "robots": _plain(robots)}

    def save(self, path: str | os.PathLike) -> None:
        """Write :meth:`stats` as JSON."""
        save_stats(path, self.stats())

    def load_stats(self, stats: str | os.PathLike | Mapping[str, Any]) -> None:
        """Replace the monitors with saved statistics (validated; see
        :mod:`.persistence`). The classifier and normalisation must match; windows
        longer than this policy's ``mu`` keep their last ``mu`` trials; robots absent
        from the file start empty."""
        data = load_stats(stats)
        src = os.fspath(stats) if isinstance(stats, (str, os.PathLike)) else "stats"
        st = data["settings"]
        mine = classifier_name(self.classifier)
        if st["classifier"] != mine:
            raise StatsFormatError(f"{src}: learned with classifier {st['classifier']!r}; "
                                   f"this policy classifies with {mine!r}")
        if st.get("estimator", "class") != self.settings.estimator:
            raise StatsFormatError(f"{src}: learned with estimator = "
                                   f"{st.get('estimator', 'class')!r}; this policy uses "
                                   f"{self.settings.estimator!r}")
        if st["normalise"] != self.settings.normalise:
            raise StatsFormatError(f"{src}: learned with normalise = {st['normalise']!r}; "
                                   f"this policy uses {self.settings.normalise!r}")
        team = {lr.index for lr in self.learners.values()}
        unknown = sorted(set(data["robots"]) - set(self.learners))
        if unknown:
            raise StatsFormatError(f"{src}: statistics for {unknown}, which are not in this "
                                   f"team {self.possible_agents}")
        for a, rob in data["robots"].items():
            lr = self.learners[a]
            if rob["index"] != lr.index:
                raise StatsFormatError(f"{src}: robots.{a}.index = {rob['index']}, but {a} is "
                                       f"robot {lr.index} in this team")
            bad = sorted(int(k) for k in rob["monitors"] if int(k) not in team)
            if bad:
                raise StatsFormatError(f"{src}: robots.{a}.monitors has robot(s) {bad}, not in "
                                       f"this team {sorted(team)}")
        for a, lr in self.learners.items():
            rob = data["robots"].get(a)
            if isinstance(lr, RegressionLearner):
                reg = rob.get("regression", {}) if rob else {}
                lr.model.load(reg.get("trials", []))
                lr.model.load_teammates({int(k): v for k, v in
                                         reg.get("teammate_trials", {}).items()})
                continue
            lr.monitor.clear()
            if rob is None:
                continue
            for k, classes in rob["monitors"].items():
                for c, e in classes.items():
                    lr.monitor.load_entry(int(k), c, e["trials"], e["counts"])

    def clear_stats(self) -> None:
        """Forget everything learned."""
        for lr in self.learners.values():
            if isinstance(lr, RegressionLearner):
                lr.model.load([])
                lr.model.load_teammates({})
            else:
                lr.monitor.clear()

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Per agent: learned parameters per class (see
        :meth:`RobotLearner.class_parameters`) and phase."""
        return {a: {"phase": lr.phase,
                    **({"regression": _plain(lr.model.as_dict())}
                       if isinstance(lr, RegressionLearner)
                       else {"classes": _plain(lr.class_parameters())})}
                for a, lr in self.learners.items()}

    def record(self) -> dict[str, Any]:
        rec = self.alliance.record()
        rec["policy"] = "l-alliance"
        rec["l_alliance"] = {**self.settings.as_dict(),
                             "classifier": classifier_name(self.classifier),
                             "missions": self.missions,
                             "phase": {a: lr.phase for a, lr in self.learners.items()}}
        return rec


def _regression_team(env: Any, seed: int | None, settings: LAllianceSettings,
                     kw: dict[str, Any]) -> tuple[AlliancePolicy, dict[str, RegressionLearner]]:
    """ALLIANCE whose robots each have a :class:`.regression.RegressionParams` task
    parameter function, and the learners that fit them."""
    models = {a: TaskTimeModel(settings.regression_window, settings.min_trials)
              for a in env.possible_agents}
    fns = [RegressionParams(m, settings) for m in models.values()]
    alliance = AlliancePolicy.from_env(env, seed=seed, task_params=fns, **kw)
    learners = {a: RegressionLearner(c.index, c.params, c.task_params, models[a], settings)
                for a, c in alliance.controllers.items()}
    return alliance, learners


def _plain(obj: Any) -> Any:
    """JSON-safe copy: infinities and NaN become None."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# ---------------------------------------------------------------------- learning
def learn_over_missions(env_factory: Callable[[], Any], n_missions: int, seed: int = 0, *,
                        stats: str | os.PathLike | Mapping[str, Any] | None = None,
                        **kw: Any) -> dict[str, Any]:
    """Run ``n_missions`` whole missions with one L-ALLIANCE policy and return its
    learned :meth:`~LAlliancePolicy.stats`.

    ``env_factory()`` builds the env (once; it is reset for every mission); mission
    ``m`` uses seed ``seed + m`` for the env and the policy. ``stats``: start from
    these statistics; ``kw``: :meth:`LAlliancePolicy.from_env` arguments.
    """
    if isinstance(n_missions, bool) or not isinstance(n_missions, int) or n_missions < 0:
        raise ValueError(f"learn_over_missions: n_missions = {n_missions!r}: expected an "
                         "integer >= 0")
    env = env_factory()
    try:
        pol = LAlliancePolicy.from_env(env, stats=stats, **kw)
        for m in range(n_missions):
            pol.reset(seed=seed + m)
            obs, _ = env.reset(seed=seed + m)
            while env.agents:
                obs, *_ = env.step(pol.act(obs))
    finally:
        env.close()
    return pol.stats()


def env_from_config(config: Any) -> Any:
    """A fresh ParallelEnv for a public config (``OrchardConfig`` or
    ``TimedTasksConfig``)."""
    kind = type(config).__name__
    if kind == "OrchardConfig":
        from alliance_marl.envs import orchard_v0

        return orchard_v0.parallel_env(config=config)
    if kind == "TimedTasksConfig":
        from alliance_marl.envs import timed_tasks_v0

        return timed_tasks_v0.parallel_env(config=config)
    raise TypeError(f"cannot build an env for config type {kind}; expected OrchardConfig or "
                    "TimedTasksConfig")


_LEARNED: dict[str, dict[str, Any]] = {}
_LEARNED_MAX = 16


def _learned_stats(config: Any, n: int, seed: int, kw: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`learn_over_missions` on fresh envs from ``config``, memoised per process
    (learning is deterministic for a config, seed and options)."""
    from alliance_marl.envs.config import to_dict

    key = json.dumps([type(config).__name__, to_dict(config), n, seed,
                      sorted((k, repr(v)) for k, v in kw.items())], default=repr)
    if key not in _LEARNED:
        if len(_LEARNED) >= _LEARNED_MAX:
            _LEARNED.pop(next(iter(_LEARNED)))
        _LEARNED[key] = learn_over_missions(lambda: env_from_config(config), n, seed, **kw)
    return copy.deepcopy(_LEARNED[key])


def make_l_alliance(env: Any, *, learn_missions: int = 0, learn_seed: int = 1000,
                    **kw: Any) -> LAlliancePolicy:
    """Registry factory of ``"l-alliance"``: :data:`L_ALLIANCE_PRESET` plus ``kw``.

    ``learn_missions`` > 0: first learn over that many missions (seeds
    ``learn_seed, learn_seed + 1, ...``) on fresh envs built from the public
    ``env.unwrapped.config`` (the evaluated env is not touched), starting from
    ``stats`` if given, and start from what was learned.
    """
    kw = {**L_ALLIANCE_PRESET, **kw}
    if learn_missions:
        learn_kw = {k: v for k, v in kw.items() if k != "seed"}
        kw["stats"] = _learned_stats(env.unwrapped.config, int(learn_missions),
                                     int(learn_seed), learn_kw)
    return LAlliancePolicy.from_env(env, **kw)
