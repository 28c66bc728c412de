"""Registered learned policies: they reproduce the training envs' behaviour, load the
shipped checkpoints, and register under the expected names."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from alliance_marl.eval.runner import make_env, run_episode
from alliance_marl.train.checkpoint import load_checkpoint
from alliance_marl.train.policies import (
    CHECKPOINT_DIR,
    FACTORIES,
    SHIPPED,
    MarlPolicy,
    RLParamsPolicy,
)
from tests.train.helpers import TINY_TIMED, tuning_kwargs

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")


def _ppo_checkpoint(tmp_path, scope):
    import stable_baselines3 as sb3

    from alliance_marl.train.checkpoint import save_checkpoint
    from alliance_marl.train.train import make_params_vec_env
    from alliance_marl.train.tuning_env import TuningCore

    kw = tuning_kwargs()
    core = TuningCore(**kw)
    vec = make_params_vec_env(scope, kw, 1, "dummy", 0)
    model = sb3.PPO("MlpPolicy", vec, policy_kwargs={"net_arch": [8]}, n_steps=8,
                    batch_size=8, n_epochs=1, device="cpu", seed=1)
    model.learn(16)
    vec.close()
    config = {"env_id": "timed_tasks_v0", "preset": "thesis-1", "overrides": TINY_TIMED,
              "tuning": {**core.describe(), "scope": scope}}
    return save_checkpoint(tmp_path / f"p-{scope}.npz", model, "rl-params", config), core


@pytest.mark.parametrize("scope", ["team", "robot"])
def test_rl_params_policy_reproduces_the_tuning_env(tmp_path, scope):
    """Same features, same decisions: the episode under the registered policy equals
    the tuning-env episode driven by the same (numpy) actor."""
    from alliance_marl.train.tuning_env import make_tuning_env

    path, _ = _ppo_checkpoint(tmp_path, scope)
    ck = load_checkpoint(path)
    actor = ck.actor()
    env = make_tuning_env(scope, **tuning_kwargs())
    obs, _ = env.reset(seed=10_003)
    done, info = False, {}
    while not done:
        if scope == "team":
            obs, _, term, trunc, info = env.step(actor.act(obs))
            done = term or trunc
        else:
            obs, _, terms, truncs, infos = env.step({a: actor.act(o) for a, o in obs.items()})
            done = not env.agents
            info = infos["robot_0"]
    want = info["metrics"]
    e = make_env("timed_tasks_v0", "thesis-1", TINY_TIMED)
    pol = RLParamsPolicy(e, ck, trace=True)
    got = run_episode(pol, env=e, seed=10_003)
    assert got["T_task_mean"] == pytest.approx(want["T_task_mean"])
    assert got["T_mission"] == pytest.approx(want["T_mission"])
    assert pol.history and pol.record()["scope"] == scope


def test_marl_policy_reproduces_the_marl_env(tmp_path):
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO

    from alliance_marl.train.checkpoint import save_checkpoint
    from alliance_marl.train.train import make_marl_vec_env

    vec = make_marl_vec_env("timed_tasks_v0", "thesis-1", TINY_TIMED, action_repeat=3)
    model = MaskablePPO("MlpPolicy", vec, policy_kwargs={"net_arch": [16]}, n_steps=16,
                        batch_size=16, n_epochs=1, device="cpu", seed=0)
    model.learn(32)
    vec.close()
    path = save_checkpoint(tmp_path / "m.npz", model, "marl",
                           {"env_id": "timed_tasks_v0",
                            "marl": {"action_repeat": 3, "commit": True}})
    ck = load_checkpoint(path)
    actor = ck.actor()
    from alliance_marl.train.marl_env import MarlEnv

    env = MarlEnv("timed_tasks_v0", "thesis-1", TINY_TIMED, action_repeat=3)
    obs, _ = env.reset(seed=10_001)
    infos = {}
    while env.agents:
        x = np.stack([obs[a]["observation"] for a in env.possible_agents])
        m = np.stack([obs[a]["action_mask"] for a in env.possible_agents]).astype(bool)
        acts = actor.act(x, m)
        obs, _, _, _, infos = env.step(dict(zip(env.possible_agents, acts.tolist(),
                                                strict=True)))
    want = infos["robot_0"]["metrics"]
    e = make_env("timed_tasks_v0", "thesis-1", TINY_TIMED)
    got = run_episode(MarlPolicy(e, ck), env=e, seed=10_001)
    assert got["T_mission"] == pytest.approx(want["T_mission"])
    assert got["tasks_completed"] == want["tasks_completed"]


def test_wrong_env_and_kind_are_clear_errors(tmp_path):
    path, _ = _ppo_checkpoint(tmp_path, "team")
    ck = load_checkpoint(path)
    with pytest.raises(ValueError, match="trained on 'timed_tasks_v0'"):
        RLParamsPolicy(make_env("orchard_v0", "small"), ck)
    with pytest.raises(ValueError, match="expected 'marl'"):
        MarlPolicy(make_env("timed_tasks_v0", "thesis-1", TINY_TIMED), ck)


def test_register_names():
    """The learned policies reach the registry through the entry points setup.cfg
    declares (group alliance_marl.policies), one per FACTORIES entry; the installed
    metadata has them (else: pip install -e .)."""
    import configparser

    from alliance_marl.policies.registry import ENTRY_POINT_GROUP, list_policies, plugin_policies

    names = {"rl-params", "rl-params-literal", "marl", "tuned", "es-params", "mappo", "ippo"}
    assert set(FACTORIES) == names
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(os.path.dirname(__file__), "..", "..", "setup.cfg"))
    lines = cfg["options.entry_points"][ENTRY_POINT_GROUP].strip().splitlines()
    declared = dict((k.strip(), v.strip()) for k, v in (ln.split("=") for ln in lines))
    assert declared == {k: f"alliance_marl.train.policies:{f.__name__}"
                        for k, f in FACTORIES.items()}
    found = plugin_policies()
    assert {k: found.get(k) for k in names} == declared
    assert names <= set(list_policies())


@pytest.mark.parametrize("module", ["alliance_marl.train.policies", "alliance_marl.policies",
                                    "alliance_marl.train", "alliance_marl.eval.report"])
def test_modules_import_first_in_a_fresh_interpreter(module):
    p = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("kind", ["rl-params", "marl"])
def test_shipped_checkpoints_load_and_act(kind):
    path = os.path.join(CHECKPOINT_DIR, SHIPPED[(kind, "orchard_v0")])
    if not os.path.exists(path):
        pytest.skip(f"{path} not built")
    assert os.path.getsize(path) < 1_000_000
    ck = load_checkpoint(path, kind=kind)
    assert ck.meta["training"]["wall_time_s"] > 0 and ck.meta["training"]["env_steps"] > 0
    from alliance_marl.train.policies import FACTORIES

    env = make_env("orchard_v0", "default")
    pol = FACTORIES[kind](env)  # the default path is the shipped file
    row = run_episode(pol, env=env, seed=10_000, max_steps=300)
    assert row["steps"] == 300


def test_registry_dispatches_name_and_path():
    from alliance_marl.policies.registry import list_policies, make_policy

    assert {"rl-params", "marl", "tuned"} <= set(list_policies())
    from alliance_marl.train.policies import RLTaskParamsPolicy

    path = os.path.join(CHECKPOINT_DIR, SHIPPED[("rl-params", "orchard_v0")])
    env = make_env("orchard_v0", "default")
    # the shipped file is version 2; a version-1 checkpoint still loads as such
    assert isinstance(make_policy(f"rl-params:{path}", env), RLTaskParamsPolicy)
    v1 = os.path.join(CHECKPOINT_DIR, "rl-params-v1-orchard.npz")
    assert isinstance(make_policy(f"rl-params:{v1}", env), RLParamsPolicy)
    assert isinstance(make_policy("marl", env), MarlPolicy)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.update(decision_period=0), "decision_period"),
    (lambda t: t.update(scope="everyone"), "scope"),
    (lambda t: t["spec"]["max_factor"].update(phi=1e308), "max_factor"),
])
def test_checkpoint_settings_are_validated_like_training_flags(tmp_path, edit, message):
    """Settings changed through update_metadata (checksums rewritten) are still checked
    against the training bounds when the policy is built."""
    import copy

    from alliance_marl.train.checkpoint import update_metadata

    path, _ = _ppo_checkpoint(tmp_path, "robot")
    config = copy.deepcopy(load_checkpoint(path).config)
    edit(config["tuning"])
    update_metadata(path, {"config": config})
    with pytest.raises(ValueError, match=message):
        RLParamsPolicy(make_env("timed_tasks_v0", "thesis-1", TINY_TIMED),
                       load_checkpoint(path))
