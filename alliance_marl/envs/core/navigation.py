"""The built-in reactive navigator of task mode: the thesis's Bug0, vectorised.

NavigateSafely: turn towards the goal; drive at full speed when the heading error is
small, on a slow arc when it exceeds ``arc_threshold``, and slow down on approach.
Avoid: while the forward rays see an obstacle nearer than ``avoid_dist`` (and
nearer than the goal), turn towards the clearer side at low linear speed.
All inputs are what the robot senses (GPS, compass, proximity rays).
"""

from __future__ import annotations

import numpy as np

ARC_THRESHOLD = 0.6  # [rad] heading error above which the robot arcs slowly
TURN_GAIN = 2.5  # [1/s] ω per rad of heading error
APPROACH_GAIN = 0.8  # [1/s] v per metre of remaining distance
AVOID_DIST = 0.45  # [m] free distance ahead that triggers Avoid
AVOID_SPEED = 0.15  # fraction of v_max while avoiding


def bug0(xy: np.ndarray, heading: np.ndarray, goal: np.ndarray, prox: np.ndarray,
         ray_offsets: np.ndarray, v_max: np.ndarray, w_max: np.ndarray,
         stop_radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commands ``(v, ω)`` of shape ``(R,)`` towards ``goal (R, 2)``.

    ``xy (R, 2)`` and ``heading (R,)`` are the sensed pose, ``prox (R, K)`` the ray
    readings for ``ray_offsets (K,)`` (negative = right of the heading).
    Robots within ``stop_radius`` of their goal stop.
    """
    d = goal - xy
    dist = np.hypot(d[:, 0], d[:, 1])
    err = np.arctan2(d[:, 1], d[:, 0]) - heading
    err = (err + np.pi) % (2 * np.pi) - np.pi
    w = np.clip(TURN_GAIN * err, -w_max, w_max)
    v = v_max * np.where(np.abs(err) > ARC_THRESHOLD, 0.2 * np.maximum(np.cos(err), 0), 1.0)
    v = np.minimum(v, APPROACH_GAIN * dist)
    if prox.shape[1]:
        front_mask = np.abs(ray_offsets) <= (np.abs(ray_offsets).max() / 2 + 1e-9)
        front = prox[:, front_mask].min(axis=1)
        avoid = (front < AVOID_DIST) & (front < dist)
        if avoid.any():
            left = prox[:, ray_offsets > 0].sum(axis=1)
            right = prox[:, ray_offsets < 0].sum(axis=1)
            turn = np.where(left >= right, 1.0, -1.0)
            w = np.where(avoid, turn * w_max, w)
            v = np.where(avoid, np.where(front > 0.1, AVOID_SPEED * v_max, 0.0), v)
    arrived = dist <= stop_radius
    v = np.where(arrived, 0.0, v)
    w = np.where(arrived, 0.0, w)
    return v, w
