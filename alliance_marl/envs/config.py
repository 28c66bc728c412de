"""Validated, frozen configuration for the orchard and timed-task environments.

Every simulation parameter lives here, with its unit in the field comment:
``[m]`` metres, ``[s]`` seconds, ``[rad]`` radians, ``[apples]`` load units.
Configs are frozen dataclasses; ``__post_init__`` rejects bad values with a message
that names the field, the value and what was expected. Unknown keys are errors.

Per-robot fields (``v_max``, ``capacity``, ``threshold``, ...) accept a scalar (the
same for every robot) or a sequence with one entry per robot, for heterogeneous
teams.

``with_overrides(cfg, **kw)`` applies overrides by field name; a name may refer to a
field of a nested section (``loss_prob`` is ``radio.loss_prob``) as long as it is
unambiguous. ``to_dict`` / ``from_dict`` / ``to_yaml`` / ``from_yaml`` round-trip
(YAML is read with ``yaml.safe_load``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = [
    "ConfigError",
    "RadioConfig",
    "FaultEvent",
    "FaultConfig",
    "RewardConfig",
    "OrchardConfig",
    "with_overrides",
    "to_dict",
    "from_dict",
    "to_yaml",
    "from_yaml",
    "per_robot",
]


INVALID_ACTION_MODES = ("ignore", "warn", "raise")
"""Values of ``invalid_action`` (what an env does with a masked action; see
:class:`alliance_marl.envs.spaces.MaskFeedback`)."""


def did_you_mean(name: str, choices: Any) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or ``""``."""
    import difflib

    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class UnknownName(KeyError, ValueError):
    """An unknown preset or policy name (a ``KeyError`` and a ``ValueError``, as these
    were before); ``str()`` is the plain message."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class ConfigError(ValueError):
    """A configuration value or key is invalid. The message names the field."""


# --------------------------------------------------------------------------- helpers


def _fail(section: str, name: str, value: Any, expected: str) -> None:
    raise ConfigError(f"{section}.{name} = {value!r}: expected {expected}")


def _check_real(section: str, name: str, value: Any, *, lo: float | None = None,
                hi: float | None = None, lo_open: bool = False, allow_inf: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        _fail(section, name, value, "a number")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        _fail(section, name, value, "a finite number")
    if lo is not None and (v < lo or (lo_open and v <= lo)):
        _fail(section, name, value, f"a number {'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        _fail(section, name, value, f"a number <= {hi}")


SIZE_LIMITS: dict[str, int] = {
    "inbox_size": 4096, "n_task_slots": 1024, "n_rays": 1024, "n_robots": 256,
    "n_rows": 1000, "trees_per_row": 1000, "n_pickers": 10_000,
    "baskets_per_picker": 10_000, "schedule": 100_000, "n_tasks": 100_000,
}
"""Upper bounds of the sizes a config may ask for: observation arrays, buffers and
loops scale with them, so an absurd value would exhaust memory or time instead of
failing. On top, a whole orchard config is refused when :func:`estimate_bytes` is
above :data:`MAX_CONFIG_MB` (raised with ``$ALLIANCE_MARL_MAX_CONFIG_MB``)."""


MEMORY_ENV = "ALLIANCE_MARL_MAX_CONFIG_MB"
"""Environment variable raising (or lowering) :data:`MAX_CONFIG_MB`."""
MAX_CONFIG_MB = 2048
"""Largest estimated memory of an orchard config [MiB] (:func:`estimate_bytes`)."""


def max_config_bytes() -> int:
    """The memory limit of a config [bytes]: :data:`MAX_CONFIG_MB`, or
    ``$ALLIANCE_MARL_MAX_CONFIG_MB``."""
    raw = os.environ.get(MEMORY_ENV)
    if raw is None:
        return MAX_CONFIG_MB * 2**20
    try:
        mb = float(raw)
    except ValueError:
        raise ConfigError(f"${MEMORY_ENV} = {raw!r}: expected a number of MiB") from None
    if not mb > 0:
        raise ConfigError(f"${MEMORY_ENV} = {raw!r}: expected a number of MiB > 0")
    return int(mb * 2**20)


def check_memory(section: str, terms: dict[str, float]) -> None:
    """Refuse a config whose estimated memory (``terms`` [bytes] by what allocates
    it) is above :func:`max_config_bytes`."""
    need, limit = sum(terms.values()), max_config_bytes()
    if need > limit:
        parts = ", ".join(f"{k} {v / 2**20:.1f}" for k, v in terms.items())
        raise ConfigError(f"{section}: this config needs about {need / 2**20:.0f} MiB "
                          f"(estimate in MiB: {parts}), above the limit of "
                          f"{limit / 2**20:.0f} MiB; shrink it, or raise the limit with "
                          f"the environment variable {MEMORY_ENV}")


def estimate_bytes(cfg: Any) -> int:
    """An upper estimate of what an orchard config makes the env and an ALLIANCE team
    allocate [bytes]: per-step observations (float32), the radio's in-flight
    messages and per-link states, the task table, and the per-task, per-robot arrays
    of the robots' controllers. Used to refuse a config before it is built."""
    return int(sum(_memory(cfg).values()))


