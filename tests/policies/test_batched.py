"""Batched team policies over a vector env equal the per-env policies."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.policies.batched import BatchedTeamPolicy
from alliance_marl.policies.registry import make_policy


def _single_episodes(mod, preset, ov, name, seed, steps, **pol_kw):
    """(observation of robot_0's tasks, actions) per step of the single env and policy,
    resetting both (unseeded) when an episode ends, as the vector env does."""
    env = mod.parallel_env(preset, **ov)
    pol = make_policy(name, env, **pol_kw)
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


def _attempts(pol):
    return {a: [(x.robot, x.key, x.start, x.end, x.outcome) for x in c.params.attempts.attempts]
            for a, c in pol.controllers.items()}


def test_compiled_alliance_steps_in_one_call_and_equals_per_env():
    """ALLIANCE over a batch steps every compiled controller in one kernel call; a team
    of Python controllers and a parameter changed mid-episode take the other path; all
    equal the per-env runs, attempt logs included."""
    ov, B, steps, seed = {"max_time": 80.0, "loss_prob": 0.1}, 3, 1700, 4
    venv = orchard_v0.vector_env(B, "small", **ov)
    kernels = ["auto", "python", "auto"]
    pol = BatchedTeamPolicy([make_policy("alliance", e, kernels=k)
                             for e, k in zip(venv.envs, kernels, strict=True)],
                            venv.possible_agents)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    got = [[] for _ in range(B)]
    for t in range(steps):
        if t == 300:  # a new constant: reloaded; a callable: that robot goes to Python
            pol.policies[0].set_params(psi=7.0)
            pol.policies[2].params("robot_1").set(phi=lambda k, key, t: 3.0)
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        for b in range(B):
            got[b].append(None if waiting[b] else a[b].tolist())
        obs, *_ = venv.step(a)
    assert pol._alliance()
    for b in range(B):
        env = orchard_v0.parallel_env("small", **ov)
        ref = make_policy("alliance", env, kernels=kernels[b])
        ref.reset(seed=seed + b)
        o, _ = env.reset(seed=seed + b)
        restart = False
        for t in range(steps):
            if t == 300 and b == 0:
                ref.set_params(psi=7.0)
            if t == 300 and b == 2:
                ref.params("robot_1").set(phi=lambda k, key, t: 3.0)
            if restart:
                ref.reset()
                o, _ = env.reset()
                restart = False
                assert got[b][t] is None
                continue
            acts = ref.act(o)
            assert got[b][t] == [int(acts[x]) for x in env.possible_agents], (b, t)
            o, _, term, trunc, _ = env.step(acts)
            restart = any(term.values()) or any(trunc.values())
        assert _attempts(pol.policies[b]) == _attempts(ref), b
    compiled = [[c.compiled for c in p.controllers.values()] for p in pol.policies]
    assert compiled[0] == [True, True] and compiled[1] == [False, False]
    assert compiled[2] == [True, False]
