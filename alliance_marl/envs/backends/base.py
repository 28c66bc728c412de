"""The narrow physics interface the orchard world drives.

A backend owns the robots' bodies: it integrates commanded ``(v, ω)``, prevents and
reports collisions with trees, robots and pickers, and casts the proximity rays.
Everything else (tasks, loads, radio, faults, metrics) is shared core code.
Backends are chosen by ``OrchardConfig.physics`` through
:func:`alliance_marl.envs.backends.factory.make_backend`; this module imports no
backend, so the backends can import it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class MotionResult:
    """What one physics step did. Arrays have shape ``(R,)``."""

    v: np.ndarray  # achieved linear speed [m/s]
    w: np.ndarray  # achieved angular speed [rad/s]
    distance: np.ndarray  # distance travelled this step [m]
    hit_tree: np.ndarray  # bool: a move was blocked by a tree
    hit_robot: np.ndarray  # bool: ... by another robot
    hit_picker: np.ndarray  # bool: ... by a picker


class Backend(Protocol):
    name: str
    pose: np.ndarray  # (R, 3) true pose x [m], y [m], θ [rad]

    def reset(self, pose: np.ndarray, picker_xy: np.ndarray) -> None:
        """Place the robots ``(R, 3)`` and the pickers ``(P, 2)``."""

    def move_pickers(self, picker_xy: np.ndarray) -> None:
        """Pickers moved along their rows."""

    def place(self, robot: int, pose: np.ndarray) -> None:
        """Teleport one robot (a joiner appearing at a base)."""

    def step(self, v: np.ndarray, w: np.ndarray, present: np.ndarray,
             dt: float) -> MotionResult:
        """Apply commands ``v, w (R,)`` for ``dt`` seconds. Robots with ``present``
        False are not in the field (they neither move nor obstruct)."""

    def proximity(self, present: np.ndarray) -> np.ndarray:
        """Free distance along each ray from each robot's edge ``(R, n_rays)`` [m]."""

    def close(self) -> None:
        """Release resources."""


def ray_offsets(cfg) -> np.ndarray:
    """Ray angles relative to the heading ``(n_rays,)`` [rad], spread evenly over
    ``ray_fov`` (negative = right); a single ray points straight ahead. Every backend
    uses this layout."""
    k = cfg.n_rays
    return np.zeros(1) if k == 1 else np.linspace(-cfg.ray_fov / 2, cfg.ray_fov / 2, k)
