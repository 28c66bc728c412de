"""Stress run: random configs, policies, actions and observations on tiny orchards.

Every registered policy that runs on any orchard plays random small configs (team
size, loss, latency, faults of every kind, capacities) on both kernel paths of the
env and of ALLIANCE. Asserted: nothing raises but the package's own error types,
apples are conserved, no task completes twice, and both paths give the same metrics.
Malformed actions and observations must raise ``ValueError`` subclasses naming the
agent.

The CI budget is ``STRESS_EXAMPLES`` (default 12) examples per test; run longer with
``STRESS_EXAMPLES=500 pytest -m stress``.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from alliance_marl.envs import orchard_v0
from alliance_marl.envs.config import ConfigError
from alliance_marl.policies.alliance.controller import ObservationError
from alliance_marl.policies.registry import make_policy

pytestmark = pytest.mark.stress
EXAMPLES = int(os.environ.get("STRESS_EXAMPLES", "12"))
POLICIES = ("alliance", "alliance-eta", "l-alliance", "greedy", "random", "hungarian-oracle",
            "auction-centralised", "es-params", "tuned", "rl-params", "rl-params-literal",
            "mappo", "ippo")
"""Every registered policy except ``marl`` and version-1 ``rl-params`` files, whose
networks take the default orchard's fixed-size feature vector."""
ALLIANCE_LIKE = ("alliance", "alliance-eta", "l-alliance", "es-params", "tuned")
KINDS = ("fail", "radio", "stall", "slow", "join")


@st.composite
def configs(draw):
    n = draw(st.integers(1, 3))
    cap = draw(st.lists(st.integers(20, 80), min_size=n, max_size=n))
    amount_max = draw(st.integers(1, min(cap)))
    thr = [draw(st.integers(1, c - amount_max + 1)) for c in cap]
    faults = []
    for _ in range(draw(st.integers(0, 2))):
        kind = draw(st.sampled_from(KINDS))
        ev = {"kind": kind, "robot": draw(st.integers(0, n - 1)),
              "at": draw(st.floats(0.0, 80.0))}
        if kind == "stall":
            ev["duration"] = draw(st.floats(1.0, 30.0))
        if kind == "slow":
            ev["factor"] = draw(st.floats(0.05, 1.0))
        if kind == "join":
            ev["base"] = 0
        faults.append(ev)
    return {"n_robots": n, "capacity": tuple(cap), "threshold": tuple(thr),
            "amount_min": 1, "amount_max": amount_max,
            "loss_prob": draw(st.sampled_from([0.0, 0.1, 0.5, 0.9])),
            "latency": draw(st.sampled_from([0.0, 0.3, 1.0])),
            "n_pickers": draw(st.integers(1, 4)),
            "baskets_per_picker": draw(st.integers(1, 3)),
            "faults": faults, "max_time": draw(st.sampled_from([40.0, 90.0]))}


def _episode(overrides, policy, seed, kernels):
    env = orchard_v0.parallel_env("small", kernels=kernels, **overrides)
    kw = {"kernels": "python" if kernels == "python" else "auto"} \
        if policy in ALLIANCE_LIKE else {}
    pol = make_policy(policy, env, **kw)
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    steps = 0
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
        steps += 1
        if steps % 50 == 0:
            _check(env.unwrapped.metrics())
    m = dict(env.unwrapped.metrics())
    _check(m)
    m.pop("wall_time", None)
    return m


def _check(m):
    total = (m["apples_waiting"] + m["apples_on_board"] + m["apples_delivered"]
             + m["apples_stranded"])
    assert total == m["apples_published"], m
    assert m["tasks_completed_twice"] == 0, m


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), k
        else:
            assert x == y, (k, x, y)


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(cfg=configs(), policy=st.sampled_from(POLICIES), seed=st.integers(0, 10_000))
def test_random_configs_conserve_apples_on_both_paths(cfg, policy, seed):
    try:
        a = _episode(cfg, policy, seed, "python")
    except ConfigError as exc:
        event(f"config refused: {str(exc).split(':')[0]}")
        return  # a combination the config refuses, with a clear error: fine
    event(f"ran {policy}")
    _same(a, _episode(cfg, policy, seed, "numba"))


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(action=st.one_of(st.integers(-10, 50), st.floats(allow_nan=True), st.text(max_size=3),
                        st.none(), st.lists(st.integers(0, 3), max_size=3)))
def test_malformed_actions_are_value_errors_naming_the_agent(action):
    env = orchard_v0.parallel_env("small")
    env.reset(seed=0)
    space = env.action_space(env.possible_agents[0])
    if isinstance(action, int) and not isinstance(action, bool) and space.contains(action):
        env.step(dict.fromkeys(env.agents, action))
        return
    with pytest.raises(ValueError, match="robot_0"):
        env.step(dict.fromkeys(env.agents, action))


FIELDS = ("time", "task_id", "inbox_task", "inbox_sender", "inbox_time")


def _f32(v: float) -> np.float32:
    """``v`` as the float32 an observation holds (finite values beyond its range
    saturate instead of warning)."""
    return np.float32(min(max(v, -3e38), 3e38)) if math.isfinite(v) else np.float32(v)


@settings(max_examples=EXAMPLES * 2, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(FIELDS),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.integers(-5, 2**40).map(float)),
       steps=st.integers(0, 30))
def test_fuzzed_observations_give_one_outcome_on_both_alliance_paths(field, value, steps):
    from alliance_marl.envs import obs_layout as L

    outcomes = []
    for kernels in ["python", "numba"]:
        from alliance_marl.envs import timed_tasks_v0

        env = timed_tasks_v0.parallel_env("thesis-1")
        pol = make_policy("alliance", env, kernels=kernels)
        pol.reset(seed=1)
        obs, _ = env.reset(seed=1)
        for _ in range(steps):
            obs, *_ = env.step(pol.act(obs))
        a = env.possible_agents[0]
        o = {k: {kk: vv.copy() for kk, vv in v.items()} for k, v in obs.items()}
        x = o[a]
        if field == "time":
            x["time"][0] = _f32(value)
        elif field == "task_id":
            x["tasks"][0, L.T_VALID] = 1.0
            x["tasks"][0, L.T_ID] = _f32(value)
        else:
            x["inbox"][0, L.I_VALID] = 1.0
            x["inbox"][0, [L.I_TASK, L.I_SENDER, L.I_TIME]] = 0.0
            col = {"inbox_task": L.I_TASK, "inbox_sender": L.I_SENDER,
                   "inbox_time": L.I_TIME}[field]
            x["inbox"][0, col] = _f32(value)
        try:
            outcomes.append(("ok", pol.act(o)[a]))
        except ObservationError as exc:
            assert "robot 0" in str(exc)
            outcomes.append(("error", str(exc)))
    assert len(set(outcomes)) == 1, outcomes


def test_the_stress_list_covers_the_registry():
    import json
    import subprocess
    import sys

    # a fresh interpreter: other tests register policies of their own
    out = subprocess.run([sys.executable, "-c", "import json; from alliance_marl.policies."
                          "registry import list_policies; print(json.dumps(list_policies()))"],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    left_out = set(json.loads(out)) - set(POLICIES)
    # aliases of listed policies, and the fixed-shape learned one
    assert left_out <= {"hungarian", "auction", "marl"}, left_out