def _memory(cfg: Any) -> dict[str, float]:
    n = int(cfg.n_robots)
    slots, inbox, rays = int(cfg.n_task_slots), int(cfg.radio.inbox_size), int(cfg.n_rays)
    bases = len(cfg.bases) if cfg.bases else 1
    tasks = int(cfg.n_pickers) * int(cfg.baskets_per_picker) + len(cfg.schedule)
    nodes = n + int(cfg.n_pickers)
    obs = 16 + rays + 8 * slots + 3 * bases + 7 * inbox + 2 + slots + bases
    return {"observations": 4.0 * n * obs * 2,  # this step's and the previous one
            "radio": 8.0 * 8 * nodes * n * 4 + 8.0 * nodes * nodes,
            "tasks": 8.0 * 24 * tasks,
            "controllers": 8.0 * 4 * n * n * max(tasks, slots)}


def _check_int(section: str, name: str, value: Any, *, lo: int | None = None,
               hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        _fail(section, name, value, "an integer")
    hi = SIZE_LIMITS.get(name) if hi is None else hi
    if lo is not None and value < lo:
        _fail(section, name, value, f"an integer >= {lo}")
    if hi is not None and value > hi:
        _fail(section, name, value,
              f"an integer between {lo if lo is not None else '-inf'} and {hi}")


def _check_kernels(section: str, value: Any) -> None:
    """``kernels``: one of numba / auto (the same) / python."""
    if value == "numpy":
        _fail(section, "kernels", value,
              "'numba' or 'python': the kernels are the envs' only implementation; "
              "'python' runs them uncompiled")
    _check_choice(section, "kernels", value, ("numba", "auto", "python"))


def _check_choice(section: str, name: str, value: Any, choices: Sequence[str]) -> None:
    if value not in choices:
        _fail(section, name, value, f"one of {list(choices)}")


def _as_tuple_if_seq(value: Any) -> Any:
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(v.item() if isinstance(v, np.generic) else v for v in value)
    return value


def per_robot(value: float | Sequence[float], n: int, dtype: Any = np.float64) -> np.ndarray:
    """Broadcast a scalar-or-sequence per-robot field to an array of shape ``(n,)``."""
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 0:
        return np.full(n, arr, dtype=dtype)
    return arr.copy()


def _check_per_robot(section: str, name: str, value: Any, n: int, **kw: Any) -> None:
    if isinstance(value, tuple):
        if len(value) != n:
            _fail(section, name, value, f"a number or a sequence of n_robots={n} numbers")
        for i, v in enumerate(value):
            _check_real(section, f"{name}[{i}]", v, **kw)
    else:
        _check_real(section, name, value, **kw)


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class RadioConfig:
    """The broadcast channel shared by robots and pickers (:ref:`model §1.2 <model-1-2>`)."""

    loss_model: str = "bernoulli"
    """``"bernoulli"`` (independent loss with ``loss_prob``) or ``"gilbert_elliott"``."""
    loss_prob: float = 0.0
    """Bernoulli loss probability per delivery (sender → receiver link) [0, 1]."""
    ge_p_good_to_bad: float = 0.05
    """Gilbert–Elliott: probability per env step that a good link turns bad."""
    ge_p_bad_to_good: float = 0.25
    """Gilbert–Elliott: probability per env step that a bad link recovers."""
    ge_loss_good: float = 0.0
    """Gilbert–Elliott: loss probability in the good state."""
    ge_loss_bad: float = 0.9
    """Gilbert–Elliott: loss probability in the bad state."""
    ge_per_link: bool = True
    """Gilbert–Elliott: one chain per (sender, receiver) link (True) or one global chain."""
    latency: float = 0.0
    """Fixed delivery delay [s]. Deliveries never arrive before the next env step."""
    jitter: float = 0.0
    """Extra uniform delay in [0, jitter] [s], drawn per delivery."""
    comm_range: float = math.inf
    """Maximum sender–receiver distance [m] (``inf`` = unlimited)."""
    beacon_period: float = 5.0
    """Pickers re-announce every outstanding task with this period [s]."""
    inbox_size: int = 32
    """Inbox slots per robot per step in the observation; excess deliveries are
    dropped and counted in ``messages_dropped_inbox``."""
    task_expiry: float = math.inf
    """A robot forgets a known task after hearing no announcement for it for this long
    [s] (``inf`` = never; it still forgets on a FINISHED message or on seeing it)."""

    def __post_init__(self) -> None:
        s = "radio"
        _check_choice(s, "loss_model", self.loss_model, ("bernoulli", "gilbert_elliott"))
        for name in ("loss_prob", "ge_p_good_to_bad", "ge_p_bad_to_good", "ge_loss_good",
                     "ge_loss_bad"):
            _check_real(s, name, getattr(self, name), lo=0.0, hi=1.0)
        if not isinstance(self.ge_per_link, bool):
            _fail(s, "ge_per_link", self.ge_per_link, "true or false")
        _check_real(s, "latency", self.latency, lo=0.0)
        _check_real(s, "jitter", self.jitter, lo=0.0)
        _check_real(s, "comm_range", self.comm_range, lo=0.0, lo_open=True, allow_inf=True)
        _check_real(s, "beacon_period", self.beacon_period, lo=0.0, lo_open=True, allow_inf=True)
        _check_int(s, "inbox_size", self.inbox_size, lo=1)
        _check_real(s, "task_expiry", self.task_expiry, lo=0.0, lo_open=True, allow_inf=True)


FAULT_KINDS = ("fail", "radio", "stall", "slow", "join")


@dataclass(frozen=True)
class FaultEvent:
    """One scheduled fault or team change (:ref:`model §1.3 <model-1-3>`).

    Exactly one trigger: ``at`` (sim time [s]) or ``after_tasks`` (fires once that many
    tasks have been completed). ``kind``:

    - ``fail``: fail-silent. The robot stops moving and talking; its load is stranded.
    - ``radio``: the robot keeps acting but nothing it sends or would receive gets
      through (for ``duration`` seconds, or for good if ``duration`` is inf).
    - ``stall``: the robot stops moving for ``duration`` seconds; its radio still works.
    - ``slow``: the robot's speed limits are multiplied by ``factor`` (0, 1].
    - ``join``: the robot is not deployed until the trigger, then appears at ``base``.
    """

    kind: str
    robot: int
    at: float | None = None
    after_tasks: int | None = None
    duration: float = math.inf
    factor: float = 0.5
    base: int = 0

    def __post_init__(self) -> None:
        s = "faults[]"
        _check_choice(s, "kind", self.kind, FAULT_KINDS)
        _check_int(s, "robot", self.robot, lo=0)
        if (self.at is None) == (self.after_tasks is None):
            _fail(s, "at/after_tasks", (self.at, self.after_tasks), "exactly one trigger")
        if self.at is not None:
            _check_real(s, "at", self.at, lo=0.0)
        if self.after_tasks is not None:
            _check_int(s, "after_tasks", self.after_tasks, lo=0)
        _check_real(s, "duration", self.duration, lo=0.0, lo_open=True, allow_inf=True)
        _check_real(s, "factor", self.factor, lo=0.0, hi=1.0, lo_open=True)
        _check_int(s, "base", self.base, lo=0)
        if self.kind == "stall" and math.isinf(self.duration):
            _fail(s, "duration", self.duration, "a finite stall duration (use kind='fail')")


@dataclass(frozen=True)
class FaultConfig:
    """Faults from a schedule and/or from MTTF/MTTR distributions."""

    events: tuple[FaultEvent, ...] = ()
    """Scheduled events (mappings are converted to :class:`FaultEvent`)."""
    mttf: float = math.inf
    """Mean time to failure per deployed robot [s] (exponential; ``inf`` = none)."""
    mttr: float = math.inf
    """Mean time to repair [s]. ``inf``: random failures are fail-silent for good;
    finite: a random failure is a stall of exponential duration with this mean."""

    def __post_init__(self) -> None:
        evs = tuple(_to_event(e, i) for i, e in enumerate(_as_tuple_if_seq(self.events) or ()))
        object.__setattr__(self, "events", evs)
        _check_real("faults", "mttf", self.mttf, lo=0.0, lo_open=True, allow_inf=True)
        _check_real("faults", "mttr", self.mttr, lo=0.0, lo_open=True, allow_inf=True)


def _to_event(e: Any, i: int) -> FaultEvent:
    if isinstance(e, FaultEvent):
        return e
    if isinstance(e, Mapping):
        unknown = set(e) - {f.name for f in fields(FaultEvent)}
        if unknown:
            raise ConfigError(f"faults[{i}]: unknown key(s) {sorted(unknown)}; expected "
                              f"{[f.name for f in fields(FaultEvent)]}")
        try:
            return FaultEvent(**e)
        except TypeError as exc:
            raise ConfigError(f"faults[{i}]: {exc}") from None
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("faults[]", f"faults[{i}]")) from None
    raise ConfigError(f"faults[{i}] = {e!r}: expected a mapping such as "
                      "{'kind': 'fail', 'robot': 1, 'at': 60.0}")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the team-shared reward; each named term appears in ``info``."""

    task_completed: float = 1.0
    """Reward per completed collection task."""
    apples_delivered: float = 0.02
    """Reward per apple unloaded at a base."""
    picker_wait: float = -0.01
    """Reward per picker-second spent waiting for a robot (summed over pickers)."""
    collision: float = -0.1
    """Reward per collision event."""
    shared: bool = True
    """True: every robot receives the team reward. False: task and apple terms go to
    the robot that earned them; waiting is shared; collisions to the robot involved."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "shared":
                if not isinstance(self.shared, bool):
                    _fail("reward", "shared", self.shared, "true or false")
            else:
                _check_real("reward", f.name, getattr(self, f.name))


