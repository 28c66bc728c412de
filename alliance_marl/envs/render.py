"""Top-down rendering of the orchard. Reads world state only; never called by ``step``.

``rgb_array`` frames are drawn with numpy alone (no extra dependency). The map, on
the left: trees (green), pickers (orange; the bar above shows basket fill; red when
their basket waits), open pickup points (magenta), bases (blue squares), robots
coloured from white (empty) to dark red (full) with a heading tick and their index,
grey when failed, and a line from each robot to its current target (purple to a
task, dark blue to a base). The panel, on the right: simulated time, tasks done and
published, apples delivered, a legend, and one line per robot with its load,
capacity and what it is doing. ``human`` mode shows the frames in a pygame window
(``pip install alliance_marl[render]``). With the pybullet camera views the camera
image takes the map's place and the panel stays.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.font5x7 import ADVANCE, HEIGHT, draw_text
from alliance_marl.envs.obs_layout import (
    PHASE_LOADING,
    PHASE_UNLOADING,
    STATUS_FAILED,
    STATUS_NOT_DEPLOYED,
    STATUS_STALLED,
    TARGET_BASE,
    TARGET_TASK,
)

PX_PER_M = 12


TEXT_SCALE = 2
LINE = (HEIGHT + 1) * TEXT_SCALE  # text line height [px]
PANEL_CHARS = 24  # panel width in characters
SOIL, TREE, BASE = (222, 205, 160), (34, 120, 40), (90, 130, 220)
PICKER, WAITING, PICKUP = (240, 150, 30), (220, 40, 40), (200, 0, 200)
TO_TASK, TO_BASE, FAILED = (120, 0, 120), (0, 0, 160), (128, 128, 128)
PANEL, INK = (250, 250, 245), (20, 20, 20)


def robot_colour(load: float, capacity: float, failed: bool) -> tuple[int, int, int]:
    """White (empty) to dark red (full); grey when failed."""
    if failed:
        return FAILED
    frac = min(max(load / max(capacity, 1e-9), 0.0), 1.0)
    return 255 - int(100 * frac), int(255 * (1 - frac)), int(255 * (1 - frac))


class Renderer:
    """Draws frames of one orchard layout: :meth:`draw` (the numpy map) or
    :meth:`compose` (any ``(h, w, 3)`` image of the map's size, e.g. a camera frame)
    with the panel beside it. ``w``, ``h`` are the map's size in pixels; ``frame_w``,
    ``frame_h`` the whole frame's."""

    def __init__(self, cfg, layout, px_per_m: int = PX_PER_M) -> None:
        self.cfg = cfg
        self.lay = layout
        self.s = px_per_m
        self.w = int(np.ceil(layout.width * px_per_m))
        self.h = int(np.ceil(layout.height * px_per_m))
        self._yy, self._xx = np.mgrid[0:self.h, 0:self.w]
        self._background = self._draw_static()
        self._screen = None
        self.panel_w = PANEL_CHARS * ADVANCE * TEXT_SCALE + 2 * LINE
        n_lines = 3 + 1 + len(self._legend()) + 1 + cfg.n_robots
        self.frame_w = self.w + self.panel_w
        self.frame_h = max(self.h, (n_lines + 1) * LINE)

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
        img = np.full((self.h, self.w, 3), SOIL, dtype=np.uint8)
        self._disc(img, self.lay.tree_xy, self.lay.tree_radius, TREE)
        half = self.cfg.base_radius
        for bx, by in self.lay.base_xy:
            corners = np.array([[bx - half, by + half], [bx + half, by - half]])
            (c0, r0), (c1, r1) = self._px(corners)
            img[int(max(r0, 0)):int(r1), int(max(c0, 0)):int(c1)] = BASE
        return img

    def draw(self, world) -> np.ndarray:
        """The whole frame: the numpy map and the panel."""
        return self.compose(self.draw_map(world), world)

    def draw_map(self, world) -> np.ndarray:
        """The map alone, ``(h, w, 3)`` uint8."""
        img = self._background.copy()
        pk = world.pickers
        for i in range(pk.n):
            waiting = pk.waiting_task[i] >= 0
            self._disc(img, pk.xy[i:i + 1], self.cfg.picker_radius,
                       WAITING if waiting else PICKER)
            fill = 1.0 if waiting else 1.0 - max(pk.fill_end[i] - world.t, 0) / max(
                self.cfg.fill_time_mean, 1e-9)
            (cx, cy) = self._px(pk.xy[i])[0]
            bar = int(min(max(fill, 0.0), 1.0) * 10)
            y = int(cy - self.s * 0.6)
            if 0 <= y < self.h:
                img[y, int(max(cx - 5, 0)):int(min(cx - 5 + bar, self.w))] = (20, 20, 20)
        tasks = world.tasks
        for j in np.flatnonzero(tasks.state[: tasks.n] == 1):
            self._disc(img, tasks.pickup[j:j + 1], 0.15, PICKUP)
        pose = world.backend.pose
        st = world.faults.status
        for r in range(world.n):
            if st[r] == STATUS_NOT_DEPLOYED:
                continue
            if world.target_kind[r] == TARGET_TASK:
                self._line(img, pose[r, :2], tasks.pickup[world.target_id[r]], TO_TASK)
            elif world.target_kind[r] == TARGET_BASE:
                self._line(img, pose[r, :2], world.layout.base_xy[world.target_id[r]],
                           TO_BASE)
            colour = robot_colour(world.load[r], world.capacity[r], st[r] == STATUS_FAILED)
            self._disc(img, pose[r:r + 1, :2], self.cfg.robot_radius, colour)
            tip = pose[r, :2] + self.cfg.robot_radius * np.array(
                [np.cos(pose[r, 2]), np.sin(pose[r, 2])])
            self._line(img, pose[r, :2], tip, (0, 0, 0))
            cx, cy = self._px(pose[r, :2])[0]
            rr = self.cfg.robot_radius * self.s
            draw_text(img, int(cx + rr + 1), int(cy - rr - 7), str(r), INK)
        return img

    # ------------------------------------------------------------------ panel
    def _legend(self) -> list[tuple[str, tuple[int, int, int], str]]:
        """(shape, colour, label) of each legend entry."""
        return [("disc", TREE, "tree"), ("disc", PICKER, "picker filling"),
                ("disc", WAITING, "basket waiting"), ("dot", PICKUP, "pickup point"),
                ("square", BASE, "base"), ("disc", robot_colour(0, 1, False), "robot, empty"),
                ("disc", robot_colour(1, 1, False), "robot, full"),
                ("disc", FAILED, "robot, failed"), ("line", TO_TASK, "going to a task"),
                ("line", TO_BASE, "going to a base")]

    def _swatch(self, img: np.ndarray, x: int, y: int, shape: str, colour) -> None:
        size = LINE - 4
        cy, cx = y + size // 2, x + size // 2
        yy, xx = np.mgrid[0:size, 0:size]
        if shape == "square":
            m = np.ones((size, size), dtype=bool)
        elif shape == "line":
            m = np.abs(yy - size // 2) <= 1
        else:
            r = size / 2 if shape == "disc" else size / 4
            m = (yy - size / 2 + 0.5) ** 2 + (xx - size / 2 + 0.5) ** 2 <= r * r
        img[cy - size // 2:cy - size // 2 + size, cx - size // 2:cx - size // 2 + size][m] = \
            colour
        if shape == "disc" and colour[1] > 200:  # outline the white robot
            ring = m & ((yy - size / 2 + 0.5) ** 2 + (xx - size / 2 + 0.5) ** 2
                        >= (size / 2 - 1.5) ** 2)
            img[y:y + size, x:x + size][ring] = INK

    @staticmethod
    def robot_doing(world, r: int) -> str:
        """What robot ``r`` is doing, in a few words (the panel's robot lines)."""
        st = world.faults.status[r]
        if st == STATUS_NOT_DEPLOYED:
            return "not deployed"
        if st == STATUS_FAILED:
            return "failed"
        if st == STATUS_STALLED:
            return "stalled"
        ph = world.phase[r]
        if ph == PHASE_LOADING:
            return "loading"
        if ph == PHASE_UNLOADING:
            return "unloading"
        k, j = world.target_kind[r], world.target_id[r]
        if k == TARGET_TASK:
            return f"> task {j}"
        if k == TARGET_BASE:
            return f"> base {j}"
        return "idle"

    def compose(self, map_img: np.ndarray, world) -> np.ndarray:
        """``map_img`` (the map's size) with the panel on its right."""
        frame = np.empty((self.frame_h, self.frame_w, 3), dtype=np.uint8)
        frame[:] = PANEL
        frame[:self.h, :self.w] = map_img
        x0, y = self.w + LINE, LINE // 2
        tasks = world.tasks

        def line(text: str, colour=INK, swatch=None, indent: int = 0) -> None:
            nonlocal y
            x = x0 + indent
            if swatch is not None:
                self._swatch(frame, x, y, *swatch)
                x += LINE + 2
            draw_text(frame, x, y + TEXT_SCALE, text, colour, TEXT_SCALE)
            y += LINE

        line(f"t = {world.t:.1f} s")
        line(f"tasks {tasks.n_completed} done / {tasks.n}")
        line(f"apples delivered {int(world.delivered)}")
        y += LINE // 2
        for shape, colour, label in self._legend():
            line(label, swatch=(shape, colour))
        y += LINE // 2
        st = world.faults.status
        for r in range(world.n):
            col = robot_colour(world.load[r], world.capacity[r], st[r] == STATUS_FAILED)
            line(f"{r}: {world.load[r]:g}/{world.capacity[r]:g} {self.robot_doing(world, r)}",
                 swatch=("disc", col))
        return frame

    def show(self, frame: np.ndarray) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on extras
            raise ImportError("render_mode='human' needs pygame: "
                              "pip install 'alliance_marl[render]'") from exc
        if self._screen is None:
            pygame.init()
            self._screen = pygame.display.set_mode((frame.shape[1], frame.shape[0]))
        surf = pygame.surfarray.make_surface(frame.swapaxes(0, 1))
        self._screen.blit(surf, (0, 0))
        pygame.event.pump()
        pygame.display.flip()

    def close(self) -> None:
        if self._screen is not None:
            import pygame

            pygame.display.quit()
            self._screen = None
