"""ALLIANCE (Parker 1998) as arrays: parameters, motivations, behaviours, controller.

Modules: :mod:`.params` (parameter provider), :mod:`.options` (ambiguity options),
:mod:`.attempts` (monitored task attempts), :mod:`.motivation` (motivational
behaviours of one robot), :mod:`.behaviours` (Arbiter and Bug0 for velocity mode),
:mod:`.controller` (one robot), :mod:`.policy` (the team), :mod:`.task_params`
(per-(robot, task) parameters computed from the robot's own observation); the
compiled step of a task-mode controller in :mod:`.kernel` and :mod:`.compiled`, and
:mod:`.changes` (the count of changes that a batch of compiled controllers checks).
"""

from alliance_marl.policies.alliance.attempts import AttemptLog, TaskAttempt, TaskKey
from alliance_marl.policies.alliance.behaviours import (
    Arbiter,
    Avoid,
    Behaviour,
    NavigateSafely,
    RobotGeometry,
    list_behaviours,
    make_behaviour,
    register_behaviour,
)
from alliance_marl.policies.alliance.controller import AllianceController
from alliance_marl.policies.alliance.motivation import Motivation
from alliance_marl.policies.alliance.options import AllianceOptions
from alliance_marl.policies.alliance.params import DEFAULTS, AllianceParams
from alliance_marl.policies.alliance.policy import AlliancePolicy
from alliance_marl.policies.alliance.task_params import (
    TASK_FEATURES,
    LinearTaskParams,
    TaskFeatures,
    TaskParamBounds,
    eta_rule,
)

__all__ = [
    "AllianceController", "AllianceOptions", "AllianceParams", "AlliancePolicy", "Arbiter",
    "AttemptLog", "Avoid", "Behaviour", "DEFAULTS", "Motivation", "NavigateSafely",
    "RobotGeometry", "TaskAttempt", "TaskKey", "list_behaviours", "make_behaviour",
    "register_behaviour", "TASK_FEATURES", "LinearTaskParams", "TaskFeatures",
    "TaskParamBounds", "eta_rule",
]
