"""Classical allocation baselines beside ALLIANCE (:ref:`model §6 <model-6>`), one TeamPolicy each.

============================ ============== ==============================================
registered name (aliases)    information    rule
============================ ============== ==============================================
``greedy``                   decentralised  nearest task no teammate has claimed (claims
                                            heard on the radio, with a timeout); return
                                            to base when nothing is left / full / work over
``random``                   decentralised  uniformly random non-idle target the own
                                            action mask allows, held until done
``hungarian-oracle``         centralised    ``linear_sum_assignment`` of robots to tasks
(``hungarian``)              oracle         by travel time at every event
``auction-centralised``      centralised    sequential single-item auctions, bids =
(``auction``)                oracle         completion time after the robot's queue
============================ ============== ==============================================

Decentralised policies give each robot's controller only that robot's observation
(its inbox included) and never touch the env after construction. Centralised ones
read ``env.unwrapped.oracle_state()`` and every robot's observation and plan for the
whole team; their names say so. Every baseline supports task mode only (the env's navigator drives);
``from_env`` raises ``ValueError`` for ``action_mode="velocity"``. All work on
``orchard_v0`` and ``timed_tasks_v0``. CBBA is not implemented.

Registration: :func:`register_baselines` (called from
:mod:`alliance_marl.policies.registry`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from alliance_marl.policies.baselines.auction import AuctionPolicy
from alliance_marl.policies.baselines.greedy import GreedyController, GreedyPolicy
from alliance_marl.policies.baselines.hungarian import HungarianOraclePolicy
from alliance_marl.policies.baselines.random_baseline import RandomController, RandomPolicy

__all__ = ["AuctionPolicy", "GreedyController", "GreedyPolicy", "HungarianOraclePolicy",
           "RandomController", "RandomPolicy", "BASELINES", "DECENTRALISED", "register_baselines"]

BASELINES: dict[str, type] = {
    "greedy": GreedyPolicy,
    "random": RandomPolicy,
    "hungarian-oracle": HungarianOraclePolicy,
    "hungarian": HungarianOraclePolicy,
    "auction-centralised": AuctionPolicy,
    "auction": AuctionPolicy,
}
"""Registered name (aliases included) -> policy class (``cls.from_env(env, **kw)``)."""

DECENTRALISED = ("greedy", "random")


def _factory(cls: type) -> Callable[..., Any]:
    def factory(env: Any, **kw: Any) -> Any:
        return cls.from_env(env, **kw)

    factory.__name__ = f"make_{cls.__name__}"
    factory.__doc__ = cls.from_env.__doc__
    return factory


def register_baselines(register: Callable[..., None] | None = None) -> list[str]:
    """Register every baseline (and alias) by name with ``register(name, factory,
    overwrite=True)``; idempotent. Returns the names. Without ``register`` nothing is
    called: :mod:`alliance_marl.policies.registry` registers the baselines itself when
    it is imported (this package does not import the registry)."""
    if register is not None:
        for name, cls in BASELINES.items():
            register(name, _factory(cls), overwrite=True)
    return list(BASELINES)
