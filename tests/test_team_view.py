"""The centralised single-agent Gymnasium view (alliance_marl.envs.team_view)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from pettingzoo import ParallelEnv

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import orchard_v0
from alliance_marl.envs.team_view import GYM_ID, CentralisedTeamEnv


def _masked_sample(env, info, rng):
    """One random allowed target per robot, from info['action_mask']."""
    return np.array([rng.choice(np.flatnonzero(m)) for m in info["action_mask"]],
                    dtype=np.int64)


def _run(env, seed, steps, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    obs, info = env.reset(seed=seed)
    hist = [(obs, 0.0, False, False, info)]
    for _ in range(steps):
        out = env.step(_masked_sample(env, hist[-1][-1], rng))
        hist.append(out)
        if out[2] or out[3]:
            break
    return hist


@pytest.mark.parametrize("kw", [
    {"preset": "small"},
    {"preset": "small", "observation": "state"},
    {"env_id": "timed_tasks_v0", "preset": "thesis-1"},
])
def test_check_env_passes_without_warnings(kw):
    env = CentralisedTeamEnv(**kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's checker warns on soft problems
        check_env(env, skip_render_check=True)


def test_gymnasium_id_makes_the_team_view():
    env = gym.make(GYM_ID, preset="small", max_time=30.0)
    assert isinstance(env.unwrapped, CentralisedTeamEnv)
    assert env.unwrapped.env.config.max_time == 30.0
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    env.close()


def test_spaces_and_layout_match_the_robots_observations():
    env = CentralisedTeamEnv("small", n_robots=3)
    raw = orchard_v0.parallel_env("small", n_robots=3)
    obs, info = env.reset(seed=5)
    robs, _ = raw.reset(seed=5)
    n = raw.action_space("robot_0").n
    assert env.action_space == spaces.MultiDiscrete([n] * 3)
    assert info["action_mask"].shape == (3, n) and info["action_mask"].dtype == np.int8
    assert env.action_masks().shape == (3 * n,) and env.action_masks().dtype == bool
    assert obs.shape == env.observation_space.shape and obs.dtype == np.float32
    for i, a in enumerate(raw.possible_agents):
        for key, val in robs[a].items():
            np.testing.assert_array_equal(obs[env.layout[f"{a}/{key}"]],
                                          np.asarray(val, np.float32).ravel())
        np.testing.assert_array_equal(info["action_mask"][i], robs[a]["action_mask"])
    np.testing.assert_array_equal(obs[env.layout["present"]], [1, 1, 1])
    np.testing.assert_array_equal(env.action_masks(), info["action_mask"].astype(bool).ravel())


def test_same_seed_same_episode_other_seed_other_episode():
    a = _run(CentralisedTeamEnv("small", max_time=120.0), seed=11, steps=1300)
    b = _run(CentralisedTeamEnv("small", max_time=120.0), seed=11, steps=1300)
    c = _run(CentralisedTeamEnv("small", max_time=120.0), seed=12, steps=1300)
    assert len(a) == len(b)
    for (oa, ra, ta, tra, ia), (ob, rb, tb, trb, ib) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert (ra, ta, tra) == (rb, tb, trb)
        np.testing.assert_array_equal(ia["action_mask"], ib["action_mask"])
    assert any(not np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=False))
    assert len(a) == 1201 and a[-1][3]  # truncated at max_time
    np.testing.assert_equal(a[-1][-1]["metrics"], b[-1][-1]["metrics"])
    assert a[-1][-1]["metrics"]["tasks_published"] > 0


def test_team_reward_and_episode_end_follow_the_env():
    env = CentralisedTeamEnv("small", max_time=150.0)
    raw = orchard_v0.parallel_env("small", max_time=150.0)
    rng = np.random.default_rng(2)
    obs, info = env.reset(seed=4)
    robs, _ = raw.reset(seed=4)
    total = raw_total = 0.0
    while True:
        act = _masked_sample(env, info, rng)
        obs, r, term, trunc, info = env.step(act)
        robs, rr, rterm, rtrunc, _ = raw.step({a: int(x) for a, x in zip(raw.agents, act,
                                                                         strict=True)})
        assert r == rr["robot_0"] == rr["robot_1"]  # team-shared reward: not summed
        total += r
        raw_total += rr["robot_0"]
        assert term == all(rterm.values()) and trunc == all(rtrunc.values())
        if term or trunc:
            break
    assert not raw.agents and total == raw_total and total != 0.0
    assert info["metrics"] == raw.unwrapped.metrics()
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(act)
    summed = CentralisedTeamEnv("small", max_time=150.0, team_reward="sum")
    assert sum(h[1] for h in _run(summed, 4, 2000, rng_seed=2)) == pytest.approx(2 * total)


def test_failing_and_joining_robots_keep_the_shapes():
    env = CentralisedTeamEnv("small", n_robots=3, max_time=60.0,
                             faults=[{"kind": "fail", "robot": 1, "at": 2.0},
                                     {"kind": "join", "robot": 2, "at": 4.0}])
    hist = _run(env, seed=0, steps=100)
    shapes = {(h[0].shape, h[-1]["action_mask"].shape, env.action_masks().shape) for h in hist}
    assert len(shapes) == 1
    status = [[int(h[0][env.layout[f"robot_{i}/self"]][L.S_STATUS]) for i in range(3)]
              for h in hist]
    assert status[0] == [L.STATUS_ACTIVE, L.STATUS_ACTIVE, L.STATUS_NOT_DEPLOYED]
    assert status[-1] == [L.STATUS_ACTIVE, L.STATUS_FAILED, L.STATUS_ACTIVE]
    # a failed (or not yet deployed) robot may only idle; the orchard keeps it in agents
    for h, st in zip(hist, status, strict=True):
        for i in range(3):
            if st[i] != L.STATUS_ACTIVE:
                np.testing.assert_array_equal(h[-1]["action_mask"][i],
                                              [1] + [0] * (env.n_targets - 1))
        assert h[-1]["present"].all()


class _Leaving(ParallelEnv):
    """Three agents; agent_2 terminates at step 2 and leaves; truncated at step 5."""

    metadata = {"name": "leaving_v0"}

    def __init__(self):
        self.possible_agents = ["agent_0", "agent_1", "agent_2"]
        self.agents = []
        self._o = spaces.Dict({"x": spaces.Box(-10, 10, (2,), np.float32),
                               "action_mask": spaces.Box(0, 1, (3,), np.int8)})
        self.received = []

    def observation_space(self, agent):
        return self._o

    def action_space(self, agent):
        return spaces.Discrete(3)

    def _obs(self):
        return {a: {"x": np.full(2, self.t + i + 1, np.float32),
                    "action_mask": np.array([1, 1, 0], np.int8)}
                for i, a in enumerate(self.possible_agents) if a in self.agents}

    def reset(self, seed=None, options=None):
        self.t, self.agents = 0, list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        assert set(actions) == set(self.agents), "actions only for the agents present"
        self.received.append(dict(actions))
        self.t += 1
        obs = self._obs()
        term = {a: a == "agent_2" and self.t == 2 for a in self.agents}
        trunc = dict.fromkeys(self.agents, self.t >= 5)
        rew = dict.fromkeys(self.agents, 1.0)
        if self.t == 2:
            self.agents.remove("agent_2")
        if self.t >= 5:
            self.agents = []
        return obs, rew, term, trunc, {a: {} for a in obs}


def test_agents_leaving_mid_episode_are_padded():
    env = CentralisedTeamEnv(env=_Leaving())
    obs0, _ = env.reset(seed=0)
    hist = [env.step(np.array([1, 1, 1])) for _ in range(5)]
    assert {h[0].shape for h in hist} == {obs0.shape}
    x2 = env.layout["agent_2/x"]
    assert obs0[x2].tolist() == [3, 3] and hist[0][0][x2].tolist() == [4, 4]
    for obs, _r, _te, _tr, info in hist[1:]:  # agent_2 left at step 2
        assert obs[x2].tolist() == [0, 0] and obs[env.layout["present"]].tolist() == [1, 1, 0]
        assert info["action_mask"][2].tolist() == [1, 0, 0]
    assert [h[1] for h in hist] == [3.0, 3.0, 2.0, 2.0, 2.0]  # summed: no shared config
    assert not any(h[2] for h in hist) and [h[3] for h in hist] == [False] * 4 + [True]
    assert env.env.received[2] == {"agent_0": 1, "agent_1": 1}  # the absent one's ignored
    assert hist[-1][0][env.layout["agent_0/x"]].tolist() == [6, 6]  # last obs kept


@pytest.mark.parametrize("kw, match", [
    ({"observation": "pixels"}, "observation = 'pixels'"),
    ({"team_reward": "max"}, "team_reward = 'max'"),
    ({"env_id": "orchard_v9"}, "env_id = 'orchard_v9'"),
    ({"preset": "smal"}, "'smal'.*did you mean 'small'"),
    ({"preset": "small", "n_robtos": 2}, "n_robtos"),
    ({"preset": "small", "action_mode": "velocity"}, "action_mode = 'velocity'"),
    ({"render_mode": "human"}, "render_mode = 'human'"),
    ({"preset": 3}, "preset = 3"),
    ({"env": object()}, "env = <object"),
    ({"env": _Leaving(), "preset": "small"}, r"env is given, so \['preset'\]"),
    ({"env": _Leaving(), "observation": "state"}, "needs an env with state()"),
])
def test_bad_arguments_name_the_field(kw, match):
    with pytest.raises((ValueError, TypeError, KeyError), match=match):
        CentralisedTeamEnv(**kw)


def test_bad_action_and_step_before_reset_say_so():
    env = CentralisedTeamEnv("small")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(2, np.int64))
    env.reset(seed=0)
    for bad in (np.zeros(3, np.int64), np.array([0, env.n_targets]), np.array([0.0, 1.0]),
                np.array([-1, 0])):
        with pytest.raises(ValueError, match="action = "):
            env.step(bad)
