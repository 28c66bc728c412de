"""Team policies by name: ``make_policy("alliance", env, seed=0, phi=60.0)``.

A factory is any callable ``factory(env, **kw) -> TeamPolicy`` that reads only the
env's public surface (``possible_agents``, spaces, ``unwrapped.config``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from alliance_marl.policies.base import TeamPolicy

__all__ = ["register_policy", "make_policy", "list_policies"]

_FACTORIES: dict[str, Callable[..., TeamPolicy]] = {}


def register_policy(name: str, factory: Callable[..., TeamPolicy], *,
                    overwrite: bool = False) -> None:
    """Register ``factory(env, **kw)`` under ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"policy name {name!r}: expected a non-empty string")
    if name in _FACTORIES and not overwrite:
        raise ValueError(f"policy {name!r} is already registered (pass overwrite=True)")
    _FACTORIES[name] = factory


def make_policy(name: str, env: Any, **kw: Any) -> TeamPolicy:
    """Build the policy registered as ``name`` for ``env``. ``NAME:PATH`` (e.g.
    ``rl-params:ckpt.npz``) passes ``path=PATH`` to the factory of ``NAME``."""
    base = check_policy_name(name)
    if ":" in name:
        kw = {**kw, "path": name.partition(":")[2]}
    return _FACTORIES[base](env, **kw)


def check_policy_name(name: str) -> str:
    """The registered base name of ``name`` (``NAME`` or ``NAME:PATH``); raises
    :class:`~alliance_marl.envs.config.UnknownName` for an unknown one (with the
    closest registered name) and ``ValueError`` for ``NAME:`` without a path."""
    from alliance_marl.envs.config import UnknownName, did_you_mean

    base, sep, path = str(name).partition(":")
    if base not in _FACTORIES:
        raise UnknownName(f"unknown policy {name!r}{did_you_mean(base, _FACTORIES)}; "
                          f"registered: {list_policies()}")
    if sep and not path:
        raise ValueError(f"policy {name!r}: expected NAME:PATH with a path after ':'")
    return base


def list_policies() -> list[str]:
    return sorted(_FACTORIES)


ALLIANCE_PRESET = {"rate_jitter": 0.3}
"""Defaults of the registered ``alliance`` policy on top of :class:`AlliancePolicy`'s:
each robot's δ rates get a per-robot factor drawn from its seed (±30 %), which breaks
the symmetry between identical robots that claim a task on the same step
(:ref:`model §2.5 <model-2-5>`).
Pass ``rate_jitter=0.0`` for unjittered rates."""


def _alliance(env: Any, **kw: Any) -> TeamPolicy:
    from alliance_marl.policies.alliance.policy import AlliancePolicy

    return AlliancePolicy.from_env(env, **{**ALLIANCE_PRESET, **kw})


register_policy("alliance", _alliance)

ETA_RULE = {"base_delay": 0.2, "per_metre": 0.1}
"""The ``alliance-eta`` rule: activation delay ``0.2 s + 0.1 s/m x route`` for every
behaviour set (task or base), with route the lane-route length from the robot."""
ETA_OPTIONS = {"rate_jitter": 0.0, "reset_while_active": False}
"""Options of ``alliance-eta`` (and ``es-params``): no rate jitter (distances break the
ties) and a teammate's first message resets only the sets that are not active."""


def _alliance_eta(env: Any, base_delay: float = ETA_RULE["base_delay"],
                  per_metre: float = ETA_RULE["per_metre"], **kw: Any) -> TeamPolicy:
    from alliance_marl.policies.alliance.policy import AlliancePolicy
    from alliance_marl.policies.alliance.task_params import eta_rule

    return AlliancePolicy.from_env(env, task_params=eta_rule(base_delay, per_metre),
                                   **{**ETA_OPTIONS, **kw})


register_policy("alliance-eta", _alliance_eta)


def _l_alliance(env: Any, **kw: Any) -> TeamPolicy:
    from alliance_marl.policies.l_alliance import make_l_alliance

    return make_l_alliance(env, **kw)


register_policy("l-alliance", _l_alliance)


from alliance_marl.policies.baselines import register_baselines  # noqa: E402

register_baselines(register_policy)

LEARNED_POLICIES = ("rl-params", "rl-params-literal", "marl", "tuned", "es-params")
"""Registered lazily: :mod:`alliance_marl.train.policies` (which builds on this
package) is imported when one of them is first made."""


def _learned(kind: str) -> Callable[..., TeamPolicy]:
    def factory(env: Any, **kw: Any) -> TeamPolicy:
        from alliance_marl.train.policies import FACTORIES

        return FACTORIES[kind](env, **kw)

    factory.__name__ = f"make_{kind.replace('-', '_')}"
    return factory


for _kind in LEARNED_POLICIES:
    register_policy(_kind, _learned(_kind))