# --------------------------------------------------------------------------- orchard


PER_ROBOT_FIELDS = ("v_max", "w_max", "capacity", "threshold", "load_time", "unload_time",
                    "broadcast_period")


@dataclass(frozen=True)
class OrchardConfig:
    """Configuration of ``orchard_v0`` (:ref:`model §1 <model-1>`). Units in brackets."""

    # ---- layout
    n_rows: int = 5
    """Tree rows (along x)."""
    trees_per_row: int = 10
    """Trees in each row."""
    tree_spacing: float = 3.0
    """Distance between tree centres along a row [m]."""
    row_spacing: float = 4.0
    """Distance between row centre lines [m]; alleys lie between rows."""
    tree_radius: float = 0.4
    """Tree trunk/canopy obstacle radius [m]."""
    headland: float = 6.0
    """Margin between the outermost trees and the field edge [m]."""
    bases: tuple[tuple[float, float], ...] | None = None
    """Base (depot) positions [m]; ``None`` = one base near the left field edge, halfway up
    (out of the headland travel lanes)."""
    base_radius: float = 3.0
    """A robot within this distance of a base can unload there [m]."""
    # ---- pickers and tasks
    n_pickers: int = 6
    """Pickers; each stands in an alley beside a tree and fills baskets."""
    picker_radius: float = 0.25
    """Picker obstacle radius [m]."""
    baskets_per_picker: int = 3
    """Baskets each picker fills before the mission's work is done."""
    fill_time_dist: str = "gamma"
    """Basket fill-time distribution: ``"gamma"`` or ``"normal"`` (truncated at 10 %)."""
    fill_time_mean: float = 180.0
    """Mean basket fill time [s]."""
    fill_time_std: float = 42.0
    """Standard deviation of the basket fill time [s]."""
    amount_min: int = 15
    """Smallest basket [apples]."""
    amount_max: int = 25
    """Largest basket [apples] (uniform integer in [amount_min, amount_max])."""
    picker_advance: int = 1
    """Trees a picker moves along its row after each basket (0 = stays)."""
    schedule: tuple[tuple[float, float, float, int], ...] = ()
    """Scripted tasks ``(time [s], x [m], y [m], amount)``; when given, pickers are
    replaced by these basket drops (no picker obstacle) and ``n_pickers`` is ignored."""
    pickup_radius: float = 1.0
    """A claimant within this distance of a task's pickup point loads it [m]."""
    # ---- robots
    n_robots: int = 3
    """Robots (agents), including any that join later."""
    robot_radius: float = 0.35
    """Robot footprint radius [m]."""
    v_max: float | tuple[float, ...] = 1.0
    """Linear speed limit [m/s], per robot."""
    w_max: float | tuple[float, ...] = 1.5
    """Angular speed limit [rad/s], per robot."""
    wheel_radius: float = 0.05
    """Wheel radius R [m] (wheel speeds φ̇ = v/R)."""
    axle: float = 0.3
    """Axle length L [m] (v_R = v + ωL/2, v_L = v − ωL/2)."""
    capacity: float | tuple[float, ...] = 60
    """Load capacity [apples], per robot."""
    threshold: float | tuple[float, ...] = 35
    """Load at or above which the robot may return to base [apples], per robot. Must
    be ``<= capacity - largest basket + 1`` so that a robot below it fits any basket."""
    load_time: float | tuple[float, ...] = 8.0
    """Time to load a basket [s], per robot."""
    unload_time: float | tuple[float, ...] = 12.0
    """Time to unload at a base [s], per robot."""
    broadcast_period: float | tuple[float, ...] | None = None
    """Broadcast period ρ [s], per robot. ``None``: each robot draws its period from
    ``U(broadcast_period_min, broadcast_period_max)`` at reset (seeded), which breaks
    the symmetry between identical robots (:ref:`model §2.5 <model-2-5>`)."""
    broadcast_period_min: float = 0.2
    """Lower bound of the drawn broadcast period [s]."""
    broadcast_period_max: float = 0.4
    """Upper bound of the drawn broadcast period [s]."""
    start_poses: tuple[tuple[float, float, float], ...] | None = None
    """Initial ``(x, y, θ)`` per robot; ``None`` = lined up beside the first base."""
    # ---- sensors
    gps_noise: float = 0.0
    """Std of Gaussian noise on observed position [m]."""
    compass_noise: float = 0.0
    """Std of Gaussian noise on observed heading [rad]."""
    n_rays: int = 5
    """Proximity-sensor rays, spread evenly over ``ray_fov`` around the heading."""
    ray_fov: float = math.pi / 2
    """Total angular spread of the rays [rad] (a single ray points straight ahead)."""
    ray_range: float = 3.0
    """Proximity-sensor range [m]."""
    # ---- API / simulation
    action_mode: str = "task"
    """``"task"`` (Discrete target, built-in navigator) or ``"velocity"``."""
    n_task_slots: int = 10
    """Known-task slots in each observation (and task actions)."""
    dt: float = 0.1
    """Env step [s]."""
    max_time: float = 1800.0
    """Truncation time [s]."""
    physics: str = "kinematic"
    """Physics backend: ``"kinematic"`` (unicycle kinematics) or ``"bullet"``."""
    kernels: str = "auto"
    """How the step's kernels run: compiled by numba (``"auto"``, the default, or
    ``"numba"``: the same) or as the Python functions (``"python"``, for debugging;
    bit-identical trajectories). See :mod:`alliance_marl.envs.core.kernels`."""
    physics_rate: float = 240.0
    """Bullet: physics steps per simulated second [Hz]; an env step is
    ``round(dt * physics_rate)`` physics steps of equal length (at least one)."""
    bullet_mass: float = 10.0
    """Bullet: robot chassis mass [kg] (wheels and casters add 0.7 kg)."""
    bullet_wheel_friction: float = 1.0
    """Bullet: wheel–ground friction coefficient (casters are frictionless)."""
    bullet_motor_accel: float = 4.0
    """Bullet: acceleration the wheel-motor torque limit allows [m/s²]."""
    render_view: str = "map"
    """Frames of ``render()``: ``"map"`` (numpy top-down map, any backend) or, with
    ``physics="bullet"``, a pybullet TinyRenderer camera: ``"top"`` (whole field from
    above) or ``"chase"`` (behind robot 0)."""
    render_mode: str | None = None
    """``None``, ``"rgb_array"`` or ``"human"``."""
    invalid_action: str = "ignore"
    """An action outside the agent's ``action_mask`` is treated as idle and marked
    ``infos[agent]["invalid_action"] = True``; ``"warn"`` also warns once per episode,
    ``"raise"`` raises ``InvalidActionError`` instead of stepping."""
    # ---- sections
    radio: RadioConfig = field(default_factory=RadioConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        s = "orchard"
        for name in PER_ROBOT_FIELDS + ("bases", "schedule", "start_poses"):
            object.__setattr__(self, name, _nested_tuple(getattr(self, name)))
        _coerce_sections(self)
        for name in ("n_rows", "trees_per_row", "n_robots"):
            _check_int(s, name, getattr(self, name), lo=1)
        for name in ("n_pickers", "baskets_per_picker", "picker_advance"):
            _check_int(s, name, getattr(self, name), lo=0)
        _check_int(s, "n_rays", self.n_rays, lo=1)
        _check_int(s, "n_task_slots", self.n_task_slots, lo=1)
        _check_int(s, "amount_min", self.amount_min, lo=1)
        _check_int(s, "amount_max", self.amount_max, lo=self.amount_min)
        for name in ("tree_spacing", "row_spacing", "tree_radius", "headland", "base_radius",
                     "picker_radius", "fill_time_mean", "pickup_radius", "robot_radius",
                     "wheel_radius", "axle", "ray_range", "ray_fov", "dt", "max_time",
                     "broadcast_period_min"):
            _check_real(s, name, getattr(self, name), lo=0.0, lo_open=True)
        _check_real(s, "fill_time_std", self.fill_time_std, lo=0.0)
        _check_real(s, "broadcast_period_max", self.broadcast_period_max,
                    lo=self.broadcast_period_min)
        _check_real(s, "gps_noise", self.gps_noise, lo=0.0)
        _check_real(s, "compass_noise", self.compass_noise, lo=0.0)
        _check_choice(s, "fill_time_dist", self.fill_time_dist, ("gamma", "normal"))
        _check_choice(s, "action_mode", self.action_mode, ("task", "velocity"))
        _check_choice(s, "physics", self.physics, ("kinematic", "bullet"))
        _check_kernels(s, self.kernels)
        _check_choice(s, "render_mode", self.render_mode, (None, "rgb_array", "human"))
        _check_choice(s, "invalid_action", self.invalid_action, INVALID_ACTION_MODES)
        for name in ("physics_rate", "bullet_mass", "bullet_wheel_friction",
                     "bullet_motor_accel"):
            _check_real(s, name, getattr(self, name), lo=0.0, lo_open=True)
        if self.physics_rate * self.dt < 1 - 1e-9:
            _fail(s, "physics_rate", self.physics_rate,
                  f">= 1/dt = {1 / self.dt} (at least one physics step per env step)")
        _check_choice(s, "render_view", self.render_view, ("map", "top", "chase"))
        if self.render_view != "map" and self.physics != "bullet":
            _fail(s, "render_view", self.render_view,
                  "'map' unless physics = 'bullet' (the cameras are pybullet's)")
        if 2 * self.tree_radius >= self.tree_spacing:
            _fail(s, "tree_radius", self.tree_radius, f"< tree_spacing/2 = {self.tree_spacing/2}")
        if 2 * (self.tree_radius + self.robot_radius) >= self.row_spacing:
            _fail(s, "row_spacing", self.row_spacing,
                  "wide enough for a robot to pass between rows "
                  f"(> 2*(tree_radius+robot_radius) = {2*(self.tree_radius+self.robot_radius)})")
        if self.headland < self.row_spacing / 2 + self.robot_radius:
            _fail(s, "headland", self.headland,
                  f">= row_spacing/2 + robot_radius = {self.row_spacing/2 + self.robot_radius}")
        n = self.n_robots
        pos = dict(lo=0.0, lo_open=True)
        _check_per_robot(s, "v_max", self.v_max, n, **pos)
        _check_per_robot(s, "w_max", self.w_max, n, **pos)
        _check_per_robot(s, "capacity", self.capacity, n, **pos)
        _check_per_robot(s, "threshold", self.threshold, n, **pos)
        _check_per_robot(s, "load_time", self.load_time, n, **pos)
        _check_per_robot(s, "unload_time", self.unload_time, n, **pos)
        if self.broadcast_period is not None:
            _check_per_robot(s, "broadcast_period", self.broadcast_period, n, **pos)
        cap, thr = per_robot(self.capacity, n), per_robot(self.threshold, n)
        bad = np.flatnonzero(thr > cap)
        if bad.size:
            i = int(bad[0])
            _fail(s, "threshold", self.threshold,
                  f"threshold <= capacity for every robot (robot {i}: {thr[i]} > {cap[i]})")
        if self.amount_max > cap.min():
            _fail(s, "amount_max", self.amount_max,
                  f"<= the smallest robot capacity {cap.min()} (a basket loads whole)")
        if not isinstance(self.schedule, tuple):
            _fail(s, "schedule", self.schedule, "a list of (time, x, y, amount)")
        if len(self.schedule) > SIZE_LIMITS["schedule"]:
            _fail(s, "schedule", f"<{len(self.schedule)} items>",
                  f"at most {SIZE_LIMITS['schedule']} items")
        for i, item in enumerate(self.schedule):
            if not isinstance(item, tuple) or len(item) != 4:
                _fail(s, f"schedule[{i}]", item, "(time, x, y, amount)")
        biggest = max([self.amount_max] + [int(it[3]) for it in self.schedule
                                           if isinstance(it[3], (int, np.integer))
                                           and not isinstance(it[3], bool)])
        # below its threshold a robot may not return, so it must fit any basket
        stuck = np.flatnonzero(thr > cap - biggest + 1)
        if stuck.size:
            i = int(stuck[0])
            _fail(s, "threshold", self.threshold,
                  f"<= capacity - largest basket + 1 for every robot (robot {i}: "
                  f"{thr[i]} > {cap[i]} - {biggest} + 1); otherwise a robot below its "
                  "threshold could hold a load no basket fits and never return")
        w, h = self.field_size
        for i, b in enumerate(self.bases or ()):
            if len(b) != 2 or not (0 <= b[0] <= w and 0 <= b[1] <= h):
                _fail(s, f"bases[{i}]", b, f"an (x, y) inside the field [0, {w}] x [0, {h}]")
        for i, item in enumerate(self.schedule):
            if len(item) != 4:
                _fail(s, f"schedule[{i}]", item, "(time, x, y, amount)")
            t, x, y, a = item
            _check_real(s, f"schedule[{i}].time", t, lo=0.0)
            _check_real(s, f"schedule[{i}].x", x)
            _check_real(s, f"schedule[{i}].y", y)
            if not (0 <= x <= w and 0 <= y <= h):
                _fail(s, f"schedule[{i}]", item, f"a position inside [0, {w}] x [0, {h}]")
            _check_int(s, f"schedule[{i}].amount", a, lo=1)
            if a > cap.min():
                _fail(s, f"schedule[{i}].amount", a, f"<= the smallest capacity {cap.min()}")
        if self.start_poses is not None:
            if len(self.start_poses) != n or any(len(p) != 3 for p in self.start_poses):
                _fail(s, "start_poses", self.start_poses, f"{n} (x, y, theta) triples")
            for i, p in enumerate(self.start_poses):
                if not (0 <= p[0] <= w and 0 <= p[1] <= h):
                    _fail(s, f"start_poses[{i}]", p, f"inside [0, {w}] x [0, {h}]")
        for ev in self.faults.events:
            if ev.robot >= n:
                _fail("faults", "robot", ev.robot, f"a robot index < n_robots={n}")
            if ev.base >= len(self.base_positions):
                _fail("faults", "base", ev.base, f"a base index < {len(self.base_positions)}")
        if self.n_pickers > self.n_alleys * self.trees_per_row and not self.schedule:
            _fail(s, "n_pickers", self.n_pickers,
                  f"<= alleys x trees_per_row = {self.n_alleys * self.trees_per_row}")
        check_memory(s, _memory(self))

    # ------------------------------------------------------------------ derived
    @property
    def field_size(self) -> tuple[float, float]:
        """Field width and height [m]."""
        w = 2 * self.headland + (self.trees_per_row - 1) * self.tree_spacing
        h = 2 * self.headland + (self.n_rows - 1) * self.row_spacing
        return float(w), float(h)

    @property
    def n_alleys(self) -> int:
        """Alleys, including the two outer ones beside the first and last rows."""
        return self.n_rows + 1

    @property
    def base_positions(self) -> tuple[tuple[float, float], ...]:
        if self.bases:
            return tuple((float(x), float(y)) for x, y in self.bases)
        w, h = self.field_size
        return ((self.headland / 4, h / 2),)

    @property
    def n_bases(self) -> int:
        return len(self.base_positions)


# --------------------------------------------------------------------------- generic IO


def _nested_tuple(value: Any) -> Any:
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_nested_tuple(v) for v in value)
    if isinstance(value, np.generic):
        return value.item()
    return value


