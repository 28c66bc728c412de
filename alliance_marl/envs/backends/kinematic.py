"""Kinematic numpy backend: unicycle integration with collision prevention.

Each step a robot's heading turns by ``ω·dt`` and it moves ``v·dt`` along the new
heading. A move that would bring the robot closer than contact distance to a tree,
picker, another robot or the field edge is cancelled (the robot only rotates), so
bodies never interpenetrate; moves that increase the distance are always allowed,
so bodies in contact can separate. A collision is counted when a robot becomes
blocked by an obstacle class it was not blocked by on the previous step.

Trees sit on a lattice, so only the nearest tree can touch a robot and rays test
a small window of lattice trees; pickers and robots are tested pairwise.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.backends.base import MotionResult


class KinematicBackend:
    name = "kinematic"

    def __init__(self, cfg, layout) -> None:
        self.cfg = cfg
        self.layout = layout
        self.r = float(cfg.robot_radius)
        n = cfg.n_rays
        self.ray_offsets = (np.zeros(1) if n == 1 else
                            np.linspace(-cfg.ray_fov / 2, cfg.ray_fov / 2, n))
        self.ray_range = float(cfg.ray_range)
        self.pose = np.zeros((cfg.n_robots, 3))
        self.picker_xy = np.zeros((0, 2))
        self._prev_hit = np.zeros((3, cfg.n_robots), dtype=bool)
        self._eye = np.eye(cfg.n_robots, dtype=bool)

    def reset(self, pose: np.ndarray, picker_xy: np.ndarray) -> None:
        self.pose = np.array(pose, dtype=np.float64)
        self.picker_xy = np.array(picker_xy, dtype=np.float64).reshape(-1, 2)
        self._prev_hit[:] = False

    def move_pickers(self, picker_xy: np.ndarray) -> None:
        self.picker_xy = np.array(picker_xy, dtype=np.float64).reshape(-1, 2)

    def place(self, robot: int, pose: np.ndarray) -> None:
        self.pose[robot] = pose

    # ------------------------------------------------------------------ motion
    def step(self, v: np.ndarray, w: np.ndarray, present: np.ndarray,
             dt: float) -> MotionResult:
        lay, r = self.layout, self.r
        p = self.pose
        theta = p[:, 2] + w * dt
        theta = (theta + np.pi) % (2 * np.pi) - np.pi
        step = v * dt
        cand = p[:, :2] + step[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        moving = (step != 0) & present
        # walls: keep the whole footprint inside the field
        out = ((cand[:, 0] < r) | (cand[:, 0] > lay.width - r) | (cand[:, 1] < r)
               | (cand[:, 1] > lay.height - r))
        # nearest lattice tree
        ti = lay.nearest_tree(cand)
        tc = lay.tree_xy[ti]
        d_new = np.hypot(cand[:, 0] - tc[:, 0], cand[:, 1] - tc[:, 1])
        d_old = np.hypot(p[:, 0] - tc[:, 0], p[:, 1] - tc[:, 1])
        lim = r + lay.tree_radius
        hit_tree = moving & (d_new < lim) & (d_new < d_old)
        # pickers
        hit_picker = np.zeros_like(moving)
        if len(self.picker_xy):
            lim_p = r + self.cfg.picker_radius
            dn = np.linalg.norm(cand[:, None, :] - self.picker_xy[None], axis=2)
            do = np.linalg.norm(p[:, None, :2] - self.picker_xy[None], axis=2)
            hit_picker = moving & ((dn < lim_p) & (dn < do)).any(axis=1)
        blocked = moving & (out | hit_tree | hit_picker)
        # robots: resolve against the others' final positions (a few fixpoint passes)
        hit_robot = np.zeros_like(moving)
        if len(p) > 1 and moving.any():
            other = present[None, :] & present[:, None] & ~self._eye
            lim_r2 = (2 * r) ** 2
            for _ in range(4):
                fin = np.where((moving & ~blocked)[:, None], cand, p[:, :2])
                dn = ((cand[:, None, :] - fin[None, :, :]) ** 2).sum(-1)
                do = ((p[:, None, :2] - fin[None, :, :]) ** 2).sum(-1)
                clash = moving & ~blocked & ((dn < lim_r2) & (dn < do) & other).any(axis=1)
                if not clash.any():
                    break
                hit_robot |= clash
                blocked |= clash
        go = moving & ~blocked
        dist = np.where(go, np.abs(step), 0.0)
        new = p.copy()
        new[go, :2] = cand[go]
        new[present, 2] = theta[present]
        self.pose = new
        hits = np.stack([hit_tree, hit_robot, hit_picker])
        rising = hits & ~self._prev_hit
        self._prev_hit = hits
        return MotionResult(
            v=np.where(go, v, 0.0), w=np.where(present, w, 0.0), distance=dist,
            hit_tree=rising[0], hit_robot=rising[1], hit_picker=rising[2],
        )

    # ------------------------------------------------------------------ sensing
    def proximity(self, present: np.ndarray) -> np.ndarray:
        lay, r, rng = self.layout, self.r, self.ray_range
        p = self.pose
        n = len(p)
        ang = p[:, 2:3] + self.ray_offsets[None, :]  # (R, K)
        dx, dy = np.cos(ang), np.sin(ang)
        # obstacles per robot: lattice trees nearby, pickers, other robots
        ti = lay.trees_near(p[:, :2])
        centres = [lay.tree_xy[ti]]  # (R, Ot, 2)
        radii = [np.full(ti.shape, lay.tree_radius)]
        if len(self.picker_xy):
            centres.append(np.broadcast_to(self.picker_xy, (n,) + self.picker_xy.shape))
            radii.append(np.full((n, len(self.picker_xy)), self.cfg.picker_radius))
        if n > 1:
            centres.append(np.broadcast_to(p[:, :2], (n, n, 2)))
            rr = np.where(self._eye | ~present[None, :], -1.0, r)  # self / absent: no hit
            radii.append(rr)
        c = np.concatenate(centres, axis=1) - p[:, None, :2]  # (R, O, 2)
        rad = np.concatenate(radii, axis=1)  # (R, O)
        b = dx[:, :, None] * c[:, None, :, 0] + dy[:, :, None] * c[:, None, :, 1]  # (R,K,O)
        c2 = (c ** 2).sum(-1) - rad ** 2  # (R, O)
        disc = b * b - c2[:, None, :]
        valid = (disc >= 0) & (b > 0) & (rad[:, None, :] > 0)
        t = np.where(valid, b - np.sqrt(np.where(valid, disc, 0.0)), np.inf)
        hit = t.min(axis=2)
        # field edges
        with np.errstate(divide="ignore"):
            tx = np.where(dx > 0, (lay.width - p[:, 0:1]) / dx,
                          np.where(dx < 0, -p[:, 0:1] / dx, np.inf))
            ty = np.where(dy > 0, (lay.height - p[:, 1:2]) / dy,
                          np.where(dy < 0, -p[:, 1:2] / dy, np.inf))
        hit = np.minimum(hit, np.minimum(tx, ty))
        return np.clip(hit - r, 0.0, rng)

    def close(self) -> None:
        pass
