"""The orchard's lane map from the public config, for route-length estimates.

Every robot knows the orchard's layout, so policies may use it without breaking
decentralisation. Tree rows are walls: a robot in an alley that must reach another
alley drives out along its alley to a headland travel line, along the headland, and
into the goal's alley — the same lane route the built-in navigator takes. The
estimate (:meth:`FieldMap.route_length`, or :meth:`FieldMap.route` for one pair of
points) is the Manhattan length of that route (the cheaper headland side is taken);
inside one alley, or between two points on the same headland, it is the Manhattan /
straight distance. Robot-to-robot interference, turning and the keep-right lane
offset are ignored. Used by the baselines and by ALLIANCE's task features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FieldMap", "field_map"]


@dataclass(frozen=True)
class FieldMap:
    """The orchard's lane geometry (from the public config) for route estimates [m]."""

    y0: float  # y of the first tree row
    row_spacing: float
    n_rows: int
    band: tuple[float, float]  # x range in which a robot is between tree rows
    headland_x: tuple[float, float]  # x of the left / right headland travel lines

    @staticmethod
    def from_config(cfg: Any) -> FieldMap | None:
        """The lane map of an orchard config; ``None`` for envs without navigation."""
        return field_map(cfg)

    def alley(self, y: np.ndarray) -> np.ndarray:
        a = np.floor((np.asarray(y, dtype=np.float64) - self.y0) / self.row_spacing) + 1
        return np.clip(a, 0, self.n_rows)

    def route_length(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Lane-route length estimate from points ``p (..., 2)`` to ``q (..., 2)``
        (broadcast against each other) [m]."""
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        px, py, qx, qy = p[..., 0], p[..., 1], q[..., 0], q[..., 1]
        lo, hi = self.band
        xl, xr = self.headland_x
        p_in, q_in = (lo < px) & (px < hi), (lo < qx) & (qx < hi)
        dy = np.abs(py - qy)
        manhattan = np.abs(px - qx) + dy
        via = np.minimum(np.abs(px - xl) + np.abs(qx - xl),
                         np.abs(px - xr) + np.abs(qx - xr)) + dy
        same_alley = p_in & q_in & (self.alley(py) == self.alley(qy))
        here = np.where(np.abs(px - xl) <= np.abs(px - xr), xl, xr)
        from_headland = np.abs(px - here) + np.abs(here - qx) + dy
        return np.where(p_in, np.where(same_alley, manhattan, via),
                        np.where(q_in, from_headland, manhattan))


    def route(self, px: float, py: float, qx: float, qy: float) -> float:
        """:meth:`route_length` of one pair of points, in plain Python floats [m]
        (for per-step use on a handful of points, where numpy's call overhead
        dominates; ``tests/policies/test_task_params.py`` checks both agree)."""
        lo, hi = self.band
        xl, xr = self.headland_x
        dy = abs(py - qy)
        p_in = lo < px < hi
        if p_in:
            q_in = lo < qx < hi
            if q_in and self._alley1(py) == self._alley1(qy):
                return abs(px - qx) + dy
            return min(abs(px - xl) + abs(qx - xl), abs(px - xr) + abs(qx - xr)) + dy
        if lo < qx < hi:
            here = xl if abs(px - xl) <= abs(px - xr) else xr
            return abs(px - here) + abs(here - qx) + dy
        return abs(px - qx) + dy

    def _alley1(self, y: float) -> float:
        a = math.floor((y - self.y0) / self.row_spacing) + 1
        return min(max(a, 0), self.n_rows)


def field_map(cfg: Any) -> FieldMap | None:
    """The lane map of an orchard config, ``None`` for envs without navigation."""
    need = ("n_rows", "trees_per_row", "tree_spacing", "row_spacing", "headland",
            "tree_radius", "robot_radius")
    if not all(hasattr(cfg, k) for k in need):
        return None
    w = 2 * cfg.headland + (cfg.trees_per_row - 1) * cfg.tree_spacing
    margin = cfg.tree_radius + cfg.robot_radius + 0.2
    hl_in = min(cfg.headland / 2, cfg.tree_radius + cfg.robot_radius + 0.75)
    x_last = cfg.headland + (cfg.trees_per_row - 1) * cfg.tree_spacing
    return FieldMap(y0=float(cfg.headland), row_spacing=float(cfg.row_spacing),
                    n_rows=int(cfg.n_rows),
                    band=(float(cfg.headland - margin), float(x_last + margin)),
                    headland_x=(float(cfg.headland - hl_in), float(w - cfg.headland + hl_in)))
