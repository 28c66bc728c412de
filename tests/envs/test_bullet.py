"""The pybullet backend (``physics="bullet"``): API, determinism, pickling, sensors,
parity with the kinematic backend, collisions and a scripted mission.

Parity tolerances (bullet pose vs kinematic pose, default robot, 240 Hz physics):

- straight line at v_max for 5 s: position within 0.15 m (the motors accelerate at
  ``bullet_motor_accel`` = 4 m/s², a lag of about v_max²/(2a) = 0.125 m, while the
  kinematic robot starts at full speed), heading within 0.02 rad, lateral drift
  within 0.02 m;
- turn in place at w_max for 2 s: heading within 0.20 rad (the same torque limit
  gives a yaw acceleration of about 10 rad/s², a lag of about 0.15 rad), drift
  within 0.05 m;
- go-to-goal (task mode, built-in navigator, 9 m along an alley): both complete
  the task, completion times within 2.0 s (measured 16.2 s vs 16.3 s), paths within
  0.4 m of each other at every step (measured 0.14 m);
- proximity rays on the same poses (trees, walls, robots; no pickers, whose bodies
  are boxes in bullet and discs in the kinematic model): within 1e-3 m for rays
  that meet a body squarely; a ray that grazes a cylinder can differ by more (the
  entry point is ill-conditioned there): over random poses the median difference
  is below 1e-3 m and more than 97 % of readings agree within 0.01 m;
- a robot driven into a tree stops within 0.02 m of the contact distance (Bullet's
  contact slop) and counts exactly one collision.
"""

from __future__ import annotations

import math
import pickle
import sys

import numpy as np
import pytest

pytest.importorskip("pybullet")

from pettingzoo.test import api_test, parallel_api_test, seed_test  # noqa: E402

from alliance_marl.bench_bullet import greedy_policy  # noqa: E402
from alliance_marl.envs import obs_layout as L  # noqa: E402
from alliance_marl.envs import orchard_v0  # noqa: E402
from tests.conftest import masked_random_actions, rollout  # noqa: E402

# 'small' layout: trees at x = 6, 9, ..., 21 on rows y = 6, 10, 14; alley centres at
# y = 4, 8, 12, 16; one base at (1.5, 10). Field 27 x 20.
TASK = ((0.0, 12.0, 8.0, 10),)


def make(physics="bullet", **kw):
    base = dict(max_time=300.0, broadcast_period=0.3)
    base.update(kw)
    return orchard_v0.parallel_env("small", physics=physics, **base)


def poses(hist, agent="robot_0"):
    return np.array([h[agent]["self"][[L.S_X, L.S_Y, L.S_HEADING]] for h in hist],
                    dtype=np.float64)


def twist(v, w):
    return {"target": 0, "twist": np.array([v, w], dtype=np.float32)}


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# --------------------------------------------------------------------------- API


def test_parallel_api():
    env = make(max_time=60.0)
    parallel_api_test(env, num_cycles=150)
    env.close()


def test_aec_api_and_seed():
    api_test(orchard_v0.env("small", physics="bullet", max_time=20.0), num_cycles=60)
    seed_test(lambda: orchard_v0.env("small", physics="bullet", max_time=20.0),
              num_cycles=30)


def test_backend_is_bullet_and_closes():
    env = make()
    env.reset(seed=0)
    be = env.unwrapped.world.backend
    assert be.name == "bullet"
    import pybullet as p

    cid = be.cid
    assert p.isConnected(physicsClientId=cid)
    env.close()
    assert not p.isConnected(physicsClientId=cid)
    env.reset(seed=0)  # a closed env can be reset again (reconnects)
    env.close()


def test_missing_pybullet_names_the_extra(monkeypatch):
    from alliance_marl.envs.backends import bullet

    monkeypatch.setitem(sys.modules, "pybullet", None)
    with pytest.raises(ImportError, match=r"pip install 'alliance_marl\[bullet\]'"):
        make()
    with pytest.raises(ImportError, match="alliance_marl"):
        bullet._import_pybullet()


# --------------------------------------------------------------------------- determinism


def _trace(env, seed, steps):
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        if not env.agents:
            break
        obs, rew, *_ = env.step(masked_random_actions(env, obs, rng))
        out.append((obs["robot_0"]["self"].copy(), obs["robot_1"]["proximity"].copy(),
                    rew["robot_0"]))
    return out, env.unwrapped.metrics()


