"""Malformed observations get one behaviour on both ALLIANCE paths: an
ObservationError naming the robot and the field, and no allocation from the value."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import timed_tasks_v0
from alliance_marl.envs.obs_layout import I_SENDER, I_TASK, I_TIME, I_VALID, T_ID, T_VALID
from alliance_marl.policies.alliance.controller import MAX_ID, ObservationError
from alliance_marl.policies.registry import make_policy

KERNELS = ["python", "numba"]


def _obs_after_steps(kernels, n=3):
    env = timed_tasks_v0.parallel_env("thesis-1")
    pol = make_policy("alliance", env, kernels=kernels)
    pol.reset(seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        obs, *_ = env.step(pol.act(obs))
    return pol, {a: {k: v.copy() for k, v in o.items()} for a, o in obs.items()}, \
        env.possible_agents[0]


def _task(o, v):
    o["tasks"][0, T_VALID] = 1.0
    o["tasks"][0, T_ID] = v


def _inbox(o, col, v):
    o["inbox"][0, I_VALID] = 1.0
    o["inbox"][0, I_TASK] = 0.0
    o["inbox"][0, I_SENDER] = 1.0
    o["inbox"][0, I_TIME] = 0.0
    o["inbox"][0, col] = v


CASES = {
    "time nan": (lambda o: o["time"].__setitem__(0, np.nan), "'time' = nan"),
    "time negative": (lambda o: o["time"].__setitem__(0, -1.0), "'time' = -1.0"),
    "task id huge": (lambda o: _task(o, 1e12), "'tasks' id 999999995904.0"),
    "task id over the bound": (lambda o: _task(o, MAX_ID + 2.0), "'tasks' id"),
    "task id negative": (lambda o: _task(o, -5.0), "'tasks' id -5.0"),
    "task id nan": (lambda o: _task(o, np.nan), "'tasks' id nan"),
    "task id fractional": (lambda o: _task(o, 2.5), "'tasks' id 2.5"),
    "inbox task id": (lambda o: _inbox(o, I_TASK, 1e12), "'inbox' task id"),
    "inbox sender": (lambda o: _inbox(o, I_SENDER, -1.0), "'inbox' sender id -1.0"),
    "inbox time": (lambda o: _inbox(o, I_TIME, np.inf), "'inbox' time = inf"),
}


@pytest.mark.parametrize("kernels", KERNELS)
@pytest.mark.parametrize("case", list(CASES))
def test_malformed_observations_raise_the_same_error_on_both_paths(kernels, case):
    pol, obs, a = _obs_after_steps(kernels)
    edit, message = CASES[case]
    edit(obs[a])
    with pytest.raises(ObservationError, match=f"robot 0: observation {message}"):
        pol.act(obs)


@pytest.mark.parametrize("kernels", KERNELS)
def test_well_formed_large_ids_still_work(kernels):
    pol, obs, a = _obs_after_steps(kernels)
    _task(obs[a], 5000.0)  # a large but valid id: accepted, the arrays grow
    assert isinstance(pol.act(obs)[a], int)
