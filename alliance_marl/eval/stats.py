"""Means with 95 % confidence intervals over seeds: :mod:`alliance_marl.util.stats`
(re-exported here; training uses them too)."""

from alliance_marl.util.stats import mean_ci, t975

__all__ = ["mean_ci", "t975"]
