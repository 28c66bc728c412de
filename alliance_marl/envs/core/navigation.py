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

import math

import numpy as np

from alliance_marl.envs.core import kernels
from alliance_marl.envs.core.obs_layout import TARGET_BASE, TARGET_TASK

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
    """Lane router + Bug0 for ``R`` robots on a :class:`Layout`.

    The per-robot routing is a short scalar computation, so it runs as a plain loop
    over the moving robots (numpy's per-call overhead would dominate on a handful of
    robots); nothing in it is pairwise. With ``compiled=True`` :meth:`command_targets`
    runs the same loop as a numba kernel (``kernels.navigate_py``, bit-identical) and the
    state (wait, avoid and overtake timers, turn side, last command) lives in arrays.
    """

    def __init__(self, layout, n: int, ray_offsets: np.ndarray, dt: float,
                 compiled: bool = False) -> None:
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
        self.compiled = compiled
        """Run :meth:`command_targets` with the compiled kernel (same results)."""
        if compiled:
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
        if self.compiled:  # state arrays, updated in place by the kernel
            self.wait, self.avoid_left, self.overtake_left, self.cmd_v = (
                np.zeros(n) for _ in range(4))
            self.turn = np.ones(n)
            self.kernel_state = (self.wait, self.avoid_left, self.overtake_left, self.turn,
                                 self.cmd_v, *self._idx, *self._lay_args, self._consts)
            """The kernel's arguments after the commanded speeds (``navigate_py``)."""
            return
        self.wait = [0.0] * n
        self.avoid_left = [0.0] * n
        self.overtake_left = [0.0] * n
        self.turn = [1.0] * n
        self.cmd_v = [0.0] * n

    def command_targets(self, xy: np.ndarray, heading: np.ndarray, target_kind: np.ndarray,
                        target_id: np.ndarray, pickup: np.ndarray, base_xy: np.ndarray,
                        stop_task: np.ndarray, stop_base: np.ndarray, prox: np.ndarray,
                        v_max: np.ndarray, w_max: np.ndarray, moving: np.ndarray,
                        speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`command` towards each robot's target: the pickup point ``pickup[id]``
        of a task target (stop radius ``stop_task``), the base ``base_xy[id]`` of a base
        target (``stop_base``)."""
        if self.compiled:
            return kernels.kernel("navigate")(
                xy, heading, target_kind, target_id, pickup, base_xy, stop_task, stop_base,
                prox, v_max, w_max, moving, speed, *self.kernel_state)
        goal = xy.tolist()
        stop = [0.0] * len(goal)
        for r, (kd, j) in enumerate(zip(target_kind.tolist(), target_id.tolist(),
                                        strict=True)):
            if kd == TARGET_TASK:
                goal[r] = [pickup.item(j, 0), pickup.item(j, 1)]
                stop[r] = stop_task.item(r)
            elif kd == TARGET_BASE:
                goal[r] = [base_xy.item(j, 0), base_xy.item(j, 1)]
                stop[r] = stop_base.item(r)
        return self.command(xy, heading, goal, prox, v_max, w_max, stop, moving, speed)

    def waypoint(self, x: float, y: float, gx: float, gy: float) -> tuple[float, float, bool]:
        """Next lane point to aim at, and whether it is the goal itself."""
        lay = self.lay
        lo, hi = lay.rows_x_band
        xl, xr = lay.headland_x
        ra, ga = lay.alley_index(y), lay.alley_index(gy)
        r_in, g_in = lo < x < hi, lo < gx < hi
        if r_in and (ra != ga or not g_in):  # leave along this alley
            side = xl if abs(x - xl) + abs(gx - xl) <= abs(x - xr) + abs(gx - xr) else xr
            return side, lay.alley_centre(ra), False
        if not r_in:
            here = xl if abs(x - xl) <= abs(x - xr) else xr
            if g_in:
                ya = lay.alley_centre(ga)
                if abs(y - ya) >= 0.6:  # go to the goal alley's mouth on this side
                    return here, ya, False
            elif abs(here - (xl if gx < (xl + xr) / 2 else xr)) > 1:  # other headland
                return (xr if here == xl else xl), lay.alley_centre(ra), False
        return gx, gy, True

    def command(self, xy: np.ndarray, heading: np.ndarray, goal: np.ndarray | list,
                prox: np.ndarray, v_max: np.ndarray, w_max: np.ndarray,
                stop_radius: np.ndarray | list, moving: np.ndarray,
                speed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Commands ``(v, ω)`` of shape ``(R,)``; robots with ``moving`` False get 0.
        ``goal (R, 2)`` and ``stop_radius (R,)`` as arrays or nested lists; ``speed
        (R,)``: the linear speed the odometry measured on the last step."""
        n = len(xy)
        speed_l = speed.tolist() if speed is not None else [1.0] * n
        v_out = [0.0] * n
        w_out = [0.0] * n
        xy_l, hd_l, prox_l = xy.tolist(), heading.tolist(), prox.tolist()
        goal_l = goal.tolist() if isinstance(goal, np.ndarray) else goal
        stop_l = stop_radius.tolist() if isinstance(stop_radius, np.ndarray) else stop_radius
        vmax_l, wmax_l = v_max.tolist(), w_max.tolist()
        dt = self.dt
        movers = np.flatnonzero(moving).tolist()
        if len(movers) < n:
            self.cmd_v = [c if m else 0.0 for c, m in zip(self.cmd_v, moving.tolist(),
                                                         strict=True)]
        for i in movers:
            x, y = xy_l[i]
            gx, gy = goal_l[i]
            # the C library's hypot, as in the compiled kernel (CPython's math.hypot
            # rounds differently in about 1 case in 200)
            goal_dist = float(np.hypot(gx - x, gy - y))
            if goal_dist <= stop_l[i]:
                self.wait[i] = 0.0
                self.cmd_v[i] = 0.0
                continue
            wx, wy, final = self.waypoint(x, y, gx, gy)
            dx, dy = wx - x, wy - y
            off = -LANE_OFFSET if self.overtake_left[i] > 0 else LANE_OFFSET
            if abs(dx) >= abs(dy):  # along an alley: keep right of the centre line
                sx = math.copysign(1.0, dx) if dx else 0.0
                ax, ay = x + sx * min(LOOKAHEAD, abs(dx)), wy - sx * off
            else:  # along a headland
                sy = math.copysign(1.0, dy) if dy else 0.0
                ax, ay = wx + sy * off, y + sy * min(LOOKAHEAD, abs(dy))
            if final and goal_dist < LOOKAHEAD:
                ax, ay = gx, gy
            err = math.atan2(ay - y, ax - x) - hd_l[i]
            err = (err + math.pi) % (2 * math.pi) - math.pi
            wm, vm = wmax_l[i], vmax_l[i]
            w = max(-wm, min(wm, TURN_GAIN * err))
            v = vm if abs(err) <= ARC_THRESHOLD else vm * 0.2 * max(math.cos(err), 0.0)
            v = min(v, APPROACH_GAIN * goal_dist + 0.05)
            rays = prox_l[i]
            if rays:
                front = min(rays[k] for k in self.front)
                stuck = self.cmd_v[i] > 0.05 and abs(speed_l[i]) < 1e-3
                blocked = (front < AVOID_DIST and front < goal_dist) or stuck
                self.wait[i] = self.wait[i] + dt if blocked else 0.0
                late = self.wait[i] > WAIT_BEFORE_AVOID and self.avoid_left[i] <= 0
                if late and self.overtake_left[i] <= 0:
                    self.overtake_left[i] = OVERTAKE_TIME
                    self.wait[i] = 0.0
                elif late:
                    lsum = sum(rays[k] for k in self.left)
                    rsum = sum(rays[k] for k in self.right)
                    self.turn[i] = 1.0 if lsum >= rsum else -1.0
                    self.avoid_left[i] = AVOID_HOLD
                    self.wait[i] = 0.0
                else:
                    self.overtake_left[i] = max(self.overtake_left[i] - dt, 0.0)
                if self.avoid_left[i] > 0:
                    self.avoid_left[i] = max(self.avoid_left[i] - dt, 0.0)
                    v = AVOID_SPEED * vm if front > 0.1 else 0.0
                    w = self.turn[i] * wm
                elif blocked and not stuck:
                    v = w = 0.0
            v_out[i], w_out[i] = v, w
            self.cmd_v[i] = v
        return np.array(v_out), np.array(w_out)
