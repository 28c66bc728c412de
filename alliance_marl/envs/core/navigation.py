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
  nearer than the goal) the robot waits. After ``WAIT_BEFORE_AVOID`` seconds it
  overtakes in the opposite lane for ``OVERTAKE_TIME``; blocked again while
  overtaking, it turns towards the clearer side at low linear speed (Bug0's Avoid).

All inputs are what the robot senses (GPS, compass, proximity rays) plus the map.
"""

from __future__ import annotations

import numpy as np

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
    """Vectorised lane router + Bug0 for ``R`` robots on a :class:`Layout`."""

    def __init__(self, layout, n: int, ray_offsets: np.ndarray, dt: float) -> None:
        self.lay = layout
        self.ray_offsets = ray_offsets
        self.dt = dt
        half = np.abs(ray_offsets).max() / 2 + 1e-9 if len(ray_offsets) else 0.0
        self.front = np.abs(ray_offsets) <= half
        self.left = ray_offsets > 0
        self.right = ray_offsets < 0
        self.wait = np.zeros(n)
        self.avoid_left = np.zeros(n)
        self.turn = np.ones(n)
        self.overtake_left = np.zeros(n)

    def reset(self) -> None:
        self.wait[:] = 0.0
        self.avoid_left[:] = 0.0
        self.overtake_left[:] = 0.0

    def waypoint(self, xy: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Next lane point to aim at ``(R, 2)`` and whether it is the goal itself."""
        lay = self.lay
        x, y = xy[:, 0], xy[:, 1]
        gx, gy = goal[:, 0], goal[:, 1]
        ra, ga = lay.alley_of(y), lay.alley_of(gy)
        r_in, g_in = lay.in_rows_band(x), lay.in_rows_band(gx)
        xl, xr = lay.headland_x
        # headland side used to leave / enter the rows
        cost_l = np.abs(x - xl) + np.abs(gx - xl)
        cost_r = np.abs(x - xr) + np.abs(gx - xr)
        side_goal = np.where(cost_l <= cost_r, xl, xr)
        side_here = np.where(np.abs(x - xl) <= np.abs(x - xr), xl, xr)
        ya_r, ya_g = lay.alley_y(ra), lay.alley_y(ga)
        wx, wy = gx.copy(), gy.copy()
        # in the rows, goal elsewhere: leave along this alley
        leave = r_in & ((ra != ga) | ~g_in)
        wx = np.where(leave, side_goal, wx)
        wy = np.where(leave, ya_r, wy)
        # in a headland, goal in the rows: go to the goal alley's mouth on this side
        at_mouth = np.abs(y - ya_g) < 0.6
        enter = ~r_in & g_in & ~at_mouth
        wx = np.where(enter, side_here, wx)
        wy = np.where(enter, ya_g, wy)
        # in a headland, goal in the other headland: cross through the nearest alley
        cross = ~r_in & ~g_in & (np.abs(side_here - np.where(gx < (xl + xr) / 2, xl, xr)) > 1)
        wx = np.where(cross, np.where(side_here == xl, xr, xl), wx)
        wy = np.where(cross, ya_r, wy)
        return np.stack([wx, wy], axis=1), ~(leave | enter | cross)

    def command(self, xy: np.ndarray, heading: np.ndarray, goal: np.ndarray,
                prox: np.ndarray, v_max: np.ndarray, w_max: np.ndarray,
                stop_radius: np.ndarray, moving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands ``(v, ω)`` of shape ``(R,)``; robots with ``moving`` False get 0."""
        wp, final = self.waypoint(xy, goal)
        d = wp - xy
        adx, ady = np.abs(d[:, 0]), np.abs(d[:, 1])
        along_x = adx >= ady  # travelling along an alley (x) or a headland (y)
        sx, sy = np.sign(d[:, 0]), np.sign(d[:, 1])
        off = np.where(self.overtake_left > 0, -LANE_OFFSET, LANE_OFFSET)
        lane_x = np.where(along_x, xy[:, 0] + sx * np.minimum(LOOKAHEAD, adx),
                          wp[:, 0] + sy * off)
        lane_y = np.where(along_x, wp[:, 1] - sx * off,
                          xy[:, 1] + sy * np.minimum(LOOKAHEAD, ady))
        goal_dist = np.hypot(goal[:, 0] - xy[:, 0], goal[:, 1] - xy[:, 1])
        near_goal = final & (goal_dist < LOOKAHEAD)
        aim_x = np.where(near_goal, goal[:, 0], lane_x)
        aim_y = np.where(near_goal, goal[:, 1], lane_y)
        err = np.arctan2(aim_y - xy[:, 1], aim_x - xy[:, 0]) - heading
        err = (err + np.pi) % (2 * np.pi) - np.pi
        w = np.clip(TURN_GAIN * err, -w_max, w_max)
        v = v_max * np.where(np.abs(err) > ARC_THRESHOLD, 0.2 * np.maximum(np.cos(err), 0), 1.0)
        v = np.minimum(v, APPROACH_GAIN * goal_dist + 0.05)
        if prox.shape[1]:
            front = prox[:, self.front].min(axis=1)
            blocked = moving & (front < AVOID_DIST) & (front < goal_dist)
            self.wait = np.where(blocked, self.wait + self.dt, 0.0)
            late = (self.wait > WAIT_BEFORE_AVOID) & (self.avoid_left <= 0)
            overtaking = self.overtake_left > 0
            self.overtake_left = np.where(late & ~overtaking, OVERTAKE_TIME,
                                          np.maximum(self.overtake_left - self.dt, 0.0))
            self.wait = np.where(late & ~overtaking, 0.0, self.wait)
            start = late & overtaking
            if start.any():
                lsum = prox[:, self.left].sum(axis=1)
                rsum = prox[:, self.right].sum(axis=1)
                self.turn = np.where(start, np.where(lsum >= rsum, 1.0, -1.0), self.turn)
                self.avoid_left = np.where(start, AVOID_HOLD, self.avoid_left)
                self.wait = np.where(start, 0.0, self.wait)
            avoiding = self.avoid_left > 0
            self.avoid_left = np.maximum(self.avoid_left - self.dt, 0.0)
            v = np.where(blocked & ~avoiding, 0.0, v)
            w = np.where(blocked & ~avoiding, 0.0, w)
            v = np.where(avoiding, np.where(front > 0.1, AVOID_SPEED * v_max, 0.0), v)
            w = np.where(avoiding, self.turn * w_max, w)
        arrived = goal_dist <= stop_radius
        ok = moving & ~arrived
        return np.where(ok, v, 0.0), np.where(ok, w, 0.0)
