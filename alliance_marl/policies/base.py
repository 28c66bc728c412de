"""The common interface of team policies (ALLIANCE, L-ALLIANCE, baselines, learned).

A team policy maps the observations of a PettingZoo ``ParallelEnv`` step (one dict
per agent) to one action per agent. Decentralised policies give each robot's
controller only that robot's observation. Any object with :meth:`TeamPolicy.predict`
can be driven by an SB3-style evaluation loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["TeamPolicy"]


class TeamPolicy(ABC):
    """A policy for the whole team. Subclasses implement :meth:`reset` and :meth:`act`."""

    possible_agents: list[str]

    @abstractmethod
    def reset(self, seed: int | None = None) -> None:
        """Start a new episode. With ``seed``, re-derive every random stream from it
        (same seed ⇒ same decisions); without, continue the current streams."""

    @abstractmethod
    def act(self, observations: Mapping[str, Any]) -> dict[str, Any]:
        """Actions for the agents present in ``observations`` (``{agent: obs}``)."""

    def predict(self, observation: Mapping[str, Any], state: Any = None,
                episode_start: Any = None, deterministic: bool = True) -> tuple[dict, Any]:
        """SB3-style entry point: ``(actions, state)``. ``episode_start`` (bool or
        array) truthy ⇒ :meth:`reset` (no reseed) before acting. ``state`` is passed
        through; ``deterministic`` is accepted for compatibility (policies here are
        deterministic given their seed)."""
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        return self.act(observation), state

    def record(self) -> dict[str, Any]:
        """A YAML-safe description of the policy for result files."""
        return {"policy": type(self).__name__}
