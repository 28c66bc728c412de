"""Invariants under long random-action rollouts: apples are conserved, loads never
exceed capacity, no task completes twice."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import orchard_v0
from tests.conftest import masked_random_actions

CASES = [
    ("small", {}),
    ("small", {"action_mode": "velocity"}),
    ("default", {"loss_prob": 0.3, "capacity": (40, 60, 80), "threshold": (16, 30, 56)}),
    ("default", {"faults": [{"kind": "fail", "robot": 0, "at": 200.0},
                            {"kind": "join", "robot": 2, "at": 100.0}],
                 "mttf": 600.0, "mttr": 30.0}),
]


@pytest.mark.parametrize("preset, kw", CASES)
def test_conservation_and_capacity(preset, kw):
    env = orchard_v0.parallel_env(preset, **kw)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=11)
    steps = 0
    completed_before = 0
    while env.agents and steps < 6000:
        # bias towards useful targets so that baskets actually move
        obs, _, _, _, _ = env.step(masked_random_actions(env, obs, rng))
        steps += 1
        if steps % 10:
            continue
        m = env.unwrapped.metrics()
        total = (m["apples_waiting"] + m["apples_on_board"] + m["apples_delivered"]
                 + m["apples_stranded"])
        assert total == m["apples_published"], (steps, m)
        assert m["tasks_completed_twice"] == 0
        assert m["tasks_completed"] >= completed_before
        completed_before = m["tasks_completed"]
        for a in env.possible_agents:
            s = obs[a]["self"]
            assert 0 <= s[L.S_LOAD] <= s[L.S_CAPACITY], a
    m = env.unwrapped.metrics()
    assert m["apples_published"] > 0
