"""Actions of the parameter policies: bounded, log-scaled multipliers on ALLIANCE
parameters.

An action is a vector ``a`` in ``[-1, 1]^P`` (one entry per controlled parameter,
in :attr:`ParamSpec.names` order). Entry ``a_p`` becomes the multiplier
``m_p = max_factor_p ** a_p`` in ``[1 / max_factor_p, max_factor_p]`` (``a = 0``
is the hand-set value), applied to the base value of the parameter:

- ``phi``, ``psi``, ``lam`` [s] and ``delta_fast`` [1/s]: ``value = base * m``.
- ``delta_slow`` [1/s]: with the default base (``None``, L-ALLIANCE's rule
  ``theta / phi``) ``value = m * theta / phi_now`` with ``phi_now`` the multiplied
  φ, so ``m = 1`` keeps the rule "motivation reaches θ exactly when φ expires";
  with a numeric base, ``value = base * m``.
- ``return_fast`` (optional, orchard): a multiplier on ``delta_fast`` for the
  return-to-base behaviour sets only, set through the per-task override
  (:meth:`AllianceParams.set_task`) of each base's key ``(TYPE_RETURN, b)``.

The values go to the robots through the parameter-provider interface
(:meth:`AlliancePolicy.set_params`); nothing else of ALLIANCE changes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import TYPE_RETURN
from alliance_marl.policies.alliance.params import DEFAULTS

__all__ = ["ParamSpec", "TUNABLE", "DEFAULT_NAMES"]

TUNABLE = ("phi", "delta_slow", "delta_fast", "psi", "lam", "return_fast")
"""Names a parameter policy may control."""
MAX_FACTOR = 1000.0
"""Largest multiplier range a parameter policy may use (its actions span
``[1 / max_factor, max_factor]``)."""
DEFAULT_NAMES = ("phi", "delta_slow", "delta_fast", "psi")
"""Controlled by default (:ref:`model §7 <model-7>`): φ, δ_slow, δ_fast, ψ."""


class ParamSpec:
    """Which parameters an action controls, their bounds and their base values.

    ``max_factor``: one number for every parameter or a mapping name -> factor (> 1).
    ``base``: base ALLIANCE parameter values (defaults of
    :data:`alliance_marl.policies.alliance.params.DEFAULTS` otherwise); numbers only.
    """

    def __init__(self, names: Sequence[str] = DEFAULT_NAMES,
                 max_factor: float | Mapping[str, float] = 4.0,
                 base: Mapping[str, Any] | None = None) -> None:
        names = tuple(names)
        if not names:
            raise ValueError("ParamSpec: names is empty; expected some of " f"{TUNABLE}")
        bad = [n for n in names if n not in TUNABLE]
        if bad or len(set(names)) != len(names):
            raise ValueError(f"ParamSpec: names {list(names)}: expected distinct names from "
                             f"{TUNABLE}")
        self.names = names
        if isinstance(max_factor, Mapping):
            unknown = set(max_factor) - set(names)
            if unknown:
                raise ValueError(f"ParamSpec: max_factor for {sorted(unknown)}, which are not "
                                 f"controlled ({list(names)})")
            fac = {n: float(max_factor.get(n, 4.0)) for n in names}
        else:
            fac = dict.fromkeys(names, float(max_factor))
        for n, f in fac.items():
            if not (math.isfinite(f) and 1.0 < f <= MAX_FACTOR):
                raise ValueError(f"ParamSpec: max_factor[{n}] = {f!r}: expected a number "
                                 f"in (1, {MAX_FACTOR:g}]")
        self.max_factor = fac
        base = dict(base or {})
        unknown = set(base) - set(DEFAULTS)
        if unknown:
            raise ValueError(f"ParamSpec: base values for unknown parameter(s) "
                             f"{sorted(unknown)}; valid: {sorted(DEFAULTS)}")
        self.base = {k: v for k, v in {**DEFAULTS, **base}.items() if k != "rho"}
        for k, v in self.base.items():
            if callable(v):
                raise ValueError(f"ParamSpec: base {k} is a callable; tuned bases must be "
                                 "numbers (or None for delta_slow)")
        self._log = np.array([math.log(fac[n]) for n in names])

    @property
    def size(self) -> int:
        return len(self.names)

    def multipliers(self, action: Any) -> np.ndarray:
        """``max_factor ** clip(action, -1, 1)`` as float64 ``(P,)``."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.size,):
            raise ValueError(f"parameter action of shape {np.shape(action)}: expected "
                             f"({self.size},) for {list(self.names)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"parameter action {a.tolist()}: expected finite values")
        return np.exp(np.clip(a, -1.0, 1.0) * self._log)

    def values(self, action: Any) -> dict[str, float]:
        """ALLIANCE parameter values (for :meth:`AllianceParams.set`) of one action,
        plus ``return_fast`` [1/s] when controlled (applied per base key)."""
        m = dict(zip(self.names, self.multipliers(action).tolist(), strict=True))
        b = self.base
        out: dict[str, float] = {}
        phi = float(b["phi"]) * m.get("phi", 1.0)
        for n in ("phi", "psi", "lam", "delta_fast"):
            if n in m:
                out[n] = float(b[n]) * m[n]
        if "delta_slow" in m or ("phi" in m and b["delta_slow"] is not None):
            if b["delta_slow"] is None:
                out["delta_slow"] = m.get("delta_slow", 1.0) * float(b["theta"]) / phi
            else:
                out["delta_slow"] = float(b["delta_slow"]) * m.get("delta_slow", 1.0)
        if "return_fast" in m:
            out["return_fast"] = float(b["delta_fast"]) * m.get("delta_fast", 1.0) * \
                m["return_fast"]
        return out

    def apply(self, team: Any, action: Any, agent: str | None = None,
              n_bases: int = 0) -> dict[str, float]:
        """Set one action's values on ``team`` (an :class:`AlliancePolicy`), for one
        agent or (None) all; returns the values set."""
        vals = self.values(action)
        rf = vals.pop("return_fast", None)
        team.set_params(agent, **vals)
        if rf is not None and n_bases:
            agents = team.possible_agents if agent is None else [agent]
            for a in agents:
                p = team.params(a)
                for b in range(n_bases):
                    p.set_task((TYPE_RETURN, b), delta_fast=rf)
        vals_out = dict(vals)
        if rf is not None:
            vals_out["return_fast"] = rf
        return vals_out

    def as_dict(self) -> dict[str, Any]:
        return {"names": list(self.names), "max_factor": dict(self.max_factor),
                "base": dict(self.base)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ParamSpec:
        return cls(d["names"], d["max_factor"], d.get("base"))
