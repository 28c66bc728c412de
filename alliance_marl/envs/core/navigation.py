"""The built-in reactive navigator of task mode: the thesis's Bug0 on orchard lanes.

Route: tree rows are walls, so the navigator plans on the known field map. A
robot in an alley that must reach another alley (or a headland goal) first drives
out along its alley to the headland on the goal's side, then along the headland to
the goal's alley, then along that alley to the goal. Robots keep to the right of
the lane centre (``LANE_OFFSET``), so oncoming robots pass each other.

Behaviours (vectorised over robots), as in the thesis:

- NavigateSafely: steer to a carrot point ``LOOKAHEAD`` ahead on the lane; full speed
  when the heading error is small, a slow arc when it exceeds ``ARC_THRESHOLD``;
  slow down on approach; stop within the stop radius.
- Avoid: while the forward rays see an obstacle nearer than ``AVOID_DIST`` (and
  nearer than the goal), or its odometry says it has not moved although it was
  commanded to (a contact outside the rays), the robot waits. After ``WAIT_BEFORE_AVOID`` seconds it
  overtakes in the opposite lane for ``OVERTAKE_TIME``; blocked again while
  overtaking, it turns towards the clearer side at low linear speed (Bug0's Avoid).

All inputs are what the robot senses (GPS, compass, proximity rays) plus the map.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.core import kernels

ARC_THRESHOLD = 0.6  # [rad] heading error above which the robot arcs slowly
TURN_GAIN = 2.5  # [1/s] ω per rad of heading error
APPROACH_GAIN = 0.8  # [1/s] v per metre of remaining distance
AVOID_DIST = 0.4  # [m] free distance ahead that triggers Avoid
AVOID_SPEED = 0.2  # fraction of v_max while avoiding
WAIT_BEFORE_AVOID = 2.0  # [s]
AVOID_HOLD = 1.5  # [s] an avoid manoeuvre lasts at least this long
LANE_OFFSET = 0.5  # [m] keep-right offset from the lane centre line
LOOKAHEAD = 1.5  # [m] carrot distance along the lane
OVERTAKE_TIME = 6.0  # [s] time spent in the opposite lane to pass a stopped obstacle


class Navigator:
    """The navigator's per-robot state for ``R`` robots on a :class:`Layout`: wait,
    avoid and overtake timers, turn side and last command, in arrays that the
    navigator kernel (``kernels.navigate_py``) updates in place, with the front, left
    and right ray indices and the lane geometry it reads.

    The routing is a short scalar computation per robot; nothing in it is pairwise.
    """

    def __init__(self, layout, n: int, ray_offsets: np.ndarray, dt: float) -> None:
        self.lay = layout
        self.dt = dt
        offs = np.asarray(ray_offsets, dtype=float)
        half = np.abs(offs).max() / 2 + 1e-9
        # the front rays: within half the spread of the heading (with two rays, both)
        front = np.flatnonzero(np.abs(offs) <= half)
        if len(front) == 0:
            front = np.flatnonzero(np.abs(offs) <= np.abs(offs).min() + 1e-9)
        self.front = front.tolist()
        self.left = np.flatnonzero(offs > 0).tolist()
        self.right = np.flatnonzero(offs < 0).tolist()
        self.n = n
        self._idx = tuple(np.asarray(v, dtype=np.int64) for v in
                          (self.front, self.left, self.right))
        lo, hi = layout.rows_x_band
        xl, xr = layout.headland_x
        self._lay_args = (float(lo), float(hi), float(xl), float(xr), float(layout.y0),
                          float(layout.row_spacing), int(layout.n_rows), float(dt))
        self._consts = np.array([ARC_THRESHOLD, TURN_GAIN, APPROACH_GAIN, AVOID_DIST,
                                 AVOID_SPEED, WAIT_BEFORE_AVOID, AVOID_HOLD, LANE_OFFSET,
                                 LOOKAHEAD, OVERTAKE_TIME])
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.wait, self.avoid_left, self.overtake_left, self.cmd_v = (
            np.zeros(n) for _ in range(4))
        self.turn = np.ones(n)
        self.kernel_state = (self.wait, self.avoid_left, self.overtake_left, self.turn,
                             self.cmd_v, *self._idx, *self._lay_args, self._consts)
        """The kernel's arguments after the commanded speeds (``navigate_py``)."""

    def command_targets(self, xy: np.ndarray, heading: np.ndarray, target_kind: np.ndarray,
                        target_id: np.ndarray, pickup: np.ndarray, base_xy: np.ndarray,
                        stop_task: np.ndarray, stop_base: np.ndarray, prox: np.ndarray,
                        v_max: np.ndarray, w_max: np.ndarray, moving: np.ndarray,
                        speed: np.ndarray, compiled: bool = True
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Commands ``(v, ω)`` of shape ``(R,)`` towards each robot's target: the pickup
        point ``pickup[id]`` of a task target (stop radius ``stop_task``), the base
        ``base_xy[id]`` of a base target (``stop_base``); robots with ``moving`` False
        get 0. ``speed (R,)``: the linear speed the odometry measured on the last step.
        (The world calls the kernel inside its drive kernel; this runs it alone.)"""
        return kernels.kernel("navigate", compiled)(
            xy, heading, target_kind, target_id, pickup, base_xy, stop_task, stop_base,
            prox, v_max, w_max, moving, speed, *self.kernel_state)
