"""AlliancePolicy / TeamPolicy / registry: built from an env's public surface only."""

from __future__ import annotations

import types

import numpy as np
import pytest
import yaml
from gymnasium import spaces

from alliance_marl.envs.config import OrchardConfig
from alliance_marl.envs.obs_layout import N_BASE, N_INBOX, N_SELF, N_TASK, TYPE_TIMED
from alliance_marl.policies import AlliancePolicy, TeamPolicy, list_policies, make_policy
from alliance_marl.policies import register_policy as register

from .policy_fakes import Msg, make_obs, times

ALLOWED = {"possible_agents", "action_space", "observation_space", "unwrapped"}


class StrictEnv:
    """Exposes only the public surface a policy may read; anything else raises."""

    def __init__(self, config, n_agents, n_slots, n_bases, velocity=False, n_rays=5):
        n_targets = 1 + n_slots + n_bases
        obs = {"self": spaces.Box(-1e9, 1e9, (N_SELF,), np.float32)}
        if n_bases:
            obs["proximity"] = spaces.Box(0, 1e9, (n_rays,), np.float32)
            obs["bases"] = spaces.Box(-1e9, 1e9, (n_bases, N_BASE), np.float32)
        obs["tasks"] = spaces.Box(-1e9, 1e9, (n_slots, N_TASK), np.float32)
        obs["inbox"] = spaces.Box(-1e9, 1e9, (8, N_INBOX), np.float32)
        obs["time"] = spaces.Box(0, 1e9, (1,), np.float32)
        obs["action_mask"] = spaces.Box(0, 1, (n_targets,), np.int8)
        act = (spaces.Dict({"target": spaces.Discrete(n_targets),
                            "twist": spaces.Box(-1, 1, (2,), np.float32)})
               if velocity else spaces.Discrete(n_targets))
        d = object.__getattribute__(self, "__dict__")
        d["_agents"] = [f"robot_{i}" for i in range(n_agents)]
        d["_obs"], d["_act"] = spaces.Dict(obs), act
        d["_unwrapped"] = types.SimpleNamespace(config=config)
        d["accessed"] = []

    def __getattribute__(self, name):
        d = object.__getattribute__(self, "__dict__")
        if name in ("accessed", "__dict__", "__class__"):
            return object.__getattribute__(self, name)
        d["accessed"].append(name)
        if name not in ALLOWED:
            raise AttributeError(f"policy touched env.{name}")
        if name == "possible_agents":
            return list(d["_agents"])
        if name == "action_space":
            return lambda agent: d["_act"]
        if name == "observation_space":
            return lambda agent: d["_obs"]
        return StrictUnwrapped(d["_unwrapped"].config)


class StrictUnwrapped:
    def __init__(self, config):
        object.__getattribute__(self, "__dict__")["_config"] = config

    def __getattribute__(self, name):
        if name != "config":
            raise AttributeError(f"policy touched env.unwrapped.{name}")
        return object.__getattribute__(self, "__dict__")["_config"]


def timed_config(n=2, slots=4):
    return types.SimpleNamespace(n_robots=n, n_task_slots=slots, dt=0.1, broadcast_period=None,
                                 work_time=5.0, work_model="plain", radio=None)


def test_from_env_reads_only_the_public_surface():
    env = StrictEnv(OrchardConfig(n_task_slots=3), n_agents=3, n_slots=3, n_bases=1)
    pol = AlliancePolicy.from_env(env, seed=0, phi=[30.0, 40.0, 50.0], tie_break="lowest_id")
    assert set(env.accessed) <= ALLOWED and "unwrapped" in env.accessed
    with pytest.raises(AttributeError):
        env.world  # noqa: B018 - the fake really refuses
    assert pol.possible_agents == ["robot_0", "robot_1", "robot_2"]
    c = pol.controllers["robot_2"]
    assert (c.index, c.n_task_slots, c.n_bases, c.dt, c.action_mode) == (2, 3, 1, 0.1, "task")
    assert c.params.phi(0, (0, 1), 0.0) == 50.0 and c.options.tie_break == "lowest_id"
    assert pol.params("robot_0").phi(1, (0, 1), 0.0) == 30.0
    acts = pol.act({"robot_0": make_obs(0.0, [4], n_slots=3, n_bases=1)})
    assert acts == {"robot_0": 0}


def test_each_controller_gets_only_its_own_observation():
    env = StrictEnv(timed_config(3), n_agents=3, n_slots=4, n_bases=0)
    pol = AlliancePolicy.from_env(env, seed=0)
    seen = {}
    for a, c in pol.controllers.items():
        orig = c.act
        c.act = lambda o, a=a, orig=orig: seen.setdefault(a, []).append(o) or orig(o)
    obs = {a: make_obs(0.0, [1, 2]) for a in pol.possible_agents}
    pol.act(obs)
    assert all(seen[a] == [obs[a]] for a in obs)
    assert pol.controllers["robot_0"].slot_type == TYPE_TIMED


def _episode(pol, steps=40, seed=None):
    if seed is not None:
        pol.reset(seed=seed)
    out = []
    for t in times(steps):
        obs = {a: make_obs(t, [1, 2, 3, 4],
                           inbox=[Msg(int(a[-1]) ^ 1, 1)] if t == 2.0 else [])
               for a in pol.possible_agents}
        out.append(pol.act(obs))
    return out


