"""Distance-aware L-ALLIANCE (``estimator="regression"``): the online task-time fit,
its parameters, persistence and whole missions."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0
from alliance_marl.envs.obs_layout import N_INBOX, N_SELF, N_TASK, TYPE_TIMED
from alliance_marl.eval.runner import run_episode
from alliance_marl.policies.alliance.params import AllianceParams
from alliance_marl.policies.alliance.task_params import (
    FEATURE_INDEX,
    N_FEATURES,
    TaskFeatures,
    TaskParamProvider,
)
from alliance_marl.policies.l_alliance import LAllianceSettings
from alliance_marl.policies.l_alliance.persistence import StatsFormatError, load_stats
from alliance_marl.policies.l_alliance.policy import LAlliancePolicy, learn_over_missions
from alliance_marl.policies.l_alliance.regression import RegressionParams, TaskTimeModel


def _row(route, is_return=0.0, load=0.0):
    r = [0.0] * N_FEATURES
    r[FEATURE_INDEX["route"]], r[FEATURE_INDEX["is_return"]] = route, is_return
    r[FEATURE_INDEX["load"]] = load
    return r


def test_model_recovers_a_linear_task_time_and_adds_the_residual_std():
    m = TaskTimeModel(window=50, min_trials=3)
    m.add((10.0, 0.0, 0.1), 20.5)
    m.add((20.0, 0.0, 0.5), 32.5)
    assert not m.ready  # fewer than min_trials
    rng = np.random.default_rng(0)
    for _ in range(40):
        d, load = rng.uniform(0, 60), rng.uniform(0, 1)
        m.add((d, 0.0, load), 10.0 + 1.0 * d + 5.0 * load)
    assert m.ready
    np.testing.assert_allclose(m.w[[0, 1, 3]], [10.0, 1.0, 5.0], rtol=1e-3, atol=0.05)
    assert m.sd < 0.05
    assert m.expected((30.0, 0.0, 0.0)) == pytest.approx(40.0, abs=0.1)
    assert len(m.trials) == 42 and TaskTimeModel(window=5).trials.maxlen == 5


def test_parameters_follow_the_predicted_time_shortest_first():
    m = TaskTimeModel(min_trials=2)
    assert m.min_trials == 5  # never fewer trials than coefficients + 1
    for d in (5.0, 12.5, 20.0, 27.5):
        m.add((d, 0.0, 0.0), 4.0 + d)
    assert not m.ready
    m.add((35.0, 0.0, 0.0), 39.0)
    s = LAllianceSettings(estimator="regression", min_delay=1.0, max_delay=10.0)
    fn = RegressionParams(m, s)
    near, far = fn.eval_row(_row(5.0)), fn.eval_row(_row(35.0))
    assert near["phi"] == near["psi"] == pytest.approx(m.expected((5.0, 0.0, 0.0)))
    # low / high = the fitted trials' range: the nearest gets min_delay, the farthest max
    assert near["delay"] == pytest.approx(1.0) and far["delay"] == pytest.approx(10.0)
    assert fn.eval_row(_row(20.0))["delay"] == pytest.approx(5.5)
    assert fn.eval_row(_row(80.0))["delay"] == 10.0  # beyond the trials: clipped
    untrained = RegressionParams(TaskTimeModel(), s)
    assert untrained.eval_row(_row(5.0)) is None
    # until the model is ready the robot's constants apply (delta_fast 100 /s = 1 s delay)
    prov = TaskParamProvider(untrained, TaskFeatures(0))
    prov.install(AllianceParams(psi=80.0))
    obs = {"self": np.zeros(N_SELF, np.float32), "tasks": np.zeros((2, N_TASK), np.float32),
           "inbox": np.zeros((1, N_INBOX), np.float32)}
    obs["tasks"][0, :2] = 1.0, 4.0  # valid, id 4
    prov.update(obs, ((TYPE_TIMED, 4),), [0], t=0.0)
    assert {o: prov.value(o, (TYPE_TIMED, 4)) for o in ("delay", "phi", "psi")} == {
        "delay": 100.0, "phi": 90.0, "psi": 80.0}


def test_settings_validate_the_estimator():
    with pytest.raises(ValueError, match="estimator"):
        LAllianceSettings(estimator="neural")
    with pytest.raises(ValueError, match="normalise"):
        LAllianceSettings(estimator="regression", normalise="robot_distance")
    with pytest.raises(ValueError, match="regression_window"):
        LAllianceSettings(regression_window=0)


@pytest.fixture(scope="module")
def learned():
    def env():
        return orchard_v0.parallel_env("hetero-speed-capacity")
    return learn_over_missions(env, 2, seed=1000, estimator="regression", rate_jitter=0.3)


def test_robots_learn_their_own_speed(learned):
    rob = learned["robots"]
    w = {a: r["regression"]["weights"] for a, r in rob.items()}
    assert all(r["phase"] == "adaptive" for r in rob.values())
    assert all(len(r["regression"]["trials"]) >= 3 for r in rob.values())
    # hetero-speed-capacity: robot speeds differ, so do the learned seconds per metre
    per_metre = sorted(v[1] for v in w.values())
    assert per_metre[-1] > 1.2 * per_metre[0] > 0


def test_stats_round_trip_and_reject_malformed_trials(learned, tmp_path):
    env = orchard_v0.parallel_env("hetero-speed-capacity")
    pol = LAlliancePolicy.from_env(env, stats=learned, estimator="regression")
    assert pol.stats()["robots"] == learned["robots"]
    m = run_episode(pol, env=env, seed=3)
    assert m["F_ratio"] == 100.0
    bad = json.loads(json.dumps(learned))
    bad["robots"]["robot_0"]["regression"]["trials"][0][3] = -1.0
    with pytest.raises(StatsFormatError, match=r"robot_0\.regression\.trials\[0\]"):
        load_stats(bad)
    with pytest.raises(StatsFormatError, match="estimator"):
        LAlliancePolicy.from_env(env, stats=learned)  # class-based policy, regression stats
    bad = json.loads(json.dumps(learned))
    bad["robots"]["robot_0"]["regression"]["trials"] *= 40
    with pytest.raises(StatsFormatError, match="at most 50"):
        load_stats(bad)


def test_registered_l_alliance_runs_the_regression_estimator():
    m = run_episode("l-alliance", preset="small", seed=0,
                    policy_kwargs={"estimator": "regression", "learn_missions": 1})
    assert m["F_ratio"] == 100.0 and math.isfinite(m["T_task_mean"])


def test_a_robot_slower_than_its_teammates_gets_long_delays():
    s = LAllianceSettings(estimator="regression", min_delay=1.0, max_delay=10.0)
    m = TaskTimeModel(min_trials=5)
    for d in (5.0, 10.0, 15.0, 20.0, 25.0):
        m.add((d, 0.0, 0.0), 60.0 + d)  # slow at every basket
    fn = RegressionParams(m, s)
    alone = fn.eval_row(_row(5.0))["delay"]
    for _ in range(5):
        m.add_teammate(1, 20.0)  # the teammate takes 20 s per task, as heard
    assert alone == pytest.approx(1.0)  # its own range only: the nearest is the shortest
    assert m.bounds() == (20.0, pytest.approx(85.0))
    # against the teammate (20 s): 1 + (65 - 20) * 9 / (85 - 20), not min_delay
    assert fn.eval_row(_row(5.0))["delay"] == pytest.approx(1 + 45 * 9 / 65)
