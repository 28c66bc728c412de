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

The motion step and the rays run as numpy array code or, with
``OrchardConfig.kernels`` ``"numba"`` (or ``"auto"`` with numba installed), as the
compiled loops of :mod:`alliance_marl.envs.core.kernels`; both give bit-identical
results (:attr:`KinematicBackend.compiled` says which runs).
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.backends.base import MotionResult, ray_offsets
from alliance_marl.envs.core import kernels as kk

_TWO_PI = 2 * np.pi
_SCALAR_CELLS = 8  # up to this many points, cells are computed with Python scalars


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
        self._eye = np.eye(n, dtype=bool)
        self._origin = np.array([layout.x0, layout.y0])
        self._pitch = np.array([layout.tree_spacing, layout.row_spacing])
        self._cells_max = np.array([layout.n_cols - 1, layout.n_rows - 1])
        self._cell_consts = (float(layout.x0), float(layout.y0), float(layout.tree_spacing),
                             float(layout.row_spacing), layout.n_cols - 1, layout.n_rows - 1,
                             layout.n_cols)
        self._lo = np.full(2, self.r)
        self._hi = np.array([layout.width - self.r, layout.height - self.r])
        self._lim_tree2 = (self.r + layout.tree_radius) ** 2
        self._lim_pick2 = (self.r + cfg.picker_radius) ** 2
        self._lim_rob2 = (2 * self.r) ** 2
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
        self._window = layout.tree_xy[layout.trees_near(cell_xy, d_rows, d_cols)]
        self._n_win = self._window.shape[1]
        self._n_pk = -1
        self._size = np.array([layout.width, layout.height])
        self._zeros = np.zeros(n)
        self._false = np.zeros(n, dtype=bool)
        self.compiled = kk.use_compiled(cfg)
        """Whether the numba kernels run (:mod:`.kernels`); same results."""
        # the compiled kernels' constant arguments
        x0, y0, sx, sy, cmax, rmax, nc = self._cell_consts
        cell = (x0, y0, sx, sy, float(cmax), float(rmax), nc)
        self._kargs_ray = (self._window, *cell, layout.tree_radius ** 2)
        self._kargs_ray_tail = (cfg.picker_radius ** 2, self.r * self.r)
        self._kargs_ray_end = (self.r, self.ray_range, float(layout.width),
                               float(layout.height))
        self._kargs_motion = (self.r, float(self._hi[0]), float(self._hi[1]),
                              layout.tree_xy, *cell, self._lim_tree2)
        self.kernel_motion = (*self._kargs_motion, self._lim_pick2, self._lim_rob2)
        """The motion kernel's constants (``motion_step_py``'s ``lo`` to ``lim_tree2``,
        then ``lim_pick2``, ``lim_rob2``), for callers that run it inside their own."""

    def reset(self, pose: np.ndarray, picker_xy: np.ndarray) -> None:
        self.pose = np.array(pose, dtype=np.float64)
        self.move_pickers(picker_xy)
        self._prev_hit[:] = False

    def move_pickers(self, picker_xy: np.ndarray) -> None:
        self.picker_xy = np.array(picker_xy, dtype=np.float64).reshape(-1, 2)
        n_pk, n_win = len(self.picker_xy), self._n_win
        if n_pk != self._n_pk:
            self._n_pk = n_pk
            self._rad2 = np.concatenate([
                np.full((self.n, n_win), self.lay.tree_radius ** 2),
                np.full((self.n, n_pk), self.cfg.picker_radius ** 2),
                np.full((self.n, self.n), self.r ** 2)], axis=1)
            self._rad2_key = None
            self._robot_cols = slice(n_win + n_pk, n_win + n_pk + self.n)
            self._cen = np.zeros((self.n, n_win + n_pk + self.n, 2))
            self._win_cells: list[int] | None = None  # cells whose trees are in _cen
        self._cen[:, n_win:n_win + n_pk] = self.picker_xy

    @property
    def prev_hit(self) -> np.ndarray:
        """(3, R) bool: the collision classes blocked on the last step (updated in place
        by the compiled motion kernel)."""
        return self._prev_hit

    def place(self, robot: int, pose: np.ndarray) -> None:
        self.pose[robot] = pose

    def _cell(self, xy: np.ndarray) -> np.ndarray | list[int]:
        """Lattice cell (nearest tree) of each point, round half to even (``np.rint``)."""
        if len(xy) <= _SCALAR_CELLS:  # a few points: scalar arithmetic is cheaper
            x0, y0, sx, sy, cmax, rmax, nc = self._cell_consts
            out = []
            for x, y in xy.tolist():
                c = min(max(round((x - x0) / sx), 0), cmax)
                r = min(max(round((y - y0) / sy), 0), rmax)
                out.append(r * nc + c)
            return out
        ij = np.rint((xy - self._origin) / self._pitch)
        ij = np.minimum(np.maximum(ij, 0), self._cells_max).astype(np.intp)
        return ij[:, 1] * self.lay.n_cols + ij[:, 0]

    # ------------------------------------------------------------------ motion
    def step(self, v: np.ndarray, w: np.ndarray, present: np.ndarray,
             dt: float) -> MotionResult:
        if self.compiled:
            new, vo, wo, dist, rising = kk.kernel("motion_step")(
                self.pose, v, w, present, float(dt), *self._kargs_motion, self.picker_xy,
                self._lim_pick2, self._lim_rob2, self._prev_hit)
            self.pose = new
            return MotionResult(vo, wo, dist, rising[0], rising[1], rising[2])
        p = self.pose
        theta = (p[:, 2] + w * dt + np.pi) % _TWO_PI - np.pi
        step = v * dt
        moving = (step != 0) & present
        new = p.copy()
        new[:, 2] = np.where(present, theta, p[:, 2])
        if not moving.any():
            self.pose = new
            self._prev_hit[:] = False
            z = self._zeros
            return MotionResult(z, np.where(present, w, 0.0), z, self._false, self._false,
                                self._false)
        xy = p[:, :2]
        heading = np.empty((self.n, 2))
        np.cos(theta, out=heading[:, 0])
        np.sin(theta, out=heading[:, 1])
        cand = xy + step[:, None] * heading
        blocked = ((cand < self._lo) | (cand > self._hi)).any(axis=1)
        # nearest lattice tree
        tree = self.lay.tree_xy[self._cell(cand)]
        dn = cand - tree
        dn2 = (dn * dn).sum(axis=1)
        hit_tree = dn2 < self._lim_tree2
        if hit_tree.any():
            do = xy - tree
            hit_tree &= dn2 < (do * do).sum(axis=1)
        hit_picker = self._false
        if len(self.picker_xy):
            dn = cand[:, None, :] - self.picker_xy[None]
            dn2 = (dn * dn).sum(axis=2)
            close = dn2 < self._lim_pick2
            if close.any():
                do = xy[:, None, :] - self.picker_xy[None]
                hit_picker = (close & (dn2 < (do * do).sum(axis=2))).any(axis=1)
        hit_tree &= moving
        hit_picker = hit_picker & moving
        blocked = moving & (blocked | hit_tree | hit_picker)
        hit_robot = self._false
        if self.n > 1:
            hit_robot = self._robot_clashes(xy, cand, moving, blocked, present)
            blocked |= hit_robot
        go = moving & ~blocked
        new[go, :2] = cand[go]
        self.pose = new
        hits = np.empty((3, self.n), dtype=bool)
        hits[0], hits[1], hits[2] = hit_tree, hit_robot, hit_picker
        rising = hits & ~self._prev_hit
        self._prev_hit = hits
        return MotionResult(v=np.where(go, v, 0.0), w=np.where(present, w, 0.0),
                            distance=np.where(go, np.abs(step), 0.0), hit_tree=rising[0],
                            hit_robot=rising[1], hit_picker=rising[2])

    def _robot_clashes(self, xy, cand, moving, blocked, present) -> np.ndarray:
        """Robots whose move would bring them into contact with another robot's final
        position (a few fixpoint passes, since blocking one robot changes its final
        position)."""
        hit = self._false
        lim = self._lim_rob2
        fin = np.where((moving & ~blocked)[:, None], cand, xy)
        dn = cand[:, None, :] - fin[None, :, :]
        dn2 = (dn * dn).sum(axis=2)
        pair = present[None, :] & ~self._eye
        if not ((dn2 < lim) & pair).any():
            return hit
        hit = np.zeros(self.n, dtype=bool)
        for _ in range(self.n):
            fin = np.where((moving & ~blocked & ~hit)[:, None], cand, xy)
            dn = cand[:, None, :] - fin[None, :, :]
            dn2 = (dn * dn).sum(axis=2)
            do = xy[:, None, :] - fin[None, :, :]
            clash = moving & ~blocked & ~hit & (
                (dn2 < lim) & (dn2 < (do * do).sum(axis=2)) & pair).any(axis=1)
            if not clash.any():
                break
            hit = hit | clash
        return hit

    # ------------------------------------------------------------------ sensing
    def proximity(self, present: np.ndarray) -> np.ndarray:
        p = self.pose
        if self.compiled:
            return kk.kernel("proximity")(
                p, self.ray_offsets, *self._kargs_ray, self.picker_xy, *self._kargs_ray_tail,
                present, *self._kargs_ray_end)
        xy = p[:, :2]
        ang = p[:, 2:3] + self.ray_offsets  # (R, K)
        dirs = np.empty(ang.shape + (2,))
        np.cos(ang, out=dirs[..., 0])
        np.sin(ang, out=dirs[..., 1])
        # obstacles (R, O, 2): the static tree window of the robot's cell, then the
        # pickers (written by move_pickers), then the robots
        cen = self._cen
        cells = self._cell(xy)
        cells = cells if isinstance(cells, list) else cells.tolist()
        if cells != self._win_cells:  # a robot entered another lattice cell
            cen[:, :self._n_win] = self._window[cells]
            self._win_cells = cells
        cen[:, self._robot_cols] = xy
        rel = cen - xy[:, None, :]
        rad2 = self._ray_rad2(present)
        # (R, K, O) ray·centre products as two products and a sum (not matmul, whose
        # BLAS kernel may fuse them depending on the CPU)
        b = dirs[..., 0, None] * rel[:, None, :, 0] + dirs[..., 1, None] * rel[:, None, :, 1]
        c2 = (rel * rel).sum(axis=2) - rad2  # (R, O); huge where the body is not sensed
        disc = b * b - c2[:, None, :]
        hit = np.where((disc >= 0) & (b > 0), b - np.sqrt(np.abs(disc)), np.inf).min(axis=2)
        # field edges, unless every robot is beyond ray reach of all four (then they
        # cannot change a clamped reading); an axis-parallel ray never meets the edges
        # across it
        reach = self.ray_range + self.r
        if xy.min() < reach or (self._size - xy).min() < reach:
            ds = np.where(dirs == 0, 1e-300, dirs)
            lim = np.where(ds > 0, self._size - xy[:, None, :], -xy[:, None, :]) / ds
            hit = np.minimum(hit, lim.min(axis=2))
        return np.minimum(np.maximum(hit - self.r, 0.0), self.ray_range)

    def _ray_rad2(self, present: np.ndarray) -> np.ndarray:
        """(R, O) squared radii of the obstacles each robot's rays can hit; a robot never
        senses itself or robots not in the field (their radius is made hugely negative).
        Cached until ``present`` changes."""
        key = present.tobytes()
        if key != self._rad2_key:
            rad2 = self._rad2.copy()
            if self.n > 1:
                rad2[:, self._robot_cols] = np.where(self._eye | ~present[None, :], -1e300,
                                                     self.r * self.r)
            self._rad2_key, self._rad2_cur = key, rad2
        return self._rad2_cur

    def close(self) -> None:
        pass
