"""L-ALLIANCE options and the activation-delay formula of :ref:`model §3.2 <model-3-2>` (no
state here).

:class:`LAllianceSettings` is recorded with every result and with saved
statistics; :func:`fast_delay` / :func:`delta_fast_rate` are the δ_fast rule of
:ref:`model §3.2 <model-3-2>`, with the ``high == low`` guard.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from alliance_marl.policies.l_alliance.monitor import CENSOR_MODES

__all__ = ["LAllianceSettings", "fast_delay", "delta_fast_rate", "NORMALISE_MODES",
           "PHI_SOURCES"]

NORMALISE_MODES = (None, "base_distance", "robot_distance")
ESTIMATORS = ("class", "regression")
PHI_SOURCES = ("own", "teammate")
_GUARD = 1e-9


@dataclass(frozen=True)
class LAllianceSettings:
    """Options of L-ALLIANCE (recorded with every result and with saved statistics)."""

    mu: int = 10
    """Trials per monitor window (task_time = mean + std of the last ``mu``)."""
    min_trials: int = 3
    """Own trials in a class before the class counts as learned."""
    active_budget: int = 15
    """Own finished attempts (all classes, across missions) after which the robot
    leaves the active learning phase even if some class is not learned."""
    censored: str = "lower_bound"
    """How acquiesced / given-up / silent attempts count: ``"lower_bound"`` or
    ``"exclude"`` (see :mod:`.monitor`)."""
    std_ddof: int = 0
    """0: population std of the window; 1: sample std."""
    phi_source: str = "own"
    """``"own"``: φ_ij(k) = task_time(i, j) (as printed); ``"teammate"``: task_time(k, j)."""
    categories: bool = True
    """True: Parker's categories (1: longest first, 2: shortest first), made for a
    fixed task set. False: every task is category 2, shortest first, the streaming
    reading for baskets that keep arriving (the regression estimator always reads
    it so)."""
    min_delay: float = 1.0
    """Shortest activation delay of a free task [s] (δ_fast = θ / delay)."""
    max_delay: float = 10.0
    """Longest activation delay of a free task [s]."""
    normalise: str | None = None
    """None; ``"base_distance"`` or ``"robot_distance"``: collection trials are
    stored per metre [s/m] and scaled by the task's distance (floored at
    ``min_distance``)."""
    min_distance: float = 1.0
    """Distance floor for normalisation [m]."""
    learn: bool = True
    """Update the monitors from new attempts (False: use loaded statistics only)."""
    estimator: str = "class"
    """``"class"``: task times per task class (Parker's reading, the default).
    ``"regression"``: each robot's own task time fitted on the route length, the task
    type and its load, predicted per basket; streaming ordering (every task category
    2, shortest predicted first); see :mod:`.regression`."""
    regression_window: int = 50
    """Finished own attempts the regression estimator fits on (the latest ones)."""

    def __post_init__(self) -> None:
        for name, lo in (("mu", 1), ("min_trials", 1), ("active_budget", 0),
                         ("regression_window", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"L-ALLIANCE option {name} = {v!r}: expected an integer >= {lo}")
        if self.censored not in CENSOR_MODES:
            raise ValueError(f"L-ALLIANCE option censored = {self.censored!r}: expected one "
                             f"of {CENSOR_MODES}")
        if isinstance(self.std_ddof, bool) or self.std_ddof not in (0, 1):
            raise ValueError(f"L-ALLIANCE option std_ddof = {self.std_ddof!r}: expected 0 or 1")
        if self.phi_source not in PHI_SOURCES:
            raise ValueError(f"L-ALLIANCE option phi_source = {self.phi_source!r}: expected "
                             f"one of {PHI_SOURCES}")
        if self.normalise not in NORMALISE_MODES:
            raise ValueError(f"L-ALLIANCE option normalise = {self.normalise!r}: expected one "
                             f"of {NORMALISE_MODES}")
        for name in ("min_delay", "max_delay", "min_distance"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"L-ALLIANCE option {name} = {v!r}: expected a finite "
                                 "number > 0")
        if self.max_delay < self.min_delay:
            raise ValueError(f"L-ALLIANCE option max_delay = {self.max_delay!r}: expected >= "
                             f"min_delay = {self.min_delay!r} [s]")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"L-ALLIANCE option estimator = {self.estimator!r}: expected one "
                             f"of {ESTIMATORS}")
        if self.estimator == "regression" and self.normalise is not None:
            raise ValueError("L-ALLIANCE option normalise applies to estimator='class'; the "
                             "regression estimator models distance itself (leave normalise "
                             "unset)")
        for name in ("learn", "categories"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"L-ALLIANCE option {name} = {getattr(self, name)!r}: "
                                 "expected True or False")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---------------------------------------------------------------------- formulas
def fast_delay(tt: float, low: float, high: float, min_delay: float, max_delay: float,
               category: int) -> float:
    """Activation delay [s] of :ref:`model §3.2 <model-3-2>`:
    ``min_delay + (tt - low) * scale`` (category
    2) or ``max_delay - (tt - low) * scale`` (category 1), ``scale = (max_delay -
    min_delay) / (high - low)``, and ``scale = 0`` when ``high == low`` (guard)."""
    if category not in (1, 2):
        raise ValueError(f"fast_delay(): category = {category!r}: expected 1 or 2")
    span = high - low
    scale = 0.0 if span <= _GUARD * max(1.0, abs(high)) else (max_delay - min_delay) / span
    if category == 2:
        return min_delay + (tt - low) * scale
    return max_delay - (tt - low) * scale


def delta_fast_rate(theta: float, tt: float, low: float, high: float, min_delay: float,
                    max_delay: float, category: int) -> float:
    """δ_fast [motivation/s] = θ / :func:`fast_delay`."""
    return theta / fast_delay(tt, low, high, min_delay, max_delay, category)
