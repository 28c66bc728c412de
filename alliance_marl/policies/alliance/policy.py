"""ALLIANCE for a whole team: one :class:`AllianceController` per agent.

:meth:`AlliancePolicy.from_env` reads only ``env.possible_agents``,
``env.action_space(agent)``, ``env.observation_space(agent)`` and
``env.unwrapped.config`` (the public config). At every step each controller gets
only its own agent's observation. Randomness: the policy seed feeds a
``numpy.random.SeedSequence`` whose spawned children seed one generator per
controller, so the same seed gives the same decisions.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np
from gymnasium import spaces

from alliance_marl.policies.alliance.behaviours import Behaviour, RobotGeometry
from alliance_marl.policies.alliance.controller import AllianceController
from alliance_marl.policies.alliance.options import AllianceOptions
from alliance_marl.policies.alliance.params import DEFAULTS, AllianceParams
from alliance_marl.policies.alliance.task_params import (
    TaskFeatures,
    TaskParamBounds,
    TaskParamProvider,
)
from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.field_map import FieldMap

__all__ = ["AlliancePolicy"]

_OPTION_NAMES = tuple(f.name for f in fields(AllianceOptions))
_AGENT_RE = re.compile(r"^robot_(\d+)$")


def robot_index(agent: str, position: int) -> int:
    """Robot index of ``"robot_<i>"`` (falls back to the agent's list position)."""
    m = _AGENT_RE.match(agent)
    return int(m.group(1)) if m else position


def _per_robot(value: Any, n: int) -> list[Any]:
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != n:
            raise ValueError(f"per-robot value {value!r}: expected {n} entries")
        return [v.item() if isinstance(v, np.generic) else v for v in value]
    return [value] * n


class AlliancePolicy(TeamPolicy):
    """ALLIANCE controllers for ``agents`` (a dict ``{agent: AllianceController}``)."""

    def __init__(self, controllers: Mapping[str, AllianceController], seed: int | None = None,
                 info: Mapping[str, Any] | None = None) -> None:
        self.controllers = dict(controllers)
        self.possible_agents = list(self.controllers)
        self._info = dict(info or {})
        self.reset(seed)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_env(cls, env: Any, *, seed: int | None = None, trace: bool = False,
                 behaviours: Sequence[str | Callable[[], Behaviour]] | None = None,
                 kernels: str = "auto", task_params: Any = None,
                 task_bounds: TaskParamBounds | None = None, **kw: Any) -> AlliancePolicy:
        """Build from an env's public surface. ``kw``: ALLIANCE parameters
        (``theta, delta_fast, delta_slow, phi, psi, lam, tau, rho``; a number, a
        callable, or a list with one value per agent) and options
        (``reset_while_active, clamp_at_theta, tie_break, broadcast_while_idle,
        rate_jitter, hold_on_idle_mask``). ``kernels``: ``"auto"`` (the compiled
        controller step where it applies, see :mod:`.kernel`), ``"numba"`` (the same,
        but numba is required) or ``"python"``; both give the same decisions.
        ``task_params``: a task parameter function (:mod:`.task_params`, e.g.
        :class:`~.task_params.LinearTaskParams`), or a list with one per agent, giving
        the robots per-task ``delta_fast`` / ``phi`` / ``psi`` from their own
        observations, within ``task_bounds`` (default :class:`~.task_params.TaskParamBounds`)."""
        unknown = set(kw) - set(DEFAULTS) - set(_OPTION_NAMES)
        if unknown:
            raise TypeError(f"AlliancePolicy.from_env: unknown argument(s) {sorted(unknown)}; "
                            f"parameters: {sorted(DEFAULTS)}, options: {list(_OPTION_NAMES)}")
        agents = list(env.possible_agents)
        cfg = env.unwrapped.config
        n = len(agents)
        options = AllianceOptions(**{k: v for k, v in kw.items() if k in _OPTION_NAMES})
        pvals = {k: _per_robot(v, n) for k, v in kw.items() if k in DEFAULTS}
        dt = float(cfg.dt)
        n_bases = int(getattr(cfg, "n_bases", 0) or 0)
        rho = _per_robot(getattr(cfg, "broadcast_period", None), n)
        field = FieldMap.from_config(cfg) if task_params is not None else None
        fns = _per_robot(task_params, n)
        controllers = {}
        for pos, a in enumerate(agents):
            osp, asp = env.observation_space(a), env.action_space(a)
            n_slots, mode = _check_spaces(a, osp, asp, n_bases)
            values = {"rho": rho[pos]}
            values.update({k: v[pos] for k, v in pvals.items()})
            params = AllianceParams(**values)
            provider = None
            if fns[pos] is not None:
                provider = TaskParamProvider(
                    fns[pos], TaskFeatures(robot_index(a, pos), field, params.tau),
                    task_bounds)
            controllers[a] = AllianceController(
                robot_index(a, pos), n_task_slots=n_slots, n_bases=n_bases, dt=dt,
                action_mode=mode, params=params, options=options,
                geometry=_geometry(cfg, pos, n) if mode == "velocity" else None,
                behaviours=behaviours, trace=trace, kernels=kernels, task_params=provider)
        task_rec = {a: c.task_params.record() for a, c in controllers.items()
                    if c.task_params is not None}
        info = {"dt": dt, "n_bases": n_bases,
                **({"task_params": task_rec} if task_rec else {}),
                "broadcast_period": getattr(cfg, "broadcast_period", None),
                "broadcast_period_range": (getattr(cfg, "broadcast_period_min", None),
                                           getattr(cfg, "broadcast_period_max", None))}
        return cls(controllers, seed=seed, info=info)

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None) -> None:
        """New episode; with ``seed``, new per-controller generators from
        ``SeedSequence(seed).spawn(n)`` (in ``possible_agents`` order)."""
        if seed is not None or not hasattr(self, "_seed_seq"):
            self._seed_seq = np.random.SeedSequence(seed)
            children = self._seed_seq.spawn(len(self.controllers))
            for c, ss in zip(self.controllers.values(), children, strict=True):
                c.reset(np.random.default_rng(ss))
        else:
            for c in self.controllers.values():
                c.reset()

    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        ctrl = self.controllers
        return {a: ctrl[a].act(o) for a, o in observations.items()}

    def params(self, agent: str) -> AllianceParams:
        """The parameter provider of ``agent`` (set values between steps)."""
        return self.controllers[agent].params

    def set_params(self, agent: str | None = None, **values: Any) -> None:
        """``params(agent).set(**values)`` for one agent or (None) for every agent."""
        targets = self.controllers.values() if agent is None else [self.controllers[agent]]
        for c in targets:
            c.params.set(**values)

    def event_counts(self) -> dict[str, dict[str, int]]:
        """Per agent, the motivation events since :meth:`reset` (copies):
        ``activations``; ``resets`` (impatience resets, :ref:`model §2.1 <model-2-1>`, applied to a
        known set);
        deactivations by outcome: ``finished`` (its own FINISHED: a collection or an
        unload), ``acquiesced`` (ψ), ``gave_up`` (λ),
        ``reset`` (a teammate's first message while active, with
        ``reset_while_active``), ``infeasible`` (sensory feedback 0), ``gone`` (the
        task left the observation)."""
        return {a: dict(c.motivation.counts) for a, c in self.controllers.items()}

    def record(self) -> dict[str, Any]:
        first = next(iter(self.controllers.values()))
        return {"policy": "alliance", "seed_entropy": _entropy(self._seed_seq),
                "options": first.options.as_dict(),
                "params": {a: c.params.as_dict() for a, c in self.controllers.items()},
                "jitter": {a: c.motivation.jitter for a, c in self.controllers.items()},
                **self._info}


