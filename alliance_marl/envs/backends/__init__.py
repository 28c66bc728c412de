"""Physics backends behind :class:`alliance_marl.envs.backends.base.Backend`."""

from alliance_marl.envs.backends.base import Backend, MotionResult, make_backend

__all__ = ["Backend", "MotionResult", "make_backend"]
