"""Top-down rendering of the orchard. Reads world state only; never called by ``step``.

``rgb_array`` frames are drawn with numpy alone (no extra dependency): trees (green),
pickers (orange, the bar above shows basket fill; red when waiting), bases (blue
squares), robots coloured from white (empty) to dark red (full) with a heading tick,
grey when failed, and a line from each robot to its current target. ``human`` mode
shows the frames in a pygame window (``pip install alliance_marl[render]``).
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.obs_layout import (
    STATUS_FAILED,
    STATUS_NOT_DEPLOYED,
    TARGET_BASE,
    TARGET_TASK,
)

PX_PER_M = 12


class Renderer:
    def __init__(self, cfg, layout, px_per_m: int = PX_PER_M) -> None:
        self.cfg = cfg
        self.lay = layout
        self.s = px_per_m
        self.w = int(np.ceil(layout.width * px_per_m))
        self.h = int(np.ceil(layout.height * px_per_m))
        self._yy, self._xx = np.mgrid[0:self.h, 0:self.w]
        self._background = self._draw_static()
        self._screen = None

    def _px(self, xy: np.ndarray) -> np.ndarray:
        """World [m] → pixel (col, row), y up."""
        xy = np.atleast_2d(xy)
        return np.stack([xy[:, 0] * self.s, self.h - 1 - xy[:, 1] * self.s], axis=1)

    def _disc(self, img: np.ndarray, centres: np.ndarray, radius_m: float, colour) -> None:
        r = max(1.0, radius_m * self.s)
        for cx, cy in self._px(centres):
            x0, x1 = int(max(cx - r - 1, 0)), int(min(cx + r + 2, self.w))
            y0, y1 = int(max(cy - r - 1, 0)), int(min(cy + r + 2, self.h))
            if x0 >= x1 or y0 >= y1:
                continue
            m = (self._xx[y0:y1, x0:x1] - cx) ** 2 + (self._yy[y0:y1, x0:x1] - cy) ** 2 <= r * r
            img[y0:y1, x0:x1][m] = colour

    def _line(self, img: np.ndarray, a: np.ndarray, b: np.ndarray, colour) -> None:
        (ax, ay), (bx, by) = self._px(a)[0], self._px(b)[0]
        n = int(max(abs(bx - ax), abs(by - ay))) + 1
        xs = np.clip(np.linspace(ax, bx, n).astype(int), 0, self.w - 1)
        ys = np.clip(np.linspace(ay, by, n).astype(int), 0, self.h - 1)
        img[ys, xs] = colour

    def _draw_static(self) -> np.ndarray:
        img = np.full((self.h, self.w, 3), (222, 205, 160), dtype=np.uint8)  # soil
        self._disc(img, self.lay.tree_xy, self.lay.tree_radius, (34, 120, 40))
        half = self.cfg.base_radius
        for bx, by in self.lay.base_xy:
            corners = np.array([[bx - half, by + half], [bx + half, by - half]])
            (c0, r0), (c1, r1) = self._px(corners)
            img[int(max(r0, 0)):int(r1), int(max(c0, 0)):int(c1)] = (90, 130, 220)
        return img

    def draw(self, world) -> np.ndarray:
        img = self._background.copy()
        pk = world.pickers
        for i in range(pk.n):
            waiting = pk.waiting_task[i] >= 0
            self._disc(img, pk.xy[i:i + 1], self.cfg.picker_radius,
                       (220, 40, 40) if waiting else (240, 150, 30))
            fill = 1.0 if waiting else 1.0 - max(pk.fill_end[i] - world.t, 0) / max(
                self.cfg.fill_time_mean, 1e-9)
            (cx, cy) = self._px(pk.xy[i])[0]
            bar = int(min(max(fill, 0.0), 1.0) * 10)
            y = int(cy - self.s * 0.6)
            if 0 <= y < self.h:
                img[y, int(max(cx - 5, 0)):int(min(cx - 5 + bar, self.w))] = (20, 20, 20)
        tasks = world.tasks
        for j in np.flatnonzero(tasks.state[: tasks.n] == 1):
            self._disc(img, tasks.pickup[j:j + 1], 0.15, (200, 0, 200))
        pose = world.backend.pose
        st = world.faults.status
        for r in range(world.n):
            if st[r] == STATUS_NOT_DEPLOYED:
                continue
            if world.target_kind[r] == TARGET_TASK:
                self._line(img, pose[r, :2], tasks.pickup[world.target_id[r]], (120, 0, 120))
            elif world.target_kind[r] == TARGET_BASE:
                self._line(img, pose[r, :2], world.layout.base_xy[world.target_id[r]],
                           (0, 0, 160))
            frac = world.load[r] / max(world.capacity[r], 1e-9)
            colour = (128, 128, 128) if st[r] == STATUS_FAILED else (
                255 - int(100 * frac), int(255 * (1 - frac)), int(255 * (1 - frac)))
            self._disc(img, pose[r:r + 1, :2], self.cfg.robot_radius, colour)
            tip = pose[r, :2] + self.cfg.robot_radius * np.array(
                [np.cos(pose[r, 2]), np.sin(pose[r, 2])])
            self._line(img, pose[r, :2], tip, (0, 0, 0))
        return img

    def show(self, frame: np.ndarray) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on extras
            raise ImportError("render_mode='human' needs pygame: "
                              "pip install 'alliance_marl[render]'") from exc
        if self._screen is None:
            pygame.init()
            self._screen = pygame.display.set_mode((self.w, self.h))
        surf = pygame.surfarray.make_surface(frame.swapaxes(0, 1))
        self._screen.blit(surf, (0, 0))
        pygame.event.pump()
        pygame.display.flip()

    def close(self) -> None:
        if self._screen is not None:
            import pygame

            pygame.display.quit()
            self._screen = None
