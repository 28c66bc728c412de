"""Kinematic backend: unicycle integration with collision prevention.

Each step a robot's heading turns by ``ω·dt`` and it moves ``v·dt`` along the new
heading. A move that would bring the robot closer than contact distance to a tree,
picker, another robot or the field edge is cancelled (the robot only rotates), so
bodies never interpenetrate; moves that increase the distance are always allowed,
so bodies in contact can separate. A collision is counted when a robot becomes
blocked by an obstacle class it was not blocked by on the previous step.

Trees sit on a lattice, so only the nearest tree can touch a robot, and the rays
test a precomputed window of lattice trees around the robot's cell; pickers and
robots are tested pairwise. Contact checks take the exact (slower) path only when
some body is within contact distance.

The motion step and the rays are kernels of :mod:`alliance_marl.envs.core.kernels`
(``motion_step_py``, ``proximity_py``), compiled unless ``OrchardConfig.kernels`` is
``"python"``; with the kinematic backend the world calls the motion step inside its
drive kernel.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.backends.base import MotionResult, ray_offsets
from alliance_marl.envs.core import kernels as kk


class KinematicBackend:
    name = "kinematic"

    def __init__(self, cfg, layout) -> None:
        self.cfg = cfg
        self.lay = layout
        n = cfg.n_robots
        self.n = n
        self.r = float(cfg.robot_radius)
        self.ray_offsets = ray_offsets(cfg)
        self.ray_range = float(cfg.ray_range)
        self.pose = np.zeros((n, 3))
        self.picker_xy = np.zeros((0, 2))
        self._prev_hit = np.zeros((3, n), dtype=bool)
        lim_tree2 = (self.r + layout.tree_radius) ** 2
        # static ray window per lattice cell: (n_cells, Ow, 2) tree centres
        rows, cols = np.meshgrid(np.arange(layout.n_rows), np.arange(layout.n_cols),
                                 indexing="ij")
        cell_xy = np.stack([layout.x0 + cols.ravel() * layout.tree_spacing,
                            layout.y0 + rows.ravel() * layout.row_spacing], axis=1)
        # a robot is within half a pitch of its cell's tree; a tree it can see is
        # within ray_range + r + tree_radius of the robot
        reach = self.ray_range + self.r + layout.tree_radius
        d_rows = int(np.floor(reach / layout.row_spacing + 0.5))
        d_cols = int(np.floor(reach / layout.tree_spacing + 0.5))
        window = layout.tree_xy[layout.trees_near(cell_xy, d_rows, d_cols)]
        self.compiled = kk.use_compiled(cfg)
        """Whether the kernels run compiled (same results)."""
        self._motion = kk.kernel("motion_step", self.compiled)
        self._proximity = kk.kernel("proximity", self.compiled)
        # the lattice cell of a point: origin, pitch, last column and row, columns
        cell = (float(layout.x0), float(layout.y0), float(layout.tree_spacing),
                float(layout.row_spacing), float(layout.n_cols - 1),
                float(layout.n_rows - 1), layout.n_cols)
        self._kargs_ray = (window, *cell, layout.tree_radius ** 2)
        self._kargs_ray_tail = (cfg.picker_radius ** 2, self.r * self.r)
        self._kargs_ray_end = (self.r, self.ray_range, float(layout.width),
                               float(layout.height))
        self._kargs_motion = (self.r, float(layout.width - self.r),
                              float(layout.height - self.r), layout.tree_xy, *cell, lim_tree2)
        self._kargs_motion_tail = ((self.r + cfg.picker_radius) ** 2, (2 * self.r) ** 2)
        self.kernel_motion = (*self._kargs_motion, *self._kargs_motion_tail)
        """The motion kernel's constants (``motion_step_py``'s ``lo`` to ``lim_tree2``,
        then ``lim_pick2``, ``lim_rob2``), for callers that run it inside their own."""

    def reset(self, pose: np.ndarray, picker_xy: np.ndarray) -> None:
        self.pose = np.array(pose, dtype=np.float64)
        self.move_pickers(picker_xy)
        self._prev_hit[:] = False

    def move_pickers(self, picker_xy: np.ndarray) -> None:
        self.picker_xy = np.array(picker_xy, dtype=np.float64).reshape(-1, 2)

    @property
    def prev_hit(self) -> np.ndarray:
        """(3, R) bool: the collision classes blocked on the last step (updated in place
        by the compiled motion kernel)."""
        return self._prev_hit

    def place(self, robot: int, pose: np.ndarray) -> None:
        self.pose[robot] = pose

    # ------------------------------------------------------------------ motion
    def step(self, v: np.ndarray, w: np.ndarray, present: np.ndarray,
             dt: float) -> MotionResult:
        new, vo, wo, dist, rising = self._motion(
            self.pose, v, w, present, float(dt), *self._kargs_motion, self.picker_xy,
            *self._kargs_motion_tail, self._prev_hit)
        self.pose = new
        return MotionResult(vo, wo, dist, rising[0], rising[1], rising[2])

    # ------------------------------------------------------------------ sensing
    def proximity(self, present: np.ndarray) -> np.ndarray:
        return self._proximity(self.pose, self.ray_offsets, *self._kargs_ray, self.picker_xy,
                               *self._kargs_ray_tail, present, *self._kargs_ray_end)

    def close(self) -> None:
        pass
