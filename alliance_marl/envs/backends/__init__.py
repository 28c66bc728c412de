"""Physics backends behind :class:`alliance_marl.envs.backends.base.Backend`."""

from alliance_marl.envs.backends.base import Backend, MotionResult
from alliance_marl.envs.backends.factory import make_backend

__all__ = ["Backend", "MotionResult", "make_backend"]
