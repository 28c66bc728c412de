"""Velocity-mode behaviours of a behaviour set: an Arbiter and Bug0 (:ref:`model §2.4 <model-2-4>`,
thesis §5.7).

The active behaviour set drives the robot through an :class:`Arbiter` that holds
mutually exclusive :class:`Behaviour` objects in priority order. Each step the
first behaviour whose ``take_control(obs)`` is True gets control and its
``action(obs)`` gives the twist ``(v / v_max, ω / w_max)`` in ``[-1, 1]``; the one
that lost control is paused. Lifecycle per behaviour: ``new → running ⇄ paused →
stopped``; ``run()`` once on first control, ``pause()``/``resume()`` on hand-overs,
``stop()`` (which calls ``post_stop()``) when the set deactivates.

Bug0 = :class:`Avoid` (priority) + :class:`NavigateSafely`. Goals are world-frame
offsets from the robot [m] (``T_DX, T_DY`` of a task slot or ``B_DX, B_DY`` of a base);
the heading is ``self[S_HEADING]`` [rad]; obstacles come from the ``proximity`` rays
(free distance from the robot's edge [m], evenly spread over ``ray_fov``, negative
offsets = right). Straight-line Bug0 is enough in the orchard because the gaps
between the trees of a row are wider than a robot.

Register your own behaviours with :func:`register_behaviour` and name them in the
controller's ``behaviours=`` list.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import S_HEADING

__all__ = ["RobotGeometry", "NavContext", "Behaviour", "NavigateSafely", "Avoid", "Arbiter",
           "register_behaviour", "make_behaviour", "list_behaviours", "BUG0"]

NEW, RUNNING, PAUSED, STOPPED = "new", "running", "paused", "stopped"


@dataclass(frozen=True)
class RobotGeometry:
    """What a robot knows about its own body and sensors (from the public config)."""

    v_max: float = 1.0  # [m/s]
    w_max: float = 1.5  # [rad/s]
    n_rays: int = 5
    ray_fov: float = math.pi / 2  # [rad]
    ray_range: float = 3.0  # [m]
    robot_radius: float = 0.35  # [m]
    pickup_radius: float = 1.0  # [m]
    base_radius: float = 1.5  # [m]

    def ray_offsets(self) -> np.ndarray:
        """Ray directions relative to the heading [rad], shape ``(n_rays,)``."""
        if self.n_rays == 1:
            return np.zeros(1)
        return np.linspace(-self.ray_fov / 2, self.ray_fov / 2, self.n_rays)


class NavContext:
    """Per-step inputs shared by the arbiter's behaviours (computed once per step).

    ``front`` [m] is the smallest forward gap to a ray hit inside the robot's swept
    corridor (``|lateral| < robot_radius + corridor_margin``): the free distance
    the robot can still drive straight. A hit at ray angle α and reading ``d`` (from
    the robot's edge) lies at ``(R + d)(cos α, sin α)`` in the robot frame.
    """

    def __init__(self, geometry: RobotGeometry, dt: float = 0.1,
                 corridor_margin: float = 0.1) -> None:
        self.geometry = geometry
        self.dt = dt  # [s] one arbitration tick (the env step)
        off = geometry.ray_offsets()
        r = geometry.robot_radius
        self._rays = [(math.cos(o), math.sin(o)) for o in off.tolist()]
        self._half_width = r + corridor_margin
        self.left_idx = [i for i, o in enumerate(off) if o > 1e-9]
        self.right_idx = [i for i, o in enumerate(off) if o < -1e-9]
        self.goal_dx = self.goal_dy = 0.0  # [m] world-frame offset to the goal
        self.goal_dist = 0.0  # [m]
        self.stop_radius = 0.0  # [m] stop when the goal is this close
        self.heading = 0.0  # [rad]
        self.front = math.inf  # [m] free straight-ahead distance in the corridor
        self.left = self.right = 0.0  # [m] summed ray readings left / right

    def update(self, obs: dict[str, np.ndarray], dx: float, dy: float,
               stop_radius: float) -> None:
        self.goal_dx, self.goal_dy = dx, dy
        self.goal_dist = math.hypot(dx, dy)
        self.stop_radius = stop_radius
        self.heading = float(obs["self"][S_HEADING])
        prox = obs.get("proximity")
        if prox is None or len(prox) == 0:
            self.front, self.left, self.right = math.inf, 0.0, 0.0
            return
        readings = prox.tolist()
        g = self.geometry
        rr, hw, rng_ = g.robot_radius, self._half_width, g.ray_range - 1e-6
        front = math.inf
        for d, (c, s) in zip(readings, self._rays, strict=True):
            if d < rng_ and c > 0 and abs((rr + d) * s) < hw:
                front = min(front, (rr + d) * c - rr)
        self.front = max(front, 0.0)
        self.left = sum(readings[i] for i in self.left_idx)
        self.right = sum(readings[i] for i in self.right_idx)


class Behaviour:
    """A reactive behaviour. Subclasses implement :meth:`take_control` and
    :meth:`action`; they read the shared :class:`NavContext` in ``self.ctx``."""

    name = "behaviour"

    def __init__(self) -> None:
        self.state = NEW
        self.ctx: NavContext | None = None

    def bind(self, ctx: NavContext) -> None:
        self.ctx = ctx

    def take_control(self, obs: dict[str, np.ndarray]) -> bool:
        """True if the senses say this behaviour applies now."""
        raise NotImplementedError

    def action(self, obs: dict[str, np.ndarray]) -> tuple[float, float]:
        """Twist ``(v / v_max, ω / w_max)``, each in ``[-1, 1]``."""
        raise NotImplementedError

    def post_stop(self) -> None:
        """Clean-up when the behaviour set stops (task done or deactivated)."""

    # lifecycle (thesis: run once, then paused / resumed until stopped)
    def run(self) -> None:
        self.state = RUNNING

    def pause(self) -> None:
        if self.state == RUNNING:
            self.state = PAUSED

    def resume(self) -> None:
        if self.state == PAUSED:
            self.state = RUNNING

    def stop(self) -> None:
        if self.state in (RUNNING, PAUSED):
            self.state = STOPPED
            self.post_stop()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class NavigateSafely(Behaviour):
    """Go to the goal: full speed with a proportional heading correction while the
    heading error is at most ``arc_threshold``, a slow arc (``arc_speed``, ``arc_turn``)
    above it; slow down on approach (``approach_gain`` [1/s]); stop within the
    goal's stop radius (then it does not take control)."""

    name = "navigate_safely"

    def __init__(self, arc_threshold: float = 0.6, turn_gain: float = 2.5,
                 arc_speed: float = 0.2, arc_turn: float = 1.0,
                 approach_gain: float = 0.8) -> None:
        super().__init__()
        self.arc_threshold = arc_threshold  # [rad]
        self.turn_gain = turn_gain  # [1/s]
        self.arc_speed = arc_speed  # fraction of v_max
        self.arc_turn = arc_turn  # fraction of w_max
        self.approach_gain = approach_gain  # [1/s]

    def take_control(self, obs: dict[str, np.ndarray]) -> bool:
        c = self.ctx
        return c is not None and c.goal_dist > c.stop_radius

    def action(self, obs: dict[str, np.ndarray]) -> tuple[float, float]:
        c = self.ctx
        assert c is not None
        g = c.geometry
        err = _wrap(math.atan2(c.goal_dy, c.goal_dx) - c.heading)
        if abs(err) > self.arc_threshold:
            v, w = self.arc_speed, math.copysign(self.arc_turn, err)
        else:
            v, w = 1.0, max(-1.0, min(1.0, self.turn_gain * err / g.w_max))
        v = min(v, self.approach_gain * c.goal_dist / g.v_max)
        return v, w


class Avoid(Behaviour):
    """Bug0's Avoid. Takes control when an obstacle in the robot's corridor is nearer
    than ``avoid_dist`` [m] (and nearer than the goal). While the corridor is blocked
    within ``release`` x ``avoid_dist`` it turns (``turn`` x w_max) at low speed
    (``speed`` x v_max, 0 below ``min_gap``); once clear it drives straight on at
    ``clear_speed`` for ``hold`` [s] before handing back control, so NavigateSafely
    does not steer straight back into the obstacle. The turn side (the clearer side
    at the first encounter) is kept for the whole activation of the behaviour set,
    as in a fixed-direction Bug algorithm."""

    name = "avoid"

    def __init__(self, avoid_dist: float = 0.45, speed: float = 0.15, turn: float = 1.0,
                 release: float = 1.5, min_gap: float = 0.1, hold: float = 1.0,
                 clear_speed: float = 0.5) -> None:
        super().__init__()
        self.avoid_dist = avoid_dist  # [m]
        self.speed = speed  # fraction of v_max
        self.turn = turn  # fraction of w_max
        self.release = release
        self.min_gap = min_gap  # [m]
        self.hold = hold  # [s]
        self.clear_speed = clear_speed  # fraction of v_max
        self._side = 0.0
        self._hold_left = 0  # ticks of straight driving left in this episode

    def take_control(self, obs: dict[str, np.ndarray]) -> bool:
        c = self.ctx
        if c is None or c.goal_dist <= c.stop_radius:
            return False
        if self.state == RUNNING and self._hold_left > 0:
            return True
        d = self.avoid_dist * (self.release if self.state == RUNNING else 1.0)
        return c.front < d and c.front < c.goal_dist

    def run(self) -> None:
        super().run()
        self._side = 0.0
        self._hold_left = 0

    def resume(self) -> None:
        super().resume()
        self._hold_left = 0

    def action(self, obs: dict[str, np.ndarray]) -> tuple[float, float]:
        c = self.ctx
        assert c is not None
        if not self._side:
            self._side = 1.0 if c.left >= c.right else -1.0
        if c.front < self.avoid_dist * self.release:
            self._hold_left = max(1, round(self.hold / c.dt))
            return (self.speed if c.front > self.min_gap else 0.0), self._side * self.turn
        self._hold_left -= 1
        return self.clear_speed, 0.0


class Arbiter:
    """Runs mutually exclusive behaviours in priority order (first = highest)."""

    def __init__(self, behaviours: Sequence[Behaviour], geometry: RobotGeometry,
                 dt: float = 0.1) -> None:
        if not behaviours:
            raise ValueError("Arbiter: expected at least one behaviour")
        self.ctx = NavContext(geometry, dt)
        self.behaviours = list(behaviours)
        for b in self.behaviours:
            b.bind(self.ctx)
        self.current: Behaviour | None = None

    def start(self) -> None:
        """A behaviour set (re)activates: every behaviour starts as new."""
        self.stop()
        for b in self.behaviours:
            b.state = NEW

    def step(self, obs: dict[str, np.ndarray], dx: float, dy: float,
             stop_radius: float) -> np.ndarray:
        """Twist ``(2,)`` float32 in ``[-1, 1]`` towards the goal offset ``(dx, dy)`` [m]."""
        self.ctx.update(obs, dx, dy, stop_radius)
        winner = None
        for b in self.behaviours:
            if b.take_control(obs):
                winner = b
                break
        cur = self.current
        if winner is not cur:
            if cur is not None:
                cur.pause()
            if winner is not None:
                if winner.state == NEW:
                    winner.run()
                else:
                    winner.resume()
            self.current = winner
        if winner is None:
            return np.zeros(2, dtype=np.float32)
        v, w = winner.action(obs)
        return np.array((max(-1.0, min(1.0, v)), max(-1.0, min(1.0, w))), dtype=np.float32)

    def stop(self) -> None:
        """The behaviour set deactivates: stop (and ``post_stop``) every behaviour."""
        for b in self.behaviours:
            b.stop()
        self.current = None


# --------------------------------------------------------------------------- registry

_BEHAVIOURS: dict[str, Callable[..., Behaviour]] = {}


def register_behaviour(name: str, factory: Callable[..., Behaviour], *,
                       overwrite: bool = False) -> None:
    """Make ``factory(**kw) -> Behaviour`` available by ``name``."""
    if name in _BEHAVIOURS and not overwrite:
        raise ValueError(f"behaviour {name!r} is already registered (pass overwrite=True)")
    _BEHAVIOURS[name] = factory


def make_behaviour(name: str, **kw: Any) -> Behaviour:
    if name not in _BEHAVIOURS:
        raise ValueError(f"unknown behaviour {name!r}; registered: {list_behaviours()}")
    return _BEHAVIOURS[name](**kw)


def list_behaviours() -> list[str]:
    return sorted(_BEHAVIOURS)


register_behaviour("avoid", Avoid)
register_behaviour("navigate_safely", NavigateSafely)

BUG0 = ("avoid", "navigate_safely")
"""The thesis's navigation: Avoid has priority over NavigateSafely."""


def build_behaviours(spec: Sequence[str | Callable[[], Behaviour]] | None) -> list[Behaviour]:
    """Fresh behaviour instances from names and/or zero-argument factories."""
    out = []
    for item in (BUG0 if spec is None else spec):
        if isinstance(item, str):
            out.append(make_behaviour(item))
        elif isinstance(item, Behaviour):
            raise ValueError("pass behaviour names or factories, not instances: each robot "
                             f"needs its own ({item!r})")
        elif callable(item):
            b = item()
            if not isinstance(b, Behaviour):
                raise ValueError(f"behaviour factory {item!r} returned {b!r}, not a Behaviour")
            out.append(b)
        else:
            raise ValueError(f"behaviour spec {item!r}: expected a registered name or a factory")
    return out
