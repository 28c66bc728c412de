"""Heterogeneous orchard presets: teams in which learning the parameters (L-ALLIANCE,
:ref:`model §3 <model-3>`) should matter. Values are :class:`OrchardConfig` instances, like
:data:`alliance_marl.envs.presets.ORCHARD_PRESETS` (this module does not import it,
so ``presets.py`` may merge these with ``ORCHARD_PRESETS.update(HETERO_PRESETS)``).

The first three use the ``default`` field (5 rows x 10 trees, one base), 3 robots
and 9 pickers (robot:picker 1:3, :ref:`model §1 <model-1>`) filling 2 baskets each (180 s ± 42 s).
All of them widen the base (``base_radius`` 3 m) and start the robots spread along
the left headland instead of side by side at the base: with the built-in task-mode
navigator, robots that touch (side by side at the start, or parked at the base
while another returns) can block each other for good, which truncates the episode
at ``max_time`` (seen with both ALLIANCE and L-ALLIANCE on the unmodified layout).

===================== ========================================================================
name                  what differs between the robots
===================== ========================================================================
hetero-speed-capacity robot 0 fast and large (1.5 m/s, 80 apples), robot 1 the default
                      (1.0 m/s, 60), robot 2 slow and small (0.4 m/s, 40).
hetero-degrading      identical robots (1.0 m/s); robot 0's speed limits drop to 25 %
                      at t = 200 s (a ``"slow"`` fault, e.g. a failing motor).
hetero-sensor         identical speeds; robot 2's basket-detection sensor is failing:
                      it needs ``load_time`` = 60 s instead of 8 s to find, align with
                      and take a basket. Only the **collection** task classes are slower
                      for it; its returns to base (travel + unload) are unchanged.
hetero-small          a quick variant for tests and demos: the ``small`` field, 2 pickers
                      x 4 baskets (45 s fills), a fast robot (1.5 m/s) and a slow one
                      (0.3 m/s).
===================== ========================================================================

Why ``load_time`` for the failing sensor: the config has no per-robot sensor noise
(``gps_noise`` is team-wide) and a ``"slow"`` fault slows every task class alike. A
longer per-robot ``load_time`` is what a failing pickup sensor costs (repeated
detection and docking attempts at the basket), and it is class-specific: the time
of a collection task (travel + loading) grows, a return task (travel + unloading)
does not. A per-robot sensor-noise field would allow a navigation-level model.
"""

from __future__ import annotations

from alliance_marl.envs.config import OrchardConfig

__all__ = ["HETERO_PRESETS", "hetero_preset"]

_FIELD = dict(n_rows=5, trees_per_row=10, n_robots=3, n_pickers=9, baskets_per_picker=2,
              fill_time_mean=180.0, fill_time_std=42.0, max_time=1500.0, n_task_slots=12,
              base_radius=3.0, start_poses=((3.0, 9.0, 0.0), (3.0, 12.5, 0.0), (3.0, 19.0, 0.0)))

HETERO_PRESETS: dict[str, OrchardConfig] = {
    "hetero-speed-capacity": OrchardConfig(
        **_FIELD, v_max=(1.5, 1.0, 0.4), capacity=(80, 60, 40), threshold=(55, 35, 16)),
    "hetero-degrading": OrchardConfig(
        **_FIELD, faults=({"kind": "slow", "robot": 0, "at": 200.0, "factor": 0.25},)),
    "hetero-sensor": OrchardConfig(**_FIELD, load_time=(8.0, 8.0, 60.0)),
    "hetero-small": OrchardConfig(
        n_rows=3, trees_per_row=6, n_robots=2, n_pickers=2, baskets_per_picker=4,
        fill_time_mean=45.0, fill_time_std=10.0, max_time=900.0, n_task_slots=6,
        v_max=(1.5, 0.3), base_radius=3.0, start_poses=((3.0, 6.5, 0.0), (3.0, 13.5, 0.0))),
}
"""Heterogeneous presets by name (see the module docstring)."""


def hetero_preset(name: str) -> OrchardConfig:
    """The heterogeneous preset ``name`` (``KeyError`` naming the valid ones)."""
    try:
        return HETERO_PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown heterogeneous preset {name!r}; available: "
                       f"{sorted(HETERO_PRESETS)}") from None
