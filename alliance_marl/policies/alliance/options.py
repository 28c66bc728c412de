"""Options of the ALLIANCE controller: readings of the ambiguities of
:ref:`model §2.3 <model-2-3>` (literal
reading by default) and symmetry-breaking presets. Recorded with every result via
:meth:`AllianceOptions.as_dict`."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["AllianceOptions", "TIE_BREAKS"]

TIE_BREAKS = ("random", "lowest_id")


@dataclass(frozen=True)
class AllianceOptions:
    """Readings of the ambiguities of :ref:`model §2.3 <model-2-3>` (literal reading by default)
    and presets."""

    reset_while_active: bool = True
    """Literal: a teammate's first message about j also resets an **active** a_ij.
    False: only inactive sets are reset."""
    clamp_at_theta: bool = False
    """Literal: m grows without bound while active. True: m is clamped at θ."""
    tie_break: str = "random"
    """Several sets reach θ on the same step: ``"random"`` picks uniformly among
    those with the largest motivation (the controller's seeded RNG);
    ``"lowest_id"`` picks the first in target order (task slots, i.e. ascending task
    id, then bases)."""
    broadcast_while_idle: bool = False
    """Whether idle robots broadcast. Only ``False`` is supported: broadcasts are
    made by the env for the robot's declared target and the message format has no
    'idle' kind, so a policy cannot make an idle robot broadcast. Kept for the
    record."""
    rate_jitter: float = 0.0
    """Symmetry breaker (not in Parker): at reset each robot draws a factor
    ``U(1 - j, 1 + j)`` from its seeded RNG and multiplies ``delta_fast`` by it, so
    identical idle robots do not reach θ for a new task on the same step. 0 =
    literal ALLIANCE (symmetry is then broken only by the env's per-robot ρ)."""
    hold_on_idle_mask: bool = False
    """Controller: also treat an action mask that allows only idle as "busy" (keep
    the active set). Off by default: busy is recognised from the phase (LOADING,
    UNLOADING). In ``orchard_v0`` a free robot's mask is idle-only just after it
    finished (LOAD_DONE / UNLOAD_DONE) or when nothing fits, where holding the claim
    would be an invalid action; in the timed-task thesis model the feedback window
    must reset the motivation (:ref:`model §5.1 <model-5-1>`)."""

    def __post_init__(self) -> None:
        for name in ("reset_while_active", "clamp_at_theta", "broadcast_while_idle",
                     "hold_on_idle_mask"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ALLIANCE option {name} = {getattr(self, name)!r}: "
                                 "expected True or False")
        if self.tie_break not in TIE_BREAKS:
            raise ValueError(f"ALLIANCE option tie_break = {self.tie_break!r}: expected one "
                             f"of {TIE_BREAKS}")
        if self.broadcast_while_idle:
            raise ValueError("ALLIANCE option broadcast_while_idle = True is not supported: "
                             "the env broadcasts only the robot's declared target")
        j = self.rate_jitter
        if isinstance(j, bool) or not isinstance(j, (int, float)) or not 0 <= j < 1:
            raise ValueError(f"ALLIANCE option rate_jitter = {j!r}: expected a number in [0, 1)")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
