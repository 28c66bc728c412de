"""Helpers that know nothing of the envs or the policies, usable from every layer
(see :mod:`alliance_marl`): :mod:`~alliance_marl.util.stats` (means with 95 % CIs),
:mod:`~alliance_marl.util.jobs` (a fault-tolerant local process pool, or Ray tasks),
:mod:`~alliance_marl.util.files` (atomic writes). They import nothing from the package.
"""
