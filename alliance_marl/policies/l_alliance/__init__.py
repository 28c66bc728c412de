"""L-ALLIANCE (Parker 1997, 2000; :ref:`model §3 <model-3>`): ALLIANCE whose φ, δ_slow,
δ_fast and ψ follow from monitored task times.

Usage::

    from alliance_marl.policies.l_alliance import LAlliancePolicy, learn_over_missions
    stats = learn_over_missions(lambda: orchard_v0.parallel_env(config=cfg), 3, seed=1000)
    policy = LAlliancePolicy.from_env(env, stats=stats)      # or stats="learned.json"
    policy.save("learned.json"); policy.stats()               # plain dicts
    make_policy("l-alliance", env, learn_missions=3, learn_seed=1000)  # same, by name

Modules: :mod:`.classes` (task classes: which monitor an attempt goes to),
:mod:`.monitor` (task-time windows and how attempts count), :mod:`.settings`
(options and the δ_fast formula), :mod:`.learner` (the parameter updates of
:ref:`model §3.2 <model-3-2>`,
categories, phases; one per robot), :mod:`.regression` (the distance-aware
estimator: each robot's task time fitted per basket), :mod:`.persistence`
(JSON save/load with validation), :mod:`.policy` (team policy, learning helper,
registry factory).
"""

from alliance_marl.policies.l_alliance.classes import (
    DistanceBands,
    SingleClass,
    TaskInfo,
    default_classifier,
)
from alliance_marl.policies.l_alliance.learner import (
    LAllianceSettings,
    RobotLearner,
    delta_fast_rate,
    fast_delay,
)
from alliance_marl.policies.l_alliance.monitor import PerformanceMonitor, task_time
from alliance_marl.policies.l_alliance.persistence import (
    StatsFormatError,
    load_stats,
    save_stats,
    validate_stats,
)
from alliance_marl.policies.l_alliance.policy import (
    L_ALLIANCE_PRESET,
    LAlliancePolicy,
    env_from_config,
    learn_over_missions,
    make_l_alliance,
)

__all__ = [
    "DistanceBands", "LAlliancePolicy", "LAllianceSettings", "L_ALLIANCE_PRESET",
    "PerformanceMonitor", "RobotLearner", "SingleClass", "StatsFormatError", "TaskInfo",
    "default_classifier", "delta_fast_rate", "env_from_config", "fast_delay",
    "learn_over_missions", "load_stats", "make_l_alliance", "register", "save_stats",
    "task_time", "validate_stats",
]


def register() -> None:
    """Kept for compatibility: :mod:`alliance_marl.policies.registry` registers
    ``"l-alliance"`` (:func:`make_l_alliance`) itself, so this does nothing (and this
    package does not import the registry)."""
