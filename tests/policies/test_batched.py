"""Batched team policies over a vector env equal the per-env policies."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.policies.batched import BatchedTeamPolicy
from alliance_marl.policies.registry import make_policy


def _single_episodes(mod, preset, ov, name, seed, steps):
    """(observation of robot_0's tasks, actions) per step of the single env and policy,
    resetting both (unseeded) when an episode ends, as the vector env does."""
    env = mod.parallel_env(preset, **ov)
    pol = make_policy(name, env)
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    out, restart = [], False
    for _ in range(steps):
        if restart:
            pol.reset()
            obs, _ = env.reset()
            out.append(None)
            restart = False
            continue
        acts = pol.act(obs)
        out.append([int(acts[a]) for a in env.possible_agents])
        obs, _, term, trunc, _ = env.step(acts)
        restart = any(term.values()) or any(trunc.values())
    return out, env.metrics()


@pytest.mark.parametrize("mod,preset,ov,name", [
    (orchard_v0, "small", {"max_time": 60.0, "loss_prob": 0.2}, "alliance"),
    (orchard_v0, "small", {"max_time": 60.0}, "alliance-eta"),
    (timed_tasks_v0, "thesis-1", {"n_robots": 3, "n_tasks": 6}, "alliance"),
    (orchard_v0, "small", {"max_time": 60.0}, "greedy"),
    (orchard_v0, "small", {"max_time": 60.0}, "rl-params"),
])
def test_batched_policy_plays_the_per_env_episodes(mod, preset, ov, name):
    B, steps, seed = 3, 1400, 11
    venv = mod.vector_env(B, preset, **ov)
    pol = BatchedTeamPolicy.from_vector_env(name, venv)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    got = [[] for _ in range(B)]
    ends = 0
    for _ in range(steps):
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        for b in range(B):
            got[b].append(None if waiting[b] else a[b].tolist())
        obs, _, term, trunc, _ = venv.step(a)
        ends += int((term | trunc).sum())
    assert ends >= B
    for b in range(B):
        ref, metrics = _single_episodes(mod, preset, ov, name, seed + b, steps)
        # the vector env's reset step shows as None in both lists
        assert got[b][:len(ref)] == ref, b
        assert venv.envs[b].metrics() == pytest.approx(metrics, nan_ok=True)


def test_batched_policy_checks_its_inputs():
    venv = orchard_v0.vector_env(2, "small")
    pol = BatchedTeamPolicy.from_vector_env("alliance", venv)
    with pytest.raises(ValueError, match="expected None, an int, or 2 seeds"):
        pol.reset(seed=[1])
    obs, _ = venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"episode_start has shape \(3,\)"):
        pol.act(obs, np.zeros(3, bool))
    with pytest.raises(ValueError, match=r"skip has shape \(1,\)"):
        pol.act(obs, None, np.zeros(1, bool))
