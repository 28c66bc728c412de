"""Random allocation, the floor — **decentralised**.

Information model: each robot's controller sees only its own observation and uses
only its ``action_mask`` (its own sensory feedback) and task slots.

Rule: a robot without a current target draws one uniformly at random among the
**non-idle** targets its mask allows (task slots and bases alike); idle only when
nothing but idle is allowed. It then **holds** that target (followed by task id, since
slots shift as tasks are forgotten) until it is done, gone or masked out, and draws
again. Re-drawing every step (``hold=False``) is available but makes robots dither
between goals and rarely finish anything. Preferring non-idle keeps the floor from
being an "idle most of the time" strawman. Only mask entries equal to 1 are ever
chosen. Deterministic given the seed: one generator per robot from
``SeedSequence(seed).spawn(n)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from alliance_marl.envs.obs_layout import T_ID
from alliance_marl.policies.base import TeamPolicy
from alliance_marl.policies.baselines.common import (
    check_observations,
    env_info,
    is_active,
    is_busy,
    slot_ids,
)

__all__ = ["RandomController", "RandomPolicy"]


class RandomController:
    """Random feasible target for one robot; :meth:`act` takes only its observation."""

    def __init__(self, n_slots: int, *, hold: bool = True,
                 rng: np.random.Generator | None = None) -> None:
        self.n_slots = int(n_slots)
        self.hold = bool(hold)
        self.reset(rng)

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.rng = rng
        elif not hasattr(self, "rng"):
            self.rng = np.random.default_rng()
        self.current: tuple[str, int] | None = None  # ("task", id) or ("base", b)

    def act(self, obs: Mapping[str, np.ndarray]) -> int:
        me = obs["self"]
        if not is_active(me):
            self.current = None
            return 0
        if is_busy(me):
            return 0
        mask = obs["action_mask"]
        slots = slot_ids(obs["tasks"])
        ns = self.n_slots
        if self.hold and self.current is not None:
            kind, x = self.current
            a = (1 + slots[x] if x in slots else -1) if kind == "task" else 1 + ns + x
            if a > 0 and mask[a]:
                return a
        choices = np.flatnonzero(mask[1:]) + 1
        if not len(choices):
            self.current = None
            return 0
        a = int(choices[self.rng.integers(len(choices))])
        if a <= ns:
            self.current = ("task", int(obs["tasks"][a - 1, T_ID]))
        else:
            self.current = ("base", a - 1 - ns)
        return a


class RandomPolicy(TeamPolicy):
    """Uniformly random feasible targets — **decentralised** (own observation only)."""

    name = "random"
    centralised = False

    def __init__(self, controllers: Mapping[str, RandomController],
                 seed: int | None = None) -> None:
        self.controllers = dict(controllers)
        self.possible_agents = list(self.controllers)
        self.reset(seed)

    @classmethod
    def from_env(cls, env: Any, *, seed: int | None = None, hold: bool = True) -> RandomPolicy:
        """Build from the env's public surface. ``hold``: keep a drawn target until it
        is done or masked out (default) instead of re-drawing every step."""
        info = env_info(env, "random")
        ctrls = {a: RandomController(info.n_slots, hold=hold) for a in info.agents}
        return cls(ctrls, seed)

    def reset(self, seed: int | None = None) -> None:
        """With ``seed`` (or on first use): new generators from
        ``SeedSequence(seed).spawn(n)``, in ``possible_agents`` order."""
        if seed is not None or not hasattr(self, "_seed_seq"):
            self._seed_seq = np.random.SeedSequence(seed)
            for c, ss in zip(self.controllers.values(),
                             self._seed_seq.spawn(len(self.controllers)), strict=True):
                c.reset(np.random.default_rng(ss))
        else:
            for c in self.controllers.values():
                c.reset()

    def act(self, observations: Mapping[str, Any]) -> dict[str, int]:
        check_observations(observations, self.controllers, "random")
        ctrl = self.controllers
        return {a: ctrl[a].act(o) for a, o in observations.items()}

    def record(self) -> dict[str, Any]:
        e = self._seed_seq.entropy
        return {"policy": self.name, "information": "decentralised",
                "seed_entropy": int(e) if isinstance(e, (int, np.integer)) else e,
                "hold": next(iter(self.controllers.values())).hold}
