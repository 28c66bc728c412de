"""Shared test helpers."""

from __future__ import annotations

import numpy as np
import pytest


def masked_random_actions(env, obs, rng):
    """Uniform random target among those the action mask allows (twist in velocity mode)."""
    out = {}
    velocity = env.unwrapped.config.action_mode == "velocity" if hasattr(
        env.unwrapped, "config") and hasattr(env.unwrapped.config, "action_mode") else False
    for a in env.agents:
        choices = np.flatnonzero(obs[a]["action_mask"])
        tgt = int(choices[rng.integers(len(choices))])
        out[a] = {"target": tgt, "twist": rng.uniform(-1, 1, 2).astype(np.float32)} \
            if velocity else tgt
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def rollout(env, policy, steps, seed=0):
    """Observations of up to ``steps`` steps of ``policy(obs) -> actions`` after
    ``reset(seed)``, the reset's first; stops when the episode ends."""
    obs, _ = env.reset(seed=seed)
    hist = [obs]
    for _ in range(steps):
        if not env.agents:
            break
        obs, *_ = env.step(policy(obs))
        hist.append(obs)
    return hist