@pytest.mark.parametrize("mode", ["task", "velocity"])
def test_same_seed_same_trajectory(mode):
    e1, e2 = make(action_mode=mode), make(action_mode=mode)
    t1, m1 = _trace(e1, 5, 400)
    t2, m2 = _trace(e2, 5, 400)
    assert len(t1) == len(t2)
    for (s1, p1, r1), (s2, p2, r2) in zip(t1, t2, strict=True):
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(p1, p2)
        assert r1 == r2
    assert m1 == pytest.approx(m2, nan_ok=True)
    # reset rebuilds the simulation: a used env replays the same episode
    t3, _ = _trace(e1, 5, 400)
    for (s1, _, _), (s3, _, _) in zip(t1, t3, strict=True):
        np.testing.assert_array_equal(s1, s3)
    e1.close()
    e2.close()


def test_pickle_round_trip_continues_identically():
    env = make(loss_prob=0.2, action_mode="velocity")
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, *_ = env.step(masked_random_actions(env, obs, rng))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.world.backend.cid != env.world.backend.cid
    acts = masked_random_actions(env, obs, rng)
    for _ in range(150):
        if not env.agents:
            break
        o1, r1, *_ = env.step(acts)
        o2, r2, *_ = clone.step(acts)
        assert r1 == r2
        for a in o1:
            np.testing.assert_array_equal(o1[a]["self"], o2[a]["self"])
            np.testing.assert_array_equal(o1[a]["proximity"], o2[a]["proximity"])
        acts = masked_random_actions(env, o1, rng)
    env.close()
    clone.close()


# --------------------------------------------------------------------------- sensors


def test_proximity_shape_and_range():
    env = make()
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    cfg = env.config
    for _ in range(100):
        for a in env.agents:
            pr = obs[a]["proximity"]
            assert pr.shape == (cfg.n_rays,) and pr.dtype == np.float32
            assert (pr >= 0).all() and (pr <= cfg.ray_range).all()
        obs, *_ = env.step(masked_random_actions(env, obs, rng))
    env.close()


