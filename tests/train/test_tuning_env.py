"""Parameter-tuning envs: API conformance, semantics of actions, rewards, episode end."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.eval.runner import run_episode
from alliance_marl.train.features import FEATURE_HIGH, ROBOT_FEATURES
from alliance_marl.train.param_actions import ParamSpec
from alliance_marl.train.tuning_env import (
    TRAIN_SEED_LIMIT,
    ParamTuningEnv,
    RobotParamTuningEnv,
    make_tuning_env,
)
from tests.train.helpers import TINY_TIMED, tuning_kwargs


def _run(env, action, seed):
    obs, _ = env.reset(seed=seed)
    total, n = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(action)
        total += r
        n += 1
        assert env.observation_space.contains(obs)
        if term or trunc:
            return total, term, trunc, info, n


def test_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    check_env(ParamTuningEnv(**tuning_kwargs()), skip_render_check=True)


def test_sb3_check_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    check_env(ParamTuningEnv(**tuning_kwargs()), warn=True)


def test_sb3_check_env_orchard():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    env = ParamTuningEnv("orchard_v0", "small", decision_period=10.0, max_periods=3)
    check_env(env, warn=True)


def test_robot_scope_parallel_api():
    from pettingzoo.test import parallel_api_test

    env = RobotParamTuningEnv(**tuning_kwargs())
    parallel_api_test(env, num_cycles=200)
    obs, _ = env.reset(seed=1)
    assert set(obs) == set(env.possible_agents)
    for a, o in obs.items():
        assert env.observation_space(a).contains(o)
        assert o.shape == (len(ROBOT_FEATURES) + 4,)


def test_zero_action_reproduces_hand_set_alliance():
    """All-zero multipliers = the registry's alliance policy, step for step."""
    env = ParamTuningEnv(**tuning_kwargs())
    total, term, trunc, info, _ = _run(env, np.zeros(4), seed=7)
    ref = run_episode("alliance", "timed_tasks_v0", "thesis-1", seed=7, overrides=TINY_TIMED)
    m = info["metrics"]
    assert term and not trunc
    assert m["T_task_mean"] == pytest.approx(ref["T_task_mean"])
    assert m["T_mission"] == pytest.approx(ref["T_mission"])
    # default reward: minus waiting in task-minutes; over an episode = -N mu(T_task) / 60
    assert total == pytest.approx(-m["tasks_published"] * m["T_task_mean"] / 60.0, rel=1e-6)


def test_robot_scope_zero_action_matches_team_scope():
    team = ParamTuningEnv(**tuning_kwargs())
    t_total, *_ = _run(team, np.zeros(4), seed=3)
    rob = RobotParamTuningEnv(**tuning_kwargs())
    rob.reset(seed=3)
    r_total = 0.0
    while rob.agents:
        _, rew, *_ = rob.step({a: np.zeros(4, dtype=np.float32) for a in rob.agents})
        r_total += rew["robot_0"]
    assert r_total == pytest.approx(t_total)


def test_action_changes_parameters_and_outcome():
    env = ParamTuningEnv(**tuning_kwargs(base_params={"delta_fast": 4.0}), max_factor=8.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 1.0, 0.0]))
    assert info["params"]["delta_fast"] == pytest.approx(32.0)
    p = env.core.team.params("robot_0")
    assert p.get("delta_fast") == pytest.approx(32.0)
    slow, *_ = _run(env, np.array([0.0, 0.0, -1.0, 0.0]), seed=0)
    fast, *_ = _run(env, np.array([0.0, 0.0, 1.0, 0.0]), seed=0)
    assert fast > slow


def test_robot_scope_sets_per_robot_parameters():
    env = RobotParamTuningEnv(**tuning_kwargs())
    env.reset(seed=0)
    acts = {"robot_0": np.array([1.0, 0, 0, 0], np.float32),
            "robot_1": np.array([-1.0, 0, 0, 0], np.float32)}
    _, _, _, _, infos = env.step(acts)
    team = env.core.team
    assert team.params("robot_0").get("phi") == pytest.approx(90.0 * 4)
    assert team.params("robot_1").get("phi") == pytest.approx(90.0 / 4)
    # delta_slow follows the L-ALLIANCE rule theta / phi with the new phi (m = 1)
    assert team.params("robot_1").get("delta_slow") == pytest.approx(100.0 / 22.5)
    assert infos["robot_0"]["params"]["robot_0"]["phi"] == pytest.approx(360.0)


def test_param_spec_mapping_and_errors():
    spec = ParamSpec(("phi", "delta_slow", "psi", "lam"), max_factor={"phi": 2.0},
                     base={"delta_slow": 3.0})
    v = spec.values([1.0, -1.0, 0.0, 0.5])
    assert v["phi"] == pytest.approx(180.0)
    assert v["delta_slow"] == pytest.approx(3.0 / 4.0)
    assert v["psi"] == pytest.approx(90.0)
    assert v["lam"] == pytest.approx(300.0 * 2.0)
    assert spec.values([5.0, 0, 0, 0])["phi"] == pytest.approx(180.0)  # clipped
    with pytest.raises(ValueError, match="expected"):
        spec.values([0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        spec.values([np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="names"):
        ParamSpec(("theta",))
    with pytest.raises(ValueError, match="max_factor"):
        ParamSpec(("phi",), max_factor=0.5)


def test_termination_versus_truncation():
    env = ParamTuningEnv(**tuning_kwargs())
    _, term, trunc, _, _ = _run(env, np.zeros(4), seed=0)
    assert term and not trunc
    short = ParamTuningEnv(**tuning_kwargs(overrides={**TINY_TIMED, "max_time": 3.0}))
    _, term, trunc, info, _ = _run(short, np.zeros(4), seed=0)
    assert trunc and not term and info["metrics"]["F_ratio"] < 100
    capped = ParamTuningEnv(**tuning_kwargs(), max_periods=2)
    _, term, trunc, _, n = _run(capped, np.zeros(4), seed=0)
    assert trunc and not term and n == 2
    with pytest.raises(RuntimeError, match="reset"):
        capped.step(np.zeros(4))


def test_unseeded_resets_use_training_seeds_and_are_reproducible():
    a, b = ParamTuningEnv(**tuning_kwargs()), ParamTuningEnv(**tuning_kwargs())
    seeds_a = [a.reset(seed=5)[1]["episode_seed"]] + [a.reset()[1]["episode_seed"]
                                                       for _ in range(3)]
    seeds_b = [b.reset(seed=5)[1]["episode_seed"]] + [b.reset()[1]["episode_seed"]
                                                       for _ in range(3)]
    assert seeds_a == seeds_b
    assert all(0 <= s < TRAIN_SEED_LIMIT for s in seeds_a)


def test_features_in_bounds_on_orchard():
    env = make_tuning_env("robot", env_id="orchard_v0", preset="small", decision_period=20.0,
                          max_periods=6)
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    while env.agents:
        for o in obs.values():
            assert np.all(o[:len(ROBOT_FEATURES)] >= 0)
            assert np.all(o <= FEATURE_HIGH)
        obs, *_ = env.step({a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents})


def test_bad_arguments():
    with pytest.raises(ValueError, match="scope"):
        ParamTuningEnv(**tuning_kwargs(), scope="robot")
    with pytest.raises(ValueError, match="decision_period"):
        ParamTuningEnv(**tuning_kwargs(decision_period=0.01))
    env = ParamTuningEnv(**tuning_kwargs())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.core.step(np.zeros(3))
