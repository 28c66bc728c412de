"""Orchard geometry: the tree lattice, alleys, headlands, bases and picker slots.

Rows run along x. Row ``r`` lies at ``y = headland + r * row_spacing``; tree ``c`` of a
row at ``x = headland + c * tree_spacing``. Alley ``a`` (``0 .. n_rows``) is the lane
whose centre line is ``y = headland + (a - 1/2) * row_spacing``: alley 0 lies below
the first row, alley ``n_rows`` above the last. Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alliance_marl.envs.config import OrchardConfig


@dataclass(frozen=True)
class Layout:
    """Static geometry derived from an :class:`OrchardConfig`. Arrays are float64."""

    width: float
    height: float
    tree_xy: np.ndarray  # (T, 2) [m], row-major: index = row * trees_per_row + col
    tree_radius: float
    x0: float  # x of the first tree column [m]
    y0: float  # y of the first row [m]
    tree_spacing: float
    row_spacing: float
    n_rows: int
    n_cols: int
    base_xy: np.ndarray  # (B, 2) [m]
    headland_x: tuple[float, float]  # x of the left / right headland travel lines [m]
    rows_x_band: tuple[float, float]  # x range in which a robot is "between rows" [m]

    @classmethod
    def from_config(cls, cfg: OrchardConfig) -> Layout:
        w, h = cfg.field_size
        cols = cfg.headland + cfg.tree_spacing * np.arange(cfg.trees_per_row)
        rows = cfg.headland + cfg.row_spacing * np.arange(cfg.n_rows)
        xx, yy = np.meshgrid(cols, rows)
        tree_xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
        margin = cfg.tree_radius + cfg.robot_radius + 0.2
        # headland travel line: close enough to the row ends to leave room for bases
        hl_in = min(cfg.headland / 2, cfg.tree_radius + cfg.robot_radius + 0.75)
        return cls(
            width=w, height=h, tree_xy=tree_xy, tree_radius=cfg.tree_radius,
            x0=cfg.headland, y0=cfg.headland, tree_spacing=cfg.tree_spacing,
            row_spacing=cfg.row_spacing, n_rows=cfg.n_rows, n_cols=cfg.trees_per_row,
            base_xy=np.asarray(cfg.base_positions, dtype=np.float64).reshape(-1, 2),
            headland_x=(cfg.headland - hl_in, w - cfg.headland + hl_in),
            rows_x_band=(float(cols[0] - margin), float(cols[-1] + margin)),
        )

    # ------------------------------------------------------------------ lattice
    def alley_y(self, alley: np.ndarray | int) -> np.ndarray:
        """Centre line y of alley index ``alley`` [m]."""
        return self.y0 + (np.asarray(alley) - 0.5) * self.row_spacing

    def alley_of(self, y: np.ndarray) -> np.ndarray:
        """Alley index (0 .. n_rows) of the lane containing y."""
        a = np.floor((np.asarray(y) - self.y0) / self.row_spacing) + 1
        return np.clip(a, 0, self.n_rows).astype(np.int64)

    def nearest_tree(self, xy: np.ndarray) -> np.ndarray:
        """Index of the lattice tree nearest to each point ``xy (N, 2)`` -> ``(N,)``."""
        c = np.clip(np.rint((xy[:, 0] - self.x0) / self.tree_spacing), 0, self.n_cols - 1)
        r = np.clip(np.rint((xy[:, 1] - self.y0) / self.row_spacing), 0, self.n_rows - 1)
        return (r * self.n_cols + c).astype(np.int64)

    def trees_near(self, xy: np.ndarray, d_rows: int = 1, d_cols: int = 2) -> np.ndarray:
        """Indices of the trees in a (2*d_rows+1) x (2*d_cols+1) lattice window around
        each point: ``(N, K)``, with duplicates at the field edges (harmless)."""
        c = np.rint((xy[:, 0] - self.x0) / self.tree_spacing).astype(np.int64)
        r = np.rint((xy[:, 1] - self.y0) / self.row_spacing).astype(np.int64)
        dr = np.arange(-d_rows, d_rows + 1)
        dc = np.arange(-d_cols, d_cols + 1)
        rr = np.clip(r[:, None, None] + dr[None, :, None], 0, self.n_rows - 1)
        cc = np.clip(c[:, None, None] + dc[None, None, :], 0, self.n_cols - 1)
        return (rr * self.n_cols + cc).reshape(len(xy), -1)