def _entropy(ss: np.random.SeedSequence) -> Any:
    e = ss.entropy
    return int(e) if isinstance(e, (int, np.integer)) else e


def _check_spaces(agent: str, osp: Any, asp: Any, n_bases: int) -> tuple[int, str]:
    """``(n_task_slots, action_mode)`` from the spaces, checked against the config."""
    try:
        n_slots = int(osp["tasks"].shape[0])
    except (KeyError, TypeError, AttributeError):
        raise ValueError(f"{agent}: observation space {osp!r} has no 'tasks' array") from None
    if isinstance(asp, spaces.Discrete):
        mode, n_targets = "task", int(asp.n)
    elif isinstance(asp, spaces.Dict) and "target" in asp.spaces and "twist" in asp.spaces:
        mode, n_targets = "velocity", int(asp["target"].n)
    else:
        raise ValueError(f"{agent}: action space {asp!r}: expected Discrete (task mode) or "
                         "Dict(target, twist) (velocity mode)")
    if n_targets != 1 + n_slots + n_bases:
        raise ValueError(f"{agent}: {n_targets} targets, expected 1 idle + {n_slots} task "
                         f"slots + {n_bases} bases")
    return n_slots, mode


def _geometry(cfg: Any, pos: int, n: int) -> RobotGeometry:
    g = RobotGeometry()
    vals = {}
    for name in ("v_max", "w_max", "n_rays", "ray_fov", "ray_range", "robot_radius",
                 "pickup_radius", "base_radius"):
        v = getattr(cfg, name, getattr(g, name))
        v = _per_robot(v, n)[pos]
        vals[name] = int(v) if name == "n_rays" else float(v)
    if not all(math.isfinite(v) and v > 0 for v in vals.values()):
        raise ValueError(f"robot geometry from config {vals}: expected positive finite values")
    return RobotGeometry(**vals)