_SECTION_TYPES: dict[str, type] = {"radio": RadioConfig, "faults": FaultConfig,
                                   "reward": RewardConfig}


def _coerce_sections(cfg: Any) -> None:
    for f in fields(cfg):
        if f.name in _SECTION_TYPES:
            val = getattr(cfg, f.name)
            typ = _SECTION_TYPES[f.name]
            if isinstance(val, typ):
                continue
            if f.name == "faults" and isinstance(val, (list, tuple)):
                object.__setattr__(cfg, f.name, FaultConfig(events=tuple(val)))
            elif isinstance(val, Mapping):
                object.__setattr__(cfg, f.name, from_dict(typ, val, section=f.name))
            else:
                raise ConfigError(f"{f.name} = {val!r}: expected a mapping or {typ.__name__}")


def _section_fields(cfg: Any) -> dict[str, str]:
    """Map nested field name -> section name, for unambiguous flat overrides."""
    out: dict[str, str] = {}
    seen: set[str] = set()
    top = {f.name for f in fields(cfg)}
    for f in fields(cfg):
        if dataclasses.is_dataclass(getattr(cfg, f.name)):
            for g in fields(getattr(cfg, f.name)):
                if g.name in top:
                    continue
                if g.name in seen:
                    out.pop(g.name, None)
                else:
                    out[g.name] = f.name
                seen.add(g.name)
    return out


