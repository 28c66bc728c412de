"""Task classes for L-ALLIANCE monitors (:ref:`model §3.1 <model-3-1>`: orchard tasks are
instances).

Parker's L-ALLIANCE monitors the time each robot takes on each *task type*. Orchard
collection tasks are one-off instances, so a monitor is kept per **task class**,
named by a string. A classifier is any callable ``classifier(info: TaskInfo) ->
str | None`` (None = do not monitor this attempt); class names must be strings so
that the statistics can be saved as JSON.

Default (:func:`default_classifier`, :class:`DistanceBands` with ``measure="base"``):

- collection task → distance band of its pickup point from the nearest base,
  ``"near"``, ``"mid"``, ``"far"`` (equal-width bands up to the farthest field
  corner; edges configurable);
- return to base ``b`` → ``"return:b"``;
- timed task (``timed_tasks_v0``, all tasks equal) → ``"timed"``.

Why the base distance and not the distance from the robot: L-ALLIANCE compares a
robot's times with its **teammates'** times on the same class (task category 1,
and the teammate-based φ), and a robot cannot observe where a teammate was when it
started a task (messages carry no position). The distance of the pickup from the
base is a property of the task that every robot computes from its own observation
(``T_DX, T_DY`` minus ``B_DX, B_DY``; exact even with GPS noise, both offsets come
from the same pose), so a class means the same for every robot. Trips usually
start at a base or at a nearby pickup, so it also tracks the travel time.

Alternatives: ``DistanceBands(edges, measure="robot")`` classifies by the distance
from the robot (own attempts: at activation; current tasks: now; heard teammates'
attempts fall back to the base distance because the teammate's position is
unknown). ``SingleClass()`` puts every collection in one class, which is the
natural choice with distance normalisation (``normalise=...`` in the policy).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

from alliance_marl.policies.alliance.attempts import TaskKey

__all__ = ["TaskInfo", "Classifier", "DistanceBands", "SingleClass", "default_classifier",
           "classifier_name", "field_reach"]


@dataclass(frozen=True)
class TaskInfo:
    """What a robot knows about one task, from its own observation.

    ``kind``: ``"collection"``, ``"return"`` or ``"timed"``. Distances in metres.
    """

    key: TaskKey
    kind: str
    base_distance: float | None = None
    """Pickup point → nearest base [m] (collection tasks; None otherwise)."""
    robot_distance: float | None = None
    """Robot → pickup or base [m]: now, or at activation for the robot's own attempts;
    None for a teammate's attempt (its position is not observable)."""
    base: int | None = None
    """Base index of a return task; nearest base of a collection task."""
    amount: float | None = None
    """Basket size [apples] (collection tasks)."""

    def heard(self) -> TaskInfo:
        """The same task as seen in a teammate's attempt (robot distance unknown)."""
        return replace(self, robot_distance=None)


Classifier = Callable[[TaskInfo], "str | None"]


class DistanceBands:
    """Collection tasks by distance band, returns by base, timed tasks in one class.

    ``edges`` [m], increasing: band ``i`` is ``edges[i-1] <= d < edges[i]``. ``names``
    default: ``near, far`` (2 bands), ``near, mid, far`` (3), else ``band0, band1..``.
    ``measure``: ``"base"`` (pickup → nearest base, the default) or ``"robot"``
    (robot → pickup; falls back to the base distance for teammates' attempts).
    """

    def __init__(self, edges: Sequence[float], measure: str = "base",
                 names: Sequence[str] | None = None) -> None:
        e = [float(x) for x in edges]
        if any(not math.isfinite(x) or x <= 0 for x in e) or e != sorted(set(e)):
            raise ValueError(f"DistanceBands: edges = {list(edges)!r}: expected increasing "
                             "finite distances > 0 [m]")
        if measure not in ("base", "robot"):
            raise ValueError(f"DistanceBands: measure = {measure!r}: expected 'base' or 'robot'")
        n = len(e) + 1
        if names is None:
            names = {1: ("collection",), 2: ("near", "far"),
                     3: ("near", "mid", "far")}.get(n, tuple(f"band{i}" for i in range(n)))
        names = tuple(str(x) for x in names)
        if len(names) != n or len(set(names)) != n:
            raise ValueError(f"DistanceBands: names = {names!r}: expected {n} distinct names")
        self.edges = tuple(e)
        self.measure = measure
        self.names = names
        self.dynamic = measure == "robot"
        """True when a task's class depends on the robot's position (re-classify often)."""

    @property
    def name(self) -> str:
        edges = ",".join(f"{x:.6g}" for x in self.edges)
        return f"distance-bands(measure={self.measure},edges=[{edges}],names={list(self.names)})"

    def __call__(self, info: TaskInfo) -> str | None:
        if info.kind == "return":
            return f"return:{info.base}"
        if info.kind == "timed":
            return "timed"
        d = info.robot_distance if self.measure == "robot" else None
        if d is None:
            d = info.base_distance
        if d is None:
            return None
        return self.names[bisect_right(self.edges, d)]

    def __repr__(self) -> str:
        return f"DistanceBands({self.name})"


class SingleClass:
    """Every collection task in class ``"collection"`` (returns ``"return:b"``, timed
    tasks ``"timed"``)."""

    name = "single-class"
    dynamic = False

    def __call__(self, info: TaskInfo) -> str | None:
        if info.kind == "return":
            return f"return:{info.base}"
        return "timed" if info.kind == "timed" else "collection"

    def __repr__(self) -> str:
        return "SingleClass()"


def field_reach(config: Any) -> float | None:
    """Largest distance from a field corner to its nearest base [m] (orchard configs;
    None when the config has no bases)."""
    bases = getattr(config, "base_positions", None)
    size = getattr(config, "field_size", None)
    if not bases or size is None:
        return None
    w, h = size
    return max(min(math.hypot(cx - bx, cy - by) for bx, by in bases)
               for cx, cy in ((0.0, 0.0), (w, 0.0), (0.0, h), (w, h)))


def default_classifier(config: Any, n_bands: int = 3, measure: str = "base") -> Classifier:
    """:class:`DistanceBands` with ``n_bands`` equal-width bands up to
    :func:`field_reach` (timed-task configs: every task in ``"timed"``)."""
    if isinstance(n_bands, bool) or not isinstance(n_bands, int) or n_bands < 1:
        raise ValueError(f"n_bands = {n_bands!r}: expected an integer >= 1")
    reach = field_reach(config)
    if reach is None or n_bands == 1:
        return SingleClass()
    return DistanceBands([reach * i / n_bands for i in range(1, n_bands)], measure=measure)


def classifier_name(classifier: Any) -> str:
    """The name recorded with saved statistics (``.name``, else the qualified name)."""
    name = getattr(classifier, "name", None)
    if isinstance(name, str) and name:
        return name
    return f"callable:{getattr(classifier, '__qualname__', type(classifier).__name__)}"
