"""Team policies by name: ``make_policy("alliance", env, seed=0, phi=60.0)``.

A factory is any callable ``factory(env, **kw) -> TeamPolicy`` that reads only the
env's public surface (``possible_agents``, spaces, ``unwrapped.config``).

Where the names come from
    The built-in policies (ALLIANCE, ``alliance-eta``, L-ALLIANCE, the baselines) are
    registered below. Any other package adds policies without this module importing
    it, in one of two ways:

    - :func:`register_policy` ``(name, factory)`` at run time;
    - an entry point in the group :data:`ENTRY_POINT_GROUP` (``alliance_marl.policies``)
      of its distribution, ``name = module:factory``. The names are read from the
      installed packages' metadata (nothing is imported) when a name is not found
      among the registered ones or when the names are listed; the module is imported
      when the policy is first made. This package's learned policies
      (``rl-params``, ``rl-params-literal``, ``marl``, ``tuned``, ``es-params``, in
      :mod:`alliance_marl.train.policies`) come in this way (``setup.cfg``).

    A registered name takes precedence over an entry point of the same name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from alliance_marl.envs.config import UnknownName, did_you_mean
from alliance_marl.policies.base import TeamPolicy

__all__ = ["register_policy", "make_policy", "list_policies", "check_policy_name",
           "plugin_policies", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "alliance_marl.policies"
"""The entry-point group of policies provided by other packages (see the module
docstring): ``name = module:factory``."""

_FACTORIES: dict[str, Callable[..., TeamPolicy]] = {}
_PLUGINS: dict[str, Any] | None = None  # name -> EntryPoint, read once


def register_policy(name: str, factory: Callable[..., TeamPolicy], *,
                    overwrite: bool = False) -> None:
    """Register ``factory(env, **kw)`` under ``name`` (it takes precedence over an
    entry point of the same name)."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"policy name {name!r}: expected a non-empty string without ':'")
    if not callable(factory):
        raise TypeError(f"policy {name!r}: the factory {factory!r} is not callable")
    if name in _FACTORIES and not overwrite:
        raise ValueError(f"policy {name!r} is already registered (pass overwrite=True)")
    _FACTORIES[name] = factory


def make_policy(name: str, env: Any, **kw: Any) -> TeamPolicy:
    """Build the policy registered as ``name`` for ``env``. ``NAME:PATH`` (e.g.
    ``rl-params:ckpt.npz``) passes ``path=PATH`` to the factory of ``NAME``."""
    base = check_policy_name(name)
    if ":" in name:
        kw = {**kw, "path": name.partition(":")[2]}
    return _factory(base)(env, **kw)


def check_policy_name(name: str) -> str:
    """The registered base name of ``name`` (``NAME`` or ``NAME:PATH``); raises
    :class:`~alliance_marl.envs.config.UnknownName` for an unknown one (with the
    closest registered name), ``ValueError`` for ``NAME:`` without a path and
    ``FileNotFoundError`` for a ``PATH`` that does not exist (so a run can refuse it
    before any worker starts)."""
    import os

    base, sep, path = str(name).partition(":")
    if base not in _FACTORIES and base not in _plugins():
        names = list_policies()
        raise UnknownName(f"unknown policy {name!r}{did_you_mean(base, names)}; "
                          f"registered: {names}{_missing_plugins_hint()}")
    if sep and not path:
        raise ValueError(f"policy {name!r}: expected NAME:PATH with a path after ':'")
    if sep and not os.path.exists(path):
        raise FileNotFoundError(f"policy {name!r}: checkpoint {path!r} does not exist")
    return base


def list_policies() -> list[str]:
    """Every policy name: the registered ones and the entry points'."""
    return sorted(set(_FACTORIES) | set(_plugins()))


def plugin_policies() -> dict[str, str]:
    """``{name: "module:factory"}`` of the policies found as entry points (group
    :data:`ENTRY_POINT_GROUP`), loaded or not."""
    return {name: ep.value for name, ep in sorted(_plugins().items())}


def _plugins() -> dict[str, Any]:
    """The entry points of :data:`ENTRY_POINT_GROUP` by name, read once (the first
    distribution on the path that declares a name wins)."""
    global _PLUGINS
    if _PLUGINS is None:
        from importlib.metadata import entry_points

        found: dict[str, Any] = {}
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            found.setdefault(ep.name, ep)
        _PLUGINS = found
    return _PLUGINS


def _factory(base: str) -> Callable[..., TeamPolicy]:
    """The factory of a checked name: the registered one, else the entry point's,
    imported now and then registered (so it is imported once)."""
    if base in _FACTORIES:
        return _FACTORIES[base]
    ep = _plugins()[base]
    try:
        factory = ep.load()
    except ImportError as exc:
        dist = getattr(getattr(ep, "dist", None), "name", None) or "its package"
        extra = ("pip install 'alliance_marl[train]'" if ep.module.startswith("alliance_marl.")
                 else f"install {dist} with its dependencies")
        raise ImportError(f"policy {base!r} comes from {ep.value} (entry point of {dist}), "
                          f"which does not import: {exc}; {extra}") from exc
    if not callable(factory):
        raise TypeError(f"policy {base!r}: entry point {ep.value} is {factory!r}, not a "
                        "factory(env, **kw)")
    _FACTORIES.setdefault(base, factory)
    return _FACTORIES[base]


def _missing_plugins_hint() -> str:
    """A hint when this package's own entry points are not in the metadata (an
    install older than them, or a source tree that was never installed)."""
    if any(ep.module.startswith("alliance_marl.") for ep in _plugins().values()):
        return ""
    return ("; the learned policies (rl-params, marl, tuned, es-params, ...) are "
            f"registered through the {ENTRY_POINT_GROUP!r} entry points, and none were "
            "found: reinstall the package (pip install -e . in a clone)")


ALLIANCE_PRESET = {"rate_jitter": 0.3}
"""Defaults of the registered ``alliance`` policy on top of :class:`AlliancePolicy`'s:
each robot's δ_fast rate gets a per-robot factor drawn from its seed (±30 %; δ_slow is
not jittered), which breaks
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