def test_proximity_matches_kinematic_geometry():
    """Same poses, same readings: trees are cylinders, robots discs, walls at the
    field edge, in both backends. Rays that graze a body are ill-conditioned (the
    entry point moves fast with a tiny change of radius), so random poses are
    compared statistically."""
    from alliance_marl.envs.backends.bullet import BulletBackend
    from alliance_marl.envs.backends.kinematic import KinematicBackend
    from alliance_marl.envs.config import with_overrides
    from alliance_marl.envs.core.layout import Layout
    from alliance_marl.envs.presets import orchard_preset

    cfg = with_overrides(orchard_preset("small"), n_robots=3, schedule=TASK)
    lay = Layout.from_config(cfg)
    pose = np.array([[4.5, 6.0, 0.0],  # facing a tree 1.5 m ahead
                     [3.0, 8.0, math.pi],  # facing the left wall
                     [5.0, 8.0, math.pi]])  # facing robot 1, 2 m away
    present = np.ones(3, dtype=bool)
    kin, bul = KinematicBackend(cfg, lay), BulletBackend(cfg, lay)
    kin.reset(pose, np.zeros((0, 2)))
    bul.reset(pose, np.zeros((0, 2)))
    got = bul.proximity(present)
    np.testing.assert_allclose(got, kin.proximity(present), atol=1e-3)
    mid = got[:, cfg.n_rays // 2]
    r = cfg.robot_radius
    np.testing.assert_allclose(mid, [1.5 - cfg.tree_radius - r, 3.0 - r, 2.0 - 2 * r],
                               atol=1e-3)
    assert abs(mid[2] - (2.0 - 2 * r)) < 1e-9  # robots are read as exact discs
    # an absent robot is not seen (robot 2 now sees nothing within range)
    present[1] = False
    assert bul.proximity(present)[2, cfg.n_rays // 2] == cfg.ray_range
    rng = np.random.default_rng(0)
    err = []
    while len(err) < 40:
        pose = np.column_stack([rng.uniform(1, 26, 3), rng.choice([4.0, 8.0, 12.0], 3)
                                + rng.uniform(-0.8, 0.8, 3), rng.uniform(-3, 3, 3)])
        gap = np.hypot(*(pose[:, None, :2] - pose[None, :, :2]).transpose(2, 0, 1))
        if (gap + 9 * np.eye(3)).min() < 2 * r + 0.05:
            continue
        kin.reset(pose, np.zeros((0, 2)))
        bul.reset(pose, np.zeros((0, 2)))
        err.append(np.abs(bul.proximity(np.ones(3, bool)) - kin.proximity(np.ones(3, bool))))
    err = np.concatenate(err).ravel()
    assert np.median(err) < 1e-3 and np.mean(err < 0.01) > 0.97
    bul.close()


# --------------------------------------------------------------------------- parity


def _pair(policy, steps, **kw):
    hk = rollout(make("kinematic", **kw), policy, steps)
    eb = make(**kw)
    hb = rollout(eb, policy, steps)
    return poses(hk), poses(hb), eb


def test_parity_straight_line():
    kw = dict(n_robots=1, action_mode="velocity", schedule=TASK,
              start_poses=((3.0, 8.0, 0.0),))
    pk, pb, _ = _pair(lambda o: {"robot_0": twist(1.0, 0.0)}, 50, **kw)
    assert pk[-1, 0] == pytest.approx(8.0)
    assert np.abs(pb[:, 0] - pk[:, 0]).max() < 0.15
    assert np.abs(pb[:, 1] - pk[:, 1]).max() < 0.02
    assert np.abs(wrap(pb[:, 2] - pk[:, 2])).max() < 0.02


def test_parity_turn_in_place():
    kw = dict(n_robots=1, action_mode="velocity", schedule=TASK,
              start_poses=((3.0, 8.0, 0.0),))
    pk, pb, eb = _pair(lambda o: {"robot_0": twist(0.0, 1.0)}, 20, **kw)
    assert pk[-1, 2] == pytest.approx(1.5 * 2.0, abs=1e-5)
    assert np.abs(wrap(pb[:, 2] - pk[:, 2])).max() < 0.20
    assert np.hypot(*(pb[:, :2] - pk[:, :2]).T).max() < 0.05
    assert eb.unwrapped.metrics()["distance_total"] < 0.1


def test_parity_go_to_goal():
    def claim(o):
        t = o["robot_0"]["tasks"]
        k = np.flatnonzero((t[:, L.T_VALID] > 0) & (t[:, L.T_ID] == 0))
        return {"robot_0": L.slot_action(int(k[0])) if len(k) else 0}

    kw = dict(n_robots=1, schedule=TASK, start_poses=((3.0, 7.5, 0.0),))
    ek, eb = make("kinematic", **kw), make(**kw)
    hk, hb = rollout(ek, claim, 400), rollout(eb, claim, 400)
    mk, mb = ek.unwrapped.metrics(), eb.unwrapped.metrics()
    assert mk["tasks_completed"] == 1 and mb["tasks_completed"] == 1
    assert abs(mk["T_mission"] - mb["T_mission"]) < 2.0
    pk, pb = poses(hk), poses(hb)
    n = min(len(pk), len(pb))
    assert np.hypot(*(pk[:n, :2] - pb[:n, :2]).T).max() < 0.4
    assert mb["collisions"] == 0


# --------------------------------------------------------------------------- collisions


def test_robot_driven_into_a_tree_stops_and_counts_once():
    env = make(n_robots=1, action_mode="velocity", schedule=TASK,
               start_poses=((4.0, 6.0, 0.0),))
    hist = rollout(env, lambda o: {"robot_0": twist(1.0, 0.0)}, 60)
    x = poses(hist)[:, 0]
    lim = 6.0 - (env.config.tree_radius + env.config.robot_radius)
    assert x.max() <= lim + 0.02, "the robot must not drive into the tree"
    assert x[-1] > lim - 0.05, "the robot should reach the tree and stay there"
    m = env.unwrapped.metrics()
    assert m["collisions_tree"] == 1, "one sustained contact is one collision event"
    assert m["collisions_robot"] == 0 and m["collisions_picker"] == 0
    assert hist[-1]["robot_0"]["proximity"][env.config.n_rays // 2] < 0.02
    env.close()


def test_robots_head_on_do_not_interpenetrate():
    env = make(n_robots=2, action_mode="velocity", schedule=TASK,
               start_poses=((2.0, 17.0, 0.0), (8.0, 17.0, math.pi)))
    hist = rollout(env, lambda o: {"robot_0": twist(1.0, 0.0), "robot_1": twist(1.0, 0.0)},
                   60)
    a, b = poses(hist, "robot_0"), poses(hist, "robot_1")
    d = np.hypot(*(a[:, :2] - b[:, :2]).T)
    assert d.min() >= 2 * env.config.robot_radius - 0.02
    assert env.unwrapped.metrics()["collisions_robot"] >= 1
    mid = env.config.n_rays // 2
    assert hist[-1]["robot_0"]["proximity"][mid] < 0.02, "pressed robots see each other"
    assert hist[-1]["robot_1"]["proximity"][mid] < 0.02
    env.close()


def test_absent_robot_does_not_obstruct():
    """A robot that joins later is parked outside the field until it appears."""
    env = make(n_robots=2, action_mode="velocity", schedule=TASK,
               start_poses=((4.0, 8.0, 0.0), (6.0, 8.0, 0.0)),
               faults=[{"kind": "join", "robot": 1, "at": 100.0}])
    hist = rollout(env, lambda o: {"robot_0": twist(1.0, 0.0), "robot_1": twist(0.0, 0.0)},
                   40)
    assert poses(hist)[-1, 0] > 7.0, "robot_0 drives through where robot_1 would stand"
    assert env.unwrapped.metrics()["collisions"] == 0
    env.close()


# --------------------------------------------------------------------------- misc


def test_render_rgb_top_and_chase():
    env = make(n_robots=2)
    env.reset(seed=0)
    be = env.unwrapped.world.backend
    top = be.render_rgb(160, 120, view="top")
    chase = be.render_rgb(96, 64, view="chase", robot=1)
    assert top.shape == (120, 160, 3) and top.dtype == np.uint8
    assert chase.shape == (64, 96, 3) and chase.dtype == np.uint8
    assert top.reshape(-1, 3).std(axis=0).max() > 10, "the field should show bodies"
    with pytest.raises(ValueError, match="view"):
        be.render_rgb(32, 32, view="side")
    with pytest.raises(ValueError, match="robot"):
        be.render_rgb(32, 32, view="chase", robot=5)
    env.close()


def test_bullet_params_are_validated():
    from types import SimpleNamespace

    from alliance_marl.envs.backends.bullet import bullet_params
    from alliance_marl.envs.config import ConfigError

    assert bullet_params(SimpleNamespace(dt=0.1))["physics_rate"] == 240.0
    with pytest.raises(ConfigError, match="physics_rate"):
        bullet_params(SimpleNamespace(dt=0.1, physics_rate=5.0))
    with pytest.raises(ConfigError, match="bullet_mass"):
        bullet_params(SimpleNamespace(dt=0.1, bullet_mass=-1.0))
    with pytest.raises(ConfigError, match="bullet_wheel_friction"):
        bullet_params(SimpleNamespace(dt=0.1, bullet_wheel_friction=math.nan))


# --------------------------------------------------------------------------- mission


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_mission_completes_on_bullet(seed):
    env = orchard_v0.parallel_env("small", physics="bullet")
    policy = greedy_policy(env)
    obs, _ = env.reset(seed=seed)
    terminated = False
    while env.agents:
        obs, _, term, _, _ = env.step(policy(obs))
        terminated = all(term.values())
    m = env.unwrapped.metrics()
    assert terminated, f"mission not finished by max_time: {m}"
    assert m["F_ratio"] == 100.0
    assert m["apples_delivered"] == m["apples_published"] and m["apples_on_board"] == 0
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["task", "velocity"])
def test_alliance_completes_small_on_bullet(mode):
    """ALLIANCE completes the small preset on bullet over 5 seeds, in both action modes."""
    from alliance_marl.eval.runner import run_episode

    for seed in range(5):
        row = run_episode("alliance", "orchard_v0", "small", seed=seed,
                          overrides={"physics": "bullet", "action_mode": mode})
        assert row["F_ratio"] == 100.0, (mode, seed, row)
        assert row["tasks_completed_twice"] == 0
