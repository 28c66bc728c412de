"""The backend named by ``OrchardConfig.physics``: :func:`make_backend`.

The concrete backends are imported when chosen, so the orchard runs without pybullet
unless ``physics="bullet"``; they import the interface from
:mod:`alliance_marl.envs.backends.base`, which imports neither of them.
"""

from __future__ import annotations

from alliance_marl.envs.backends.base import Backend

__all__ = ["make_backend"]


def make_backend(cfg, layout) -> Backend:
    """Instantiate the backend named by ``cfg.physics``."""
    if cfg.physics == "kinematic":
        from alliance_marl.envs.backends.kinematic import KinematicBackend

        return KinematicBackend(cfg, layout)
    if cfg.physics == "bullet":
        from alliance_marl.envs.backends.bullet import BulletBackend  # pragma: no cover

        return BulletBackend(cfg, layout)  # pragma: no cover
    raise ValueError(f"orchard.physics = {cfg.physics!r}: expected 'kinematic' or 'bullet'")
