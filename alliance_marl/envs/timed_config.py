"""Validated, frozen configuration and named presets of ``timed_tasks_v0``.

Units in the field comments: ``[s]`` seconds, ``[m]`` metres. Like
:mod:`alliance_marl.envs.config`, ``__post_init__`` rejects bad values with a message
naming the field, the value and what was expected; unknown keys are errors. The
generic helpers of that module work on this config too: ``with_overrides(cfg,
loss_prob=0.3)``, ``to_dict``, ``from_dict``, ``to_yaml`` / ``from_yaml`` (the type
name ``TimedTasksConfig`` is registered there).

Presets (:ref:`model §5.2 <model-5-2>`; each is a plain :class:`TimedTasksConfig`,
override anything):

================ ==============================================================
name             what it is
================ ==============================================================
thesis-1         experiment 1: 20 tasks at the start, gaps U(0, 1 s); 3 robots
                 (the thesis ran ``n_robots`` = 1..10).
thesis-2         experiment 2: 3 robots, 100 tasks in groups of 9 with 80 s
                 pauses (the thesis ran ``n_tasks`` = 10..100).
thesis-3-base    experiment 3 baseline: 3 robots, 20 tasks as in thesis-1.
thesis-3-fail    as thesis-3-base; robot 2 fails silently after 10 completed tasks.
thesis-3-join    as thesis-3-base; robot 2 joins after 10 completed tasks (it learns
                 the outstanding tasks from the task board's beacons,
                 :ref:`model §8.2 <model-8-2>`).
================ ==============================================================

Every preset uses ``work_model="plain"``; pass ``work_model="thesis"`` for the
thesis-compatible DefaultBehavior1/2 model (the eval suite runs both).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from alliance_marl.envs.config import (
    INVALID_ACTION_MODES,
    ConfigError,
    FaultConfig,
    RadioConfig,
    UnknownName,
    _check_choice,
    _check_int,
    _check_kernels,
    _check_per_robot,
    _check_real,
    _fail,
    _nested_tuple,
    check_memory,
    did_you_mean,
    from_dict,
    register_config_type,
)

__all__ = ["TimedRewardConfig", "TimedTasksConfig", "TIMED_PRESETS", "timed_preset"]

SCHEDULES = ("start_gaps", "groups", "list")
WORK_MODELS = ("plain", "thesis")


@dataclass(frozen=True)
class TimedRewardConfig:
    """Weights of the timed-task reward; each named term appears in ``info``."""

    task_completed: float = 1.0
    """Reward per completed task."""
    task_wait: float = -0.01
    """Reward per task-second waiting (published, not completed), summed over tasks."""
    shared: bool = True
    """True: every robot receives the team reward. False: ``task_completed`` goes to
    the robot that completed the task; the waiting term is split evenly."""

    def __post_init__(self) -> None:
        if not isinstance(self.shared, bool):
            _fail("reward", "shared", self.shared, "true or false")
        for name in ("task_completed", "task_wait"):
            _check_real("reward", name, getattr(self, name))


_SECTIONS: dict[str, type] = {"radio": RadioConfig, "faults": FaultConfig,
                              "reward": TimedRewardConfig}


@dataclass(frozen=True)
class TimedTasksConfig:
    """Configuration of ``timed_tasks_v0`` (:ref:`model §5 <model-5>`). Units in brackets."""

    # ---- team and tasks
    n_robots: int = 3
    """Robots (agents), including any that join later."""
    n_tasks: int = 20
    """Tasks of the mission (with ``schedule="list"``: ``len(publish_times)``)."""
    schedule: str = "start_gaps"
    """Publication schedule: ``"start_gaps"`` (first task at 0 s, then gaps
    U(0, ``max_gap``); experiment 1), ``"groups"`` (groups of ``group_size`` with gaps
    U(0, ``max_gap``) inside a group and exactly ``group_pause`` between the last task
    of a group and the first of the next; experiment 2) or ``"list"``
    (``publish_times``). Times are drawn at reset from the env seed; a task is
    published at the first env step at or after its time."""
    max_gap: float = 1.0
    """Largest random gap between consecutive publications [s]."""
    group_size: int = 9
    """Tasks per group (``schedule="groups"``)."""
    group_pause: float = 80.0
    """Pause between groups [s] (``schedule="groups"``)."""
    publish_times: tuple[float, ...] = ()
    """Explicit publication times [s] (``schedule="list"`` only; sorted, task ids in
    publication order)."""
    work_time: float | tuple[float, ...] = 5.0
    """Active work a task needs from one robot [s], per robot (thesis
    ``TIEMPO_TERMINAR_TAREA_DEFAULT_1`` = 5 s)."""
    work_model: str = "plain"
    """``"plain"``: work accumulates every step the task is the active robot's target.
    ``"thesis"``: the DefaultBehavior1/2 iteration windows of :ref:`model §5.1 <model-5-1>` (see
    :mod:`alliance_marl.envs.core.timed`)."""
    thesis_period: int = 50
    """Thesis model: iteration cycle length [env steps] (``iter % 50``)."""
    thesis_b1_start: int = 10
    """Thesis model: DefaultBehavior1 controls from this cycle index; before it nobody
    does and the sensory feedback is 0."""
    thesis_b2_start: int = 40
    """Thesis model: DefaultBehavior2 controls from this cycle index to the cycle end."""
    thesis_min_b1_iterations: int = 30
    """Thesis model: a task finishes only after more than this many active
    DefaultBehavior1 iterations (and ``work_time`` of work)."""
    thesis_first_iteration: int = 0
    """Thesis model: iteration index on the step a robot first activates a task. The
    thesis does not say; 0 (literal: nobody in control and feedback 0 for the next
    ``thesis_b1_start`` steps) or ``thesis_b1_start`` (DefaultBehavior1 at once)."""
    thesis_feedback_gaps: bool = True
    """Thesis model: the task's sensory feedback (its ``action_mask`` entry) is 0 on the
    steps nobody is in control (cycle index below ``thesis_b1_start``), which resets
    the robot's motivation, as the thesis observed. False is an ablation: the feedback
    stays 1, the robot may hold the task through those steps (no work accrues)."""
    # ---- simulation
    dt: float = 0.1
    """Env step = arbitration period [s] (thesis ``REFRESH_RATE``)."""
    max_time: float = 1200.0
    """Truncation time [s]."""
    n_task_slots: int | None = None
    """Known-task slots per observation (and task actions); ``None`` = ``n_tasks``.
    With fewer slots than known tasks a robot sees the oldest (lowest ids)."""
    broadcast_period: float | tuple[float, ...] | None = None
    """Broadcast period ρ [s], per robot. ``None``: each robot draws its period from
    ``U(broadcast_period_min, broadcast_period_max)`` at reset (seeded), which breaks
    the symmetry between identical robots (:ref:`model §2.5 <model-2-5>`)."""
    broadcast_period_min: float = 0.2
    """Lower bound of the drawn broadcast period [s]."""
    broadcast_period_max: float = 0.4
    """Upper bound of the drawn broadcast period [s]."""
    robot_positions: tuple[tuple[float, float], ...] | None = None
    """Fixed robot positions [m], only used by ``radio.comm_range``; ``None`` = every
    robot at the task board."""
    board_position: tuple[float, float] = (0.0, 0.0)
    """Position of the task-board node that announces tasks [m]."""
    kernels: str = "auto"
    """How the step's kernels (the world step and observation arrays) run: compiled by
    numba (``"auto"``, the default, or ``"numba"``: the same) or as the Python functions
    (``"python"``, for debugging; bit-identical trajectories). See
    :mod:`alliance_marl.envs.core.kernels`."""
    render_mode: str | None = None
    """``None`` or ``"rgb_array"`` (a Gantt chart of the mission)."""
    invalid_action: str = "ignore"
    """An action outside the agent's ``action_mask`` is treated as idle and marked
    ``infos[agent]["invalid_action"] = True``; ``"warn"`` also warns once per episode,
    ``"raise"`` raises ``InvalidActionError`` instead of stepping."""
    # ---- sections
    radio: RadioConfig = field(default_factory=RadioConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    reward: TimedRewardConfig = field(default_factory=TimedRewardConfig)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        s = "timed"
        for name in ("work_time", "broadcast_period", "publish_times", "robot_positions",
                     "board_position"):
            object.__setattr__(self, name, _nested_tuple(getattr(self, name)))
        _coerce_sections(self)
        _check_int(s, "n_robots", self.n_robots, lo=1)
        _check_int(s, "n_tasks", self.n_tasks, lo=1)
        _check_choice(s, "schedule", self.schedule, SCHEDULES)
        _check_real(s, "max_gap", self.max_gap, lo=0.0)
        _check_int(s, "group_size", self.group_size, lo=1)
        _check_real(s, "group_pause", self.group_pause, lo=0.0)
        if not isinstance(self.publish_times, tuple):
            _fail(s, "publish_times", self.publish_times, "a sequence of times [s]")
        for i, v in enumerate(self.publish_times):
            _check_real(s, f"publish_times[{i}]", v, lo=0.0)
        if self.schedule == "list":
            if len(self.publish_times) != self.n_tasks:
                _fail(s, "publish_times", self.publish_times,
                      f"n_tasks={self.n_tasks} times (schedule='list')")
        elif self.publish_times:
            _fail(s, "publish_times", self.publish_times,
                  f"empty unless schedule='list' (schedule={self.schedule!r})")
        n = self.n_robots
        _check_per_robot(s, "work_time", self.work_time, n, lo=0.0, lo_open=True)
        _check_choice(s, "work_model", self.work_model, WORK_MODELS)
        _check_int(s, "thesis_period", self.thesis_period, lo=1)
        _check_int(s, "thesis_b1_start", self.thesis_b1_start, lo=0)
        _check_int(s, "thesis_b2_start", self.thesis_b2_start, lo=self.thesis_b1_start + 1)
        if self.thesis_b2_start > self.thesis_period:
            _fail(s, "thesis_b2_start", self.thesis_b2_start,
                  f"<= thesis_period={self.thesis_period}")
        _check_int(s, "thesis_min_b1_iterations", self.thesis_min_b1_iterations, lo=0)
        _check_int(s, "thesis_first_iteration", self.thesis_first_iteration, lo=0)
        if self.thesis_first_iteration >= self.thesis_period:
            _fail(s, "thesis_first_iteration", self.thesis_first_iteration,
                  f"< thesis_period={self.thesis_period}")
        if not isinstance(self.thesis_feedback_gaps, bool):
            _fail(s, "thesis_feedback_gaps", self.thesis_feedback_gaps, "true or false")
        _check_real(s, "dt", self.dt, lo=0.0, lo_open=True)
        _check_real(s, "max_time", self.max_time, lo=self.dt)
        _check_kernels(s, self.kernels)
        if self.n_task_slots is not None:
            _check_int(s, "n_task_slots", self.n_task_slots, lo=1)
        slots = self.n_tasks if self.n_task_slots is None else self.n_task_slots
        check_memory(s, {"observations": 4.0 * 2 * n * (8 * slots + 7 * 4 * n + 32),
                         "tasks": 8.0 * 16 * self.n_tasks,
                         "controllers": 8.0 * 4 * n * n * self.n_tasks})
        _check_real(s, "broadcast_period_min", self.broadcast_period_min, lo=0.0, lo_open=True)
        _check_real(s, "broadcast_period_max", self.broadcast_period_max,
                    lo=self.broadcast_period_min)
        if self.broadcast_period is not None:
            _check_per_robot(s, "broadcast_period", self.broadcast_period, n, lo=0.0,
                             lo_open=True)
        if self.robot_positions is not None:
            rp = self.robot_positions
            if not isinstance(rp, tuple) or len(rp) != n or any(
                    not isinstance(p, tuple) or len(p) != 2 for p in rp):
                _fail(s, "robot_positions", rp, f"n_robots={n} (x, y) pairs [m]")
            for i, p in enumerate(rp):
                for c, v in zip("xy", p, strict=True):
                    _check_real(s, f"robot_positions[{i}].{c}", v)
        bp = self.board_position
        if not isinstance(bp, tuple) or len(bp) != 2:
            _fail(s, "board_position", bp, "an (x, y) pair [m]")
        for c, v in zip("xy", bp, strict=True):
            _check_real(s, f"board_position.{c}", v)
        _check_choice(s, "render_mode", self.render_mode, (None, "rgb_array"))
        _check_choice(s, "invalid_action", self.invalid_action, INVALID_ACTION_MODES)
        for i, ev in enumerate(self.faults.events):
            if ev.robot >= n:
                _fail("faults", f"events[{i}].robot", ev.robot,
                      f"a robot index < n_robots={n}")

    # ------------------------------------------------------------------ derived
    @property
    def task_slots(self) -> int:
        """Resolved number of task slots (``n_task_slots`` or ``n_tasks``)."""
        return self.n_tasks if self.n_task_slots is None else self.n_task_slots

    @property
    def n_targets(self) -> int:
        """Size of the ``Discrete`` action space: idle + one per task slot."""
        return 1 + self.task_slots

    @property
    def n_bases(self) -> int:
        """No bases in this env (for code shared with the orchard)."""
        return 0

    @property
    def action_mode(self) -> str:
        """Always ``"task"`` (no navigation)."""
        return "task"


register_config_type(TimedTasksConfig)


def _coerce_sections(cfg: TimedTasksConfig) -> None:
    for name, typ in _SECTIONS.items():
        val = getattr(cfg, name)
        if isinstance(val, typ):
            continue
        if name == "faults" and isinstance(val, (list, tuple)):
            object.__setattr__(cfg, name, FaultConfig(events=tuple(val)))
        elif isinstance(val, Mapping):
            object.__setattr__(cfg, name, from_dict(typ, val, section=name))
        else:
            raise ConfigError(f"{name} = {val!r}: expected a mapping or {typ.__name__}")


# --------------------------------------------------------------------------- presets

_EXP1 = TimedTasksConfig(n_robots=3, n_tasks=20, schedule="start_gaps", max_gap=1.0,
                         max_time=1200.0)

TIMED_PRESETS: dict[str, TimedTasksConfig] = {
    "thesis-1": _EXP1,
    "thesis-2": TimedTasksConfig(n_robots=3, n_tasks=100, schedule="groups", group_size=9,
                                 group_pause=80.0, max_gap=1.0, max_time=3600.0),
    "thesis-3-base": _EXP1,
    "thesis-3-fail": TimedTasksConfig(
        n_robots=3, n_tasks=20, max_gap=1.0, max_time=1200.0,
        faults=({"kind": "fail", "robot": 2, "after_tasks": 10},)),
    "thesis-3-join": TimedTasksConfig(
        n_robots=3, n_tasks=20, max_gap=1.0, max_time=1200.0,
        faults=({"kind": "join", "robot": 2, "after_tasks": 10},)),
}


def timed_preset(name: str) -> TimedTasksConfig:
    """The preset called ``name`` (see the module docstring)."""
    try:
        return TIMED_PRESETS[name]
    except KeyError:
        raise UnknownName(f"unknown timed_tasks preset {name!r}"
                          f"{did_you_mean(name, TIMED_PRESETS)}; available: "
                          f"{sorted(TIMED_PRESETS)}") from None
