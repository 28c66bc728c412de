"""One process-wide count of the changes that can decide whether a controller's
compiled step runs.

Whether a compiled ALLIANCE controller can take its next step in the kernel
(:meth:`.compiled.CompiledMotivation.ready`) depends on Python objects: its
parameters (values and version), options, ``hold_on_idle_mask``, attempt-log
listeners, and the compiled state itself (a reset, a hand-over to the Python code,
a resize). Every change of one of these adds one to :data:`CHANGES` (``bump``). A
batch of controllers (``BatchedTeamPolicy``) checks them all only when the count has
moved since its last check, so a step in which nothing changed costs one integer
comparison instead of one Python check per robot. A change anywhere in the process
makes every batch check again; that costs time, never a decision.
"""

from __future__ import annotations

__all__ = ["CHANGES", "ChangeCount", "counted"]


class ChangeCount:
    """A counter: :attr:`value` grows by one with each :meth:`bump`."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value = 0

    def bump(self) -> None:
        self.value += 1


CHANGES = ChangeCount()
"""The count for every ALLIANCE controller of the process."""


def counted(attr: str, doc: str) -> property:
    """A property over the attribute ``attr`` whose setter counts a change."""

    def get(self):
        return getattr(self, attr)

    def put(self, value) -> None:
        setattr(self, attr, value)
        CHANGES.bump()

    return property(get, put, doc=doc)