def test_seeded_policies_are_deterministic_and_seeds_matter():
    env = StrictEnv(timed_config(2), n_agents=2, n_slots=4, n_bases=0)
    runs = {s: [_episode(AlliancePolicy.from_env(env, seed=s)) for _ in range(2)]
            for s in range(6)}
    assert all(a == b for a, b in runs.values())
    firsts = {tuple(r[0][9].values()) for r in runs.values()}  # choices at t = 0.9
    assert len(firsts) > 1  # the random tie-break depends on the seed
    pol = AlliancePolicy.from_env(env, seed=3)
    assert _episode(pol) == runs[3][0]
    assert _episode(pol, seed=3) == runs[3][0]  # reset(seed) restarts the streams


def test_predict_is_sb3_style_and_resets_on_episode_start():
    env = StrictEnv(timed_config(2), n_agents=2, n_slots=4, n_bases=0)
    pol = AlliancePolicy.from_env(env, seed=0, delta_fast=100.0)
    assert isinstance(pol, TeamPolicy)
    obs = {a: make_obs(0.0, [7]) for a in pol.possible_agents}
    for t in times(10):
        obs = {a: make_obs(t, [7]) for a in pol.possible_agents}
        actions, state = pol.predict(obs, state="s", deterministic=True)
    assert actions == {"robot_0": 1, "robot_1": 1} and state == "s"
    actions, _ = pol.predict(obs, episode_start=np.array([True, False]))
    assert actions == {"robot_0": 0, "robot_1": 0}  # motivations back to 0
    assert pol.controllers["robot_0"].motivation.motivation((TYPE_TIMED, 7)) == 10.0


def test_velocity_mode_from_env_and_record():
    env = StrictEnv(OrchardConfig(n_task_slots=2, action_mode="velocity", n_robots=2,
                                  v_max=(1.0, 0.5)),
                    n_agents=2, n_slots=2, n_bases=1, velocity=True)
    pol = AlliancePolicy.from_env(env, seed=0, rate_jitter=0.2)
    c1 = pol.controllers["robot_1"]
    assert c1.action_mode == "velocity" and c1.geometry.v_max == 0.5
    a = pol.act({"robot_1": make_obs(0.0, [3], n_slots=2, n_bases=1)})["robot_1"]
    assert set(a) == {"target", "twist"} and a["twist"].shape == (2,)
    rec = pol.record()
    yaml.safe_dump(rec)
    assert rec["options"]["rate_jitter"] == 0.2 and rec["policy"] == "alliance"
    assert rec["broadcast_period_range"] == (0.2, 0.4) and rec["params"]["robot_0"]["rho"] is None
    assert 0.8 <= rec["jitter"]["robot_0"] <= 1.2 and rec["jitter"]["robot_0"] != 1.0


def test_from_env_rejects_bad_arguments_and_mismatched_spaces():
    env = StrictEnv(timed_config(2), n_agents=2, n_slots=4, n_bases=0)
    with pytest.raises(TypeError, match="unknown argument"):
        AlliancePolicy.from_env(env, tehta=5.0)
    with pytest.raises(ValueError, match="2 entries"):
        AlliancePolicy.from_env(env, phi=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="targets"):  # config says 1 base, spaces say none
        AlliancePolicy.from_env(StrictEnv(OrchardConfig(n_task_slots=4), 2, 4, 0))


def test_registry():
    assert "alliance" in list_policies()
    env = StrictEnv(timed_config(2), n_agents=2, n_slots=4, n_bases=0)
    assert isinstance(make_policy("alliance", env, seed=1, theta=50.0), AlliancePolicy)
    register("alliance_fixed_order", lambda e, **kw: AlliancePolicy.from_env(
        e, tie_break="lowest_id", **kw), overwrite=True)
    pol = make_policy("alliance_fixed_order", env, seed=0)
    assert pol.controllers["robot_0"].options.tie_break == "lowest_id"
    with pytest.raises(ValueError, match="already registered"):
        register("alliance", lambda e: None)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("nope", env)


@pytest.mark.slow
def test_orchard_smoke_if_available():
    """End to end on the real env when it is importable: every basket, no invalid action."""
    orchard_v0 = pytest.importorskip("alliance_marl.envs.orchard_v0")
    env = orchard_v0.parallel_env("small")
    obs, _ = env.reset(seed=0)
    pol = make_policy("alliance", env, seed=0)
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
    m = env.unwrapped.metrics()
    assert m["F_ratio"] == 100.0 and m["invalid_actions"] == 0
    counts = pol.event_counts()
    assert set(counts) == set(env.possible_agents)
    total = {k: sum(c[k] for c in counts.values()) for k in counts["robot_0"]}
    ended = sum(v for k, v in total.items() if k not in ("activations", "resets"))
    # every collection (and every unload) ends its robot's set as finished; every
    # deactivation had an activation
    assert total["finished"] >= m["tasks_completed"] > 0 and ended <= total["activations"]
    pol.reset(seed=0)
    assert all(v == 0 for c in pol.event_counts().values() for v in c.values())
