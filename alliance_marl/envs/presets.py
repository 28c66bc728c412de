"""Named orchard presets: ``dataclasses.replace`` variants of :class:`OrchardConfig`.

========== ============================================================================
name       what it is
========== ============================================================================
small      3 rows x 6 trees, 2 robots, 3 pickers x 2 baskets, 60 s fills. Tests, demos.
default    5 rows x 10 trees, 3 robots, 6 pickers x 3 baskets, 180 s ± 42 s fills.
large      10 rows x 20 trees, 10 robots, 30 pickers x 2 baskets, 2 bases.
thesis     the thesis's field trial: 3 robots, 9 pickers (1:3), 7 min ± 0.7 min tray
           fills (:ref:`model §1 <model-1>`), 2 trays each, ρ drawn from 0.2–0.4 s.
hetero-*   heterogeneous teams where learning the parameters should matter (see
           :mod:`alliance_marl.envs.hetero_presets`).
========== ============================================================================
"""

from __future__ import annotations

import dataclasses

from alliance_marl.envs.config import OrchardConfig
from alliance_marl.envs.hetero_presets import HETERO_PRESETS

ORCHARD_PRESETS: dict[str, OrchardConfig] = {
    "small": OrchardConfig(n_rows=3, trees_per_row=6, n_robots=2, n_pickers=3,
                           baskets_per_picker=2, fill_time_mean=60.0, fill_time_std=15.0,
                           max_time=900.0, n_task_slots=6),
    "default": OrchardConfig(),
    "large": OrchardConfig(n_rows=10, trees_per_row=20, n_robots=10, n_pickers=30,
                           baskets_per_picker=2, bases=((3.0, 10.0), (3.0, 34.0)),
                           n_task_slots=16, max_time=3600.0),
    "thesis": OrchardConfig(n_rows=5, trees_per_row=12, n_robots=3, n_pickers=9,
                            baskets_per_picker=2, fill_time_mean=420.0, fill_time_std=42.0,
                            max_time=3600.0),
}


ORCHARD_PRESETS.update(HETERO_PRESETS)


def orchard_preset(name: str) -> OrchardConfig:
    try:
        return ORCHARD_PRESETS[name]
    except KeyError:
        from alliance_marl.envs.config import UnknownName, did_you_mean

        raise UnknownName(f"unknown orchard preset {name!r}"
                          f"{did_you_mean(name, ORCHARD_PRESETS)}; available: "
                          f"{sorted(ORCHARD_PRESETS)}") from None


def replace(cfg: OrchardConfig, **kw) -> OrchardConfig:
    return dataclasses.replace(cfg, **kw)
