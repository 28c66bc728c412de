"""PettingZoo API conformance of orchard_v0 on every preset and both action modes."""

from __future__ import annotations

import pickle

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from alliance_marl.envs import ORCHARD_PRESETS, orchard_v0
from tests.conftest import masked_random_actions


@pytest.mark.parametrize("preset", sorted(ORCHARD_PRESETS))
def test_parallel_api_every_preset(preset):
    parallel_api_test(orchard_v0.parallel_env(preset), num_cycles=300)


@pytest.mark.parametrize("mode", ["task", "velocity"])
def test_parallel_api_action_modes(mode):
    parallel_api_test(orchard_v0.parallel_env("small", action_mode=mode), num_cycles=400)


@pytest.mark.parametrize("mode", ["task", "velocity"])
def test_aec_api_and_seed(mode):
    api_test(orchard_v0.env("small", action_mode=mode, max_time=30.0), num_cycles=200)
    seed_test(lambda: orchard_v0.env("small", action_mode=mode, max_time=30.0), num_cycles=50)


def test_registered_ids_make_envs():
    for name in ORCHARD_PRESETS:
        e = pettingzoo.make("parallel", f"alliance_marl/orchard-{name}-v0")
        assert isinstance(e, orchard_v0.OrchardEnv)
        assert e.config == ORCHARD_PRESETS[name]
        a = pettingzoo.make("aec", f"alliance_marl/orchard-{name}-v0")
        assert a.unwrapped.config == ORCHARD_PRESETS[name]


def _rollout(env, seed, steps):
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        acts = masked_random_actions(env, obs, rng)
        obs, rew, term, trunc, _ = env.step(acts)
        trace.append((
            {a: {k: v.copy() for k, v in o.items()} for a, o in obs.items()},
            dict(rew), dict(term), dict(trunc)))
    return trace, env.unwrapped.metrics()


def _assert_same(t1, t2):
    assert len(t1) == len(t2)
    for (o1, r1, te1, tr1), (o2, r2, te2, tr2) in zip(t1, t2, strict=True):
        assert r1 == r2 and te1 == te2 and tr1 == tr2
        for a in o1:
            for k in o1[a]:
                np.testing.assert_array_equal(o1[a][k], o2[a][k], err_msg=f"{a}.{k}")


@pytest.mark.parametrize("overrides", [
    {},
    {"action_mode": "velocity"},
    {"loss_prob": 0.3, "gps_noise": 0.1, "jitter": 0.3},
    {"faults": [{"kind": "fail", "robot": 0, "at": 20.0}], "loss_model": "gilbert_elliott"},
])
def test_multi_step_determinism(overrides):
    """parallel_seed_test only compares one step; compare whole rollouts."""
    t1, m1 = _rollout(orchard_v0.parallel_env("small", **overrides), 7, 1500)
    t2, m2 = _rollout(orchard_v0.parallel_env("small", **overrides), 7, 1500)
    _assert_same(t1, t2)
    assert m1 == pytest.approx(m2, nan_ok=True)
    t3, _ = _rollout(orchard_v0.parallel_env("small", **overrides), 8, 1500)
    differs = (not np.array_equal(a[0][ag]["self"], b[0][ag]["self"])
               for a, b in zip(t1, t3, strict=False) for ag in a[0])
    assert any(differs), "another seed, another rollout"


def test_spaces_are_cached_and_obs_in_space():
    env = orchard_v0.parallel_env("small")
    a = env.possible_agents[0]
    assert env.observation_space(a) is env.observation_space(a)
    assert env.action_space(a) is env.action_space(env.possible_agents[1])
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        for ag in env.agents:
            assert env.observation_space(ag).contains(obs[ag]), ag
        obs, *_ = env.step(masked_random_actions(env, obs, rng))