def resolve_config(cls: type, preset_fn: Callable[[str], Any], preset: str,
                   config: Any = None, **overrides: Any) -> Any:
    """``config`` (an instance of ``cls``) or ``preset_fn(preset)``, with ``overrides``
    applied by field name: what every env module's ``make_config`` does."""
    base = config if config is not None else preset_fn(preset)
    if not isinstance(base, cls):
        raise ConfigError(f"config = {base!r}: expected a {cls.__name__}")
    return with_overrides(base, **overrides)


def with_overrides(cfg: Any, **overrides: Any) -> Any:
    """Return a copy of ``cfg`` with fields replaced by name.

    Top-level names win; otherwise a unique field name of a nested section is used
    (``loss_prob`` → ``radio.loss_prob``); ``faults`` also accepts a list of event
    mappings. Unknown names raise :class:`ConfigError`.
    """
    if not overrides:
        return cfg
    top = {f.name for f in fields(cfg)}
    nested = _section_fields(cfg)
    direct: dict[str, Any] = {}
    per_section: dict[str, dict[str, Any]] = {}
    for k, v in overrides.items():
        if k in top:
            direct[k] = v
        elif k in nested:
            per_section.setdefault(nested[k], {})[k] = v
        else:
            hint = did_you_mean(k, top | set(nested))
            raise ConfigError(
                f"unknown config key {k!r} for {type(cfg).__name__}{hint}; " + (
                    "run `alliance-marl config --keys` for the list" if hint else
                    f"valid keys: {sorted(top | set(nested))}"))
    for sec, kv in per_section.items():
        base = direct.get(sec, getattr(cfg, sec))
        if sec == "faults" and isinstance(base, (list, tuple)):
            base = FaultConfig(events=tuple(base))
        elif isinstance(base, Mapping):
            base = from_dict(type(getattr(cfg, sec)), base, section=sec)
        direct[sec] = dataclasses.replace(base, **kv)
    return dataclasses.replace(cfg, **direct)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain, YAML-safe dict (tuples become lists, infinities stay floats)."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v

    return conv(cfg)


