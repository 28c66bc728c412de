"""Per-(robot, task) ALLIANCE parameters: features, bounds, the linear function, and
the hand-set equivalence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.envs.obs_layout import (
    ACTIVATED,
    B_DIST,
    B_DX,
    B_DY,
    FINISHED,
    I_KIND,
    I_SENDER,
    I_TASK,
    I_TYPE,
    I_VALID,
    N_BASE,
    N_INBOX,
    N_SELF,
    N_TASK,
    S_CAPACITY,
    S_LOAD,
    S_SPEED_LIMIT,
    S_X,
    S_Y,
    T_AGE,
    T_AMOUNT,
    T_DIST,
    T_DX,
    T_DY,
    T_ID,
    T_VALID,
    TYPE_COLLECTION,
)
from alliance_marl.policies.alliance.params import AllianceParams
from alliance_marl.policies.alliance.policy import AlliancePolicy
from alliance_marl.policies.alliance.task_params import (
    ETA_MAX,
    FEATURE_INDEX,
    N_FEATURES,
    TASK_FEATURES,
    LinearTaskParams,
    TaskFeatures,
    TaskParamBounds,
    TaskParamProvider,
    eta_rule,
)
from alliance_marl.policies.field_map import FieldMap
from alliance_marl.policies.registry import make_policy

FEATURE = st.floats(min_value=0.0, max_value=1e4, allow_nan=False)
WEIGHT = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


def _obs(tasks=(), bases=(), load=0.0, cap=30.0, v=1.0, xy=(0.0, 0.0), inbox=()):
    """One observation dict: ``tasks`` (id, dx, dy, amount, age), ``bases`` (dx, dy),
    ``inbox`` (sender, task, kind)."""
    s = np.zeros(N_SELF, np.float32)
    s[S_X], s[S_Y], s[S_LOAD], s[S_CAPACITY], s[S_SPEED_LIMIT] = *xy, load, cap, v
    t = np.zeros((4, N_TASK), np.float32)
    for k, (tid, dx, dy, amount, age) in enumerate(tasks):
        t[k, [T_VALID, T_ID, T_DX, T_DY, T_DIST, T_AMOUNT, T_AGE]] = (
            1, tid, dx, dy, math.hypot(dx, dy), amount, age)
    b = np.zeros((max(len(bases), 1), N_BASE), np.float32)
    for k, (dx, dy) in enumerate(bases):
        b[k, [B_DX, B_DY, B_DIST]] = dx, dy, math.hypot(dx, dy)
    ib = np.zeros((4, N_INBOX), np.float32)
    for k, (sender, task, kind) in enumerate(inbox):
        ib[k, [I_VALID, I_SENDER, I_TASK, I_TYPE, I_KIND]] = 1, sender, task, \
            TYPE_COLLECTION, kind
    return {"self": s, "tasks": t, "bases": b[:len(bases)] if bases else b[:0], "inbox": ib}


def test_features_from_the_robots_own_observation():
    f = TaskFeatures(index=0, field=None, tau=2.0)
    obs = _obs(tasks=[(7, 3.0, 4.0, 10, 12.5), (8, 6.0, 8.0, 40, 1.0)], bases=[(0.0, -2.0)],
               load=10.0, cap=30.0, v=0.5, inbox=[(1, 7, ACTIVATED), (0, 8, ACTIVATED)])
    F = f.matrix(obs, [0, 1], 1, t=10.0)
    assert F.shape == (3, N_FEATURES)
    col = FEATURE_INDEX
    np.testing.assert_allclose(F[:, col["route"]], [5.0, 10.0, 2.0])
    np.testing.assert_allclose(F[:, col["eta"]], [10.0, 20.0, 4.0])
    np.testing.assert_allclose(F[:, col["fit"]], [0.5, 2.0, 0.0])
    np.testing.assert_allclose(F[:, col["age"]], [12.5, 1.0, 0.0])
    # robot 1's claim on task 7 counts; the robot's own message about task 8 does not
    np.testing.assert_allclose(F[:, col["claimed"]], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(F[:, col["load"]], [1 / 3] * 3)
    np.testing.assert_allclose(F[:, col["base"]], [2.0] * 3)
    np.testing.assert_allclose(F[:, col["is_return"]], [0.0, 0.0, 1.0])
    # the claim expires after tau, a FINISHED message ends it at once
    quiet = _obs(tasks=[(7, 3.0, 4.0, 10, 12.5)])
    assert f.matrix(quiet, [0], 0, t=11.9)[0, col["claimed"]] == 1.0
    assert f.matrix(quiet, [0], 0, t=12.1)[0, col["claimed"]] == 0.0
    f.matrix(_obs(tasks=[(7, 3.0, 4.0, 10, 12.5)], inbox=[(1, 7, ACTIVATED)]), [0], 0, t=13.0)
    fin = _obs(tasks=[(7, 3.0, 4.0, 10, 12.5)], inbox=[(1, 7, FINISHED)])
    assert f.matrix(fin, [0], 0, t=13.1)[0, col["claimed"]] == 0.0
    # a stopped robot has the capped ETA
    assert f.matrix(_obs(tasks=[(7, 3.0, 4.0, 1, 0)], v=0.0), [0], 0, 0.0)[0, 1] == ETA_MAX


def test_scalar_route_equals_the_vectorised_route_length():
    env = orchard_v0.parallel_env("default")
    fm = FieldMap.from_config(env.unwrapped.config)
    rng = np.random.default_rng(0)
    lo, hi = fm.band
    pts = rng.uniform([lo - 5, fm.y0 - 3], [hi + 5, fm.y0 + fm.n_rows * fm.row_spacing + 3],
                      size=(400, 4, 2)).reshape(-1, 2, 2)
    vec = fm.route_length(pts[:, 0], pts[:, 1])
    scalar = [fm.route(float(p[0, 0]), float(p[0, 1]), float(p[1, 0]), float(p[1, 1]))
              for p in pts]
    assert np.array_equal(vec, np.array(scalar))


@settings(max_examples=200, deadline=None)
@given(bias=st.lists(WEIGHT, min_size=3, max_size=3),
       w=st.lists(WEIGHT, min_size=N_FEATURES, max_size=N_FEATURES),
       row=st.lists(FEATURE, min_size=N_FEATURES, max_size=N_FEATURES))
def test_bounds_hold_for_any_weights(bias, w, row):
    fn = LinearTaskParams(bias=dict(zip(("delay", "phi", "psi"), bias, strict=True)),
                          weights={o: dict(zip(TASK_FEATURES, w, strict=True))
                                   for o in ("delay", "phi", "psi")})
    b = TaskParamBounds()
    prov = TaskParamProvider(fn, TaskFeatures(0), b)
    params = AllianceParams()
    prov.install(params)
    vals = prov._evaluate(row)
    assert b.delta_min <= vals["delay"] <= b.delta_max
    assert b.phi_min <= vals["phi"] <= b.phi_max and b.psi_min <= vals["psi"] <= b.psi_max
    # delta_slow = theta / phi stays > 0 as well
    assert params.theta / vals["phi"] > 0


def test_nan_outputs_take_the_slow_end_of_the_bounds():
    class Nan:
        outputs = ("delay", "phi")

        def __call__(self, F):
            return {"delay": np.full(len(F), np.nan), "phi": np.full(len(F), np.nan)}

    b = TaskParamBounds()
    prov = TaskParamProvider(Nan(), TaskFeatures(0), b)
    prov.install(AllianceParams())
    vals = prov._evaluate([0.0] * N_FEATURES)
    assert vals["delay"] == b.delta_min and vals["phi"] == b.phi_max


def test_linear_function_array_and_row_paths_agree():
    rng = np.random.default_rng(3)
    fn = LinearTaskParams(bias={"delay": 0.3, "psi": 50.0},
                          weights={"delay": dict(zip(TASK_FEATURES, rng.normal(size=8),
                                                     strict=True)),
                                   "psi": {"route": 0.7}})
    F = rng.uniform(0, 50, (20, N_FEATURES))
    arr = fn(F)
    for i, row in enumerate(F.tolist()):
        r = fn.eval_row(row)
        assert r["delay"] == arr["delay"][i] and r["psi"] == arr["psi"][i]
    assert LinearTaskParams.from_dict(fn.as_dict()).as_dict() == fn.as_dict()


@pytest.mark.parametrize("bad, match", [
    (dict(bias={"delay": 1.0}, weights={"delay": {"speed": 1.0}}), "unknown feature"),
    (dict(bias={"delay": float("nan")}), "finite"),
    (dict(bias={"lam": 1.0}), "unknown output"),
    (dict(bias={"delay": 1.0}, weights={"phi": {"route": 1.0}}), "no bias"),
    (dict(bias={"delay": "1"}, weights={"delay": {"route": True}}), "finite"),
])
def test_linear_function_rejects_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        LinearTaskParams(**bad)


@pytest.mark.parametrize("kw", [dict(delta_min=0.0), dict(delta_min=5.0, delta_max=1.0),
                                dict(phi_max=math.inf), dict(psi_min=-1.0)])
def test_bounds_reject_rates_that_could_reach_zero(kw):
    with pytest.raises(ValueError, match="TaskParamBounds"):
        TaskParamBounds(**kw)


def test_provider_rejects_callable_base_values_and_bad_outputs():
    with pytest.raises(ValueError, match="outputs"):
        TaskParamProvider(lambda F: {}, TaskFeatures(0))
    prov = TaskParamProvider(eta_rule(), TaskFeatures(0))
    with pytest.raises(ValueError, match="callables"):
        prov.install(AllianceParams(delta_fast=lambda key, t: 1.0))


def test_nearer_robot_is_more_impatient():
    fm = FieldMap.from_config(orchard_v0.parallel_env("default").unwrapped.config)
    rates = []
    for dx in (2.0, 20.0):
        prov = TaskParamProvider(eta_rule(0.2, 0.1), TaskFeatures(0, fm))
        prov.install(AllianceParams())
        obs = _obs(tasks=[(5, dx, 0.0, 5, 0.0)], xy=(fm.headland_x[0], fm.y0 - 2.0))
        prov.update(obs, ((TYPE_COLLECTION, 5),), [0], t=0.0)
        rates.append(prov.value("delay", (TYPE_COLLECTION, 5)))
    assert rates[0] == pytest.approx(100 / (0.2 + 0.2)) and rates[1] == pytest.approx(
        100 / (0.2 + 2.0))


def _trajectory(env, pol, seed, steps=None):
    """Actions and metrics of one episode (every step's actions, as a list)."""
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    acts = []
    while env.agents and (steps is None or len(acts) < steps):
        a = pol.act(obs)
        acts.append({k: (v if isinstance(v, int) else (v["target"], v["twist"].tobytes()))
                     for k, v in a.items()})
        obs, *_ = env.step(a)
    return acts, env.unwrapped.metrics()


HAND_SET = LinearTaskParams(bias={"delay": 1.0, "phi": 90.0, "psi": 90.0},
                            weights={"delay": {"route": 0.0}})
"""Ignores every feature: delay 1 s (= theta / delta_fast = 100 / 100), phi = psi = 90 s."""


@pytest.mark.parametrize("mode, preset, seed", [("task", "small", 0), ("task", "small", 3),
                                                ("velocity", "small", 1)])
def test_function_that_ignores_distance_is_hand_set_alliance_bit_for_bit(mode, preset, seed):
    env = orchard_v0.parallel_env(preset, action_mode=mode, loss_prob=0.2)
    ref = _trajectory(env, make_policy("alliance", env), seed)
    got = _trajectory(env, make_policy("alliance", env, task_params=HAND_SET), seed)
    assert ref[0] == got[0]
    assert ref[1] == got[1]


def test_hand_set_equivalence_on_the_timed_env_against_the_compiled_controllers():
    env = timed_tasks_v0.parallel_env("thesis-1", n_robots=4)
    ref_pol = make_policy("alliance", env)
    fn_pol = make_policy("alliance", env, task_params=HAND_SET)
    ref = _trajectory(env, ref_pol, 2)
    assert all(c.compiled for c in ref_pol.controllers.values())
    got = _trajectory(env, fn_pol, 2)
    assert not any(c.compiled for c in fn_pol.controllers.values())
    assert ref == got


def test_alliance_eta_completes_in_both_modes_and_records_its_function():
    for mode in ("task", "velocity"):
        env = orchard_v0.parallel_env("small", action_mode=mode)
        pol = make_policy("alliance-eta", env)
        _, m = _trajectory(env, pol, 0)
        assert m["F_ratio"] == 100.0
        rec = pol.record()
        assert set(rec["task_params"]) == set(env.possible_agents)
        assert all(r["function"]["weights"] == {"delay": {"route": 0.1}}
                   for r in rec["task_params"].values())
        assert rec["options"]["reset_while_active"] is False


def test_task_params_change_the_decisions():
    env = orchard_v0.parallel_env("small")
    plain = _trajectory(env, AlliancePolicy.from_env(env, reset_while_active=False), 0)
    eta = _trajectory(env, make_policy("alliance-eta", env), 0)
    assert plain[0] != eta[0]


def test_timed_task_features_have_no_capacity_and_no_distance():
    env = timed_tasks_v0.parallel_env("thesis-1")
    obs, _ = env.reset(seed=0)
    for _ in range(15):
        obs, *_ = env.step({a: 0 for a in env.agents})
    o = obs["robot_0"]
    slots = [k for k in range(len(o["tasks"])) if o["tasks"][k, T_VALID] > 0.5]
    assert slots
    F = TaskFeatures(0).matrix(o, slots, 0, float(o["time"][0]))
    col = FEATURE_INDEX
    assert (F[:, col["fit"]] == 0).all() and (F[:, col["route"]] == 0).all()
    assert (F[:, col["age"]] > 0).any()


def test_psi_is_fixed_at_activation_and_phi_when_a_claim_is_first_weighed():
    fn = LinearTaskParams(bias={"delay": 0.2, "phi": 10.0, "psi": 10.0},
                          weights={"phi": {"route": 1.0}, "psi": {"route": 2.0}})
    prov = TaskParamProvider(fn, TaskFeatures(0))
    params = AllianceParams()
    prov.install(params)
    key = (TYPE_COLLECTION, 5)

    def step(dist, t):
        obs = _obs(tasks=[(5, dist, 0.0, 5, 0.0)] if dist is not None else [])
        prov.update(obs, (key,) if dist is not None else (), [0] if dist is not None else [],
                    t=t)

    step(20.0, 0.0)
    prov.on_activate(key)
    assert params.phi(1, key, 0.0) == 30.0 and params.psi(key, 0.0) == 50.0
    step(5.0, 1.0)  # the robot came closer: its live values change, the fixed ones do not
    assert params.psi(key, 1.0) == 50.0 and prov.value("psi", key, live=True) == 20.0
    assert params.phi(1, key, 1.0) == 30.0 and params.phi(2, key, 1.0) == 15.0
    assert params.delta_fast(key, 1.0) == pytest.approx(100 / 0.2)
    prov.on_activate(None)
    assert params.psi(key, 1.0) == 20.0
    step(None, 2.0)  # the task left the observation: its fixed phi values are dropped
    step(8.0, 3.0)
    assert params.phi(1, key, 3.0) == 18.0