def test_render_rgb_array():
    env = orchard_v0.parallel_env("small", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    f0 = env.render()
    w, h = env.config.field_size
    mw, mh = int(np.ceil(w * 12)), int(np.ceil(h * 12))
    assert f0.dtype == np.uint8 and f0.ndim == 3 and f0.shape[2] == 3
    rd = env.unwrapped._renderer
    assert (rd.w, rd.h) == (mw, mh) and f0.shape == (rd.frame_h, rd.frame_w, 3)
    assert f0.shape[1] > mw  # the panel is on the map's right
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, *_ = env.step(masked_random_actions(env, obs, rng))
    f1 = env.render()
    assert not np.array_equal(f0[:mh, :mw], f1[:mh, :mw]), "robots moved, the map changes"
    assert not np.array_equal(f0[:, mw:], f1[:, mw:]), "the clock in the panel moved"
    assert orchard_v0.parallel_env("small").render() is None


def test_render_panel_text_says_what_each_robot_does():
    from alliance_marl.envs import font5x7
    from alliance_marl.envs.render import Renderer

    env = orchard_v0.parallel_env("small", render_mode="rgb_array",
                                  faults=({"kind": "fail", "robot": 1, "at": 1.0},))
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step({a: 0 for a in env.agents})
    wd = env.unwrapped.world
    assert Renderer.robot_doing(wd, 1) == "failed" and Renderer.robot_doing(wd, 0) == "idle"
    # the text drawn is the glyphs' pixels: one line of known text in a blank image
    img = np.zeros((12, 40, 3), dtype=np.uint8)
    font5x7.draw_text(img, 0, 0, "t=1", (255, 255, 255))
    drawn = img[..., 0] > 0
    assert drawn.sum() == sum(font5x7.glyph(c).sum() for c in "t=1")
    assert np.array_equal(drawn[:9, :5], font5x7.glyph("t"))
    assert font5x7.text_width("t=1") == 17


def test_pickle_round_trip_continues_identically():
    env = orchard_v0.parallel_env("small", loss_prob=0.2)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, *_ = env.step(masked_random_actions(env, obs, rng))
    clone = pickle.loads(pickle.dumps(env))
    acts = masked_random_actions(env, obs, rng)
    for _ in range(200):
        if not env.agents:
            break
        o1, r1, *_ = env.step(acts)
        o2, r2, *_ = clone.step(acts)
        assert r1 == r2
        np.testing.assert_array_equal(o1["robot_0"]["self"], o2["robot_0"]["self"])
        acts = masked_random_actions(env, o1, rng)


def test_state_is_fixed_size_and_global():
    env = orchard_v0.parallel_env("small")
    env.reset(seed=0)
    s = env.state()
    assert s.dtype == np.float32 and env.state_space.shape == s.shape
    assert env.state_space.contains(s)


def test_aec_wrapper_is_the_same_env():
    aec = parallel_to_aec(orchard_v0.parallel_env("small"))
    aec.reset(seed=0)
    assert aec.unwrapped.metadata["name"] == "orchard_v0"


def _first_masked_action(obs):
    """(agent, action) of some action outside its mask, or None."""
    for a, o in obs.items():
        off = np.flatnonzero(o["action_mask"] == 0)
        if len(off):
            return a, int(off[0])
    return None


@pytest.mark.parametrize("env_mod,preset", [("orchard_v0", "small"),
                                            ("timed_tasks_v0", "thesis-1")])
def test_masked_actions_are_flagged_warned_once_or_raised(env_mod, preset):
    import warnings

    from alliance_marl.envs import spaces as sp
    from alliance_marl.envs import timed_tasks_v0

    mod = {"orchard_v0": orchard_v0, "timed_tasks_v0": timed_tasks_v0}[env_mod]

    def play(mode, steps=60):
        env = mod.parallel_env(preset, invalid_action=mode)
        obs, _ = env.reset(seed=0)
        flagged = 0
        for _ in range(steps):
            bad = _first_masked_action(obs)
            acts = {a: 0 for a in env.agents}
            if bad:
                acts[bad[0]] = bad[1]
            obs, _, _, _, infos = env.step(acts)
            flagged += sum(bool(i.get("invalid_action")) for i in infos.values())
            if bad:
                assert infos[bad[0]]["invalid_action"] is True
                assert all("invalid_action" not in i for a, i in infos.items() if a != bad[0])
        return env, flagged

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, flagged = play("ignore")
    assert flagged > 10
    with pytest.warns(sp.InvalidActionWarning) as rec:
        env, _ = play("warn")
    assert len(rec) == 1 and "outside its action_mask" in str(rec[0].message)
    obs, _ = env.reset(seed=1)  # a new episode warns again
    bad = _first_masked_action(obs)
    with pytest.warns(sp.InvalidActionWarning):
        env.step({bad[0]: bad[1]})
    env = mod.parallel_env(preset, invalid_action="raise")
    obs, _ = env.reset(seed=0)
    bad = _first_masked_action(obs)
    t0 = env.unwrapped.metrics()["sim_time"]
    with pytest.raises(sp.InvalidActionError, match=rf"{bad[0]}: action {bad[1]} is outside"):
        env.step({bad[0]: bad[1]})
    assert env.unwrapped.metrics()["sim_time"] == t0  # the world did not move
    with pytest.raises(Exception, match="invalid_action"):
        mod.parallel_env(preset, invalid_action="loud")