def from_dict(cls: type, data: Mapping[str, Any], section: str | None = None) -> Any:
    """Build ``cls`` from a mapping; unknown keys raise :class:`ConfigError`."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{section or cls.__name__}: expected a mapping, got {data!r}")
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{section or cls.__name__}: unknown key(s) {sorted(unknown)}; "
                          f"valid keys: {sorted(names)}")
    kw = dict(data)
    if cls is FaultConfig and "events" in kw:
        kw["events"] = tuple(kw["events"] or ())
    return cls(**kw)


def to_yaml(cfg: Any) -> str:
    import yaml

    return yaml.safe_dump({"type": type(cfg).__name__, "config": to_dict(cfg)},
                          sort_keys=False)


def from_yaml(text_or_path: str, cls: type | None = None) -> Any:
    """Load a config written by :func:`to_yaml` (or a bare mapping if ``cls`` is given)."""
    import os

    import yaml

    text = text_or_path
    if "\n" not in text_or_path and os.path.exists(text_or_path):
        with open(text_or_path, encoding="utf-8") as fh:
            text = fh.read()
    data = yaml.safe_load(text)
    if not isinstance(data, Mapping):
        raise ConfigError(f"YAML config: expected a mapping at the top level, got {data!r}")
    if "config" in data and "type" in data:
        registry = _config_types()
        if data["type"] not in registry:
            raise ConfigError(f"YAML config: type {data['type']!r} is not one of "
                              f"{sorted(registry)}")
        found = registry[data["type"]]
        if cls is not None and found is not cls:
            raise ConfigError(f"YAML config: type {data['type']!r}, expected {cls.__name__}")
        cls, data = found, data["config"]
    if cls is None:
        raise ConfigError("YAML config: no 'type' key; pass the config class")
    return from_dict(cls, data)


CONFIG_TYPES: dict[str, type] = {"OrchardConfig": OrchardConfig}
"""Config classes :func:`from_yaml` builds from a ``type:`` key, by class name. Other
config modules add theirs with :func:`register_config_type` (``timed_config`` adds
``TimedTasksConfig``; importing :mod:`alliance_marl.envs` imports it), so this module
imports none of them."""


def register_config_type(cls: type) -> type:
    """Let :func:`from_yaml` build ``cls`` (a config dataclass) from ``type:
    <cls.__name__>``; returns ``cls``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r}: expected a config dataclass")
    CONFIG_TYPES[cls.__name__] = cls
    return cls


def _config_types() -> dict[str, type]:
    return dict(CONFIG_TYPES)
