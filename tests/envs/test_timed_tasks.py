"""timed_tasks_v0: API conformance, work models, radio/beacons, faults, config.

Time grid: dt = 0.1 s; after ``reset`` the sim time is 0 and env step ``k`` ends at
``t = k * dt``. A task scheduled at 0 s is announced at reset and heard on step 1, so a
scripted robot can first target it on step 2.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, seed_test

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import timed_tasks_v0 as T
from alliance_marl.envs.config import ConfigError, from_dict, from_yaml, to_yaml, with_overrides
from alliance_marl.envs.core.timed import publish_times
from alliance_marl.envs.timed_config import TIMED_PRESETS, TimedTasksConfig

DT = 0.1


def one_task_env(**kw):
    """One robot, one task published at 0 s (heard on step 1)."""
    base = dict(n_robots=1, n_tasks=1, schedule="list", publish_times=(0.0,))
    base.update(kw)
    return T.parallel_env(**base)


def target_until_done(env):
    """robot_0 targets slot 1 on every step until the episode ends; yields ``(k, obs,
    rewards, done)`` per step, ``k`` counting the steps since reset (the caller has
    taken step 1)."""
    k = 1
    while env.agents:
        obs, rew, term, *_ = env.step({"robot_0": 1})
        k += 1
        yield k, obs, rew, term["robot_0"]


def masked_random(obs, rng):
    out = {}
    for a, o in obs.items():
        c = np.flatnonzero(o["action_mask"])
        out[a] = int(c[rng.integers(len(c))])
    return out


# --------------------------------------------------------------------------- API


@pytest.mark.parametrize("preset", sorted(TIMED_PRESETS))
@pytest.mark.parametrize("model", ["plain", "thesis"])
def test_parallel_api_every_preset(preset, model):
    parallel_api_test(T.parallel_env(preset, work_model=model), num_cycles=60)


def test_aec_api_and_seed():
    api_test(T.raw_env("thesis-1", work_model="thesis", loss_prob=0.2), num_cycles=60)
    seed_test(lambda: T.raw_env("thesis-3-fail", loss_prob=0.2, jitter=0.15), num_cycles=60)


def test_registered_presets_make():
    from pettingzoo.env_registry.registration import make

    T.register_presets()
    par = make("parallel", "alliance_marl/timed-thesis-2-v0", n_tasks=12)
    assert isinstance(par, T.TimedTasksEnv) and par.config.n_tasks == 12
    aec = make("aec", "alliance_marl/timed-thesis-3-join-v0")
    assert aec.metadata["name"] == "timed_tasks_v0"


def test_observation_keys_and_spaces():
    env = T.parallel_env("thesis-1")
    obs, _ = env.reset(seed=0)
    o = obs["robot_0"]
    assert set(o) == {"self", "tasks", "inbox", "time", "action_mask"}
    assert env.action_space("robot_0").n == 1 + 20
    assert o["tasks"].shape == (20, L.N_TASK)
    obs, *_ = env.step({a: 0 for a in env.agents})
    o = obs["robot_0"]
    assert env.observation_space("robot_0").contains(o)
    valid = o["tasks"][:, L.T_VALID] > 0
    assert valid.sum() >= 1
    assert np.all(o["tasks"][valid, L.T_AMOUNT] == 1)
    assert np.all(o["tasks"][:, [L.T_DX, L.T_DY, L.T_DIST]] == 0)
    st = env.state()
    assert st.dtype == np.float32 and env.state_space.shape == st.shape
    pub, done = env.task_times()
    assert len(pub) == len(done) >= 1 and np.isnan(done).all()
    ids = env.slot_tasks("robot_0")
    assert np.array_equal(ids[valid], o["tasks"][valid, L.T_ID].astype(int))
    assert np.all(ids[~valid] == -1)
    orc = env.oracle_state()
    assert len(orc["task_state"]) == len(pub) and orc["task_progress"].shape == (3, len(pub))


def test_render_rgb_array():
    env = T.parallel_env("thesis-1", n_robots=2, render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, *_ = env.step(masked_random(obs, rng))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert (img != 255).any()
    assert T.parallel_env("thesis-1").render() is None


# --------------------------------------------------------------------------- determinism


def _rollout(seed, steps=600, **kw):
    env = T.parallel_env("thesis-1", **kw)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        obs, rew, term, trunc, _ = env.step(masked_random(obs, rng))
        trace.append((obs, rew))
        if not env.agents:
            break
    return trace, env.unwrapped.metrics()


def _same(a, b):
    if len(a) != len(b):
        return False
    for (oa, ra), (ob, rb) in zip(a, b, strict=True):
        if ra != rb:
            return False
        for ag in oa:
            for k in oa[ag]:
                if not np.array_equal(oa[ag][k], ob[ag][k]):
                    return False
    return True


@pytest.mark.parametrize("model", ["plain", "thesis"])
def test_same_seed_same_trajectory_with_faults_and_loss(model):
    kw = dict(work_model=model, loss_prob=0.3, latency=0.1, jitter=0.2, mttf=40.0,
              mttr=5.0, faults=({"kind": "fail", "robot": 2, "at": 20.0},
                                {"kind": "radio", "robot": 0, "at": 5.0, "duration": 3.0}))
    a, ma = _rollout(3, **kw)
    b, mb = _rollout(3, **kw)
    assert _same(a, b)
    assert ma["faults"] >= 2 and ma["messages_lost"] > 0
    assert {k: v for k, v in ma.items() if not (isinstance(v, float) and math.isnan(v))} == \
        {k: v for k, v in mb.items() if not (isinstance(v, float) and math.isnan(v))}
    c, _ = _rollout(4, **kw)
    assert not _same(a, c)


def test_pickle_roundtrip_continues_identically():
    env = T.parallel_env("thesis-3-fail", work_model="thesis", loss_prob=0.2)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(50):
        obs, *_ = env.step(masked_random(obs, rng))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(200):
        acts = masked_random(obs, rng)
        obs, r1, *_ = env.step(acts)
        obs2, r2, *_ = clone.step(acts)
        assert r1 == r2
        for a in obs:
            for k in obs[a]:
                assert np.array_equal(obs[a][k], obs2[a][k])


# --------------------------------------------------------------------------- work models


def test_thesis_windows_and_completion_step_exact():
    """Always target the task: first activation on step k0 = 2, so the iteration index
    on step k is c = k - 2. Feedback (mask) for step k + 1 is 0 iff (k + 1 - 2) % 50 < 10;
    B1 works on c = 10..39 (30 steps = 3 s) and c = 60..79 (20 more, 5 s in all): the
    task completes on c = 79, step 81, t = 8.1 s. Masked steps 3..11 and 52..61 are
    invalid (treated as idle)."""
    env = one_task_env(work_model="thesis")
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"]["action_mask"][1] == 0  # not heard yet
    obs, *_ = env.step({"robot_0": 0})
    assert obs["robot_0"]["action_mask"][1] == 1  # known, never activated
    for k, obs, rew, done in target_until_done(env):  # noqa: B007 (rew: checked below)
        if done:
            break
        c_next = k + 1 - 2
        assert obs["robot_0"]["action_mask"][1] == (0 if c_next % 50 < 10 else 1), k
        ws = env.work_state()
        assert ws["iterations"][0, 0] == c_next
        b = ws["behaviour"][0]
        c = k - 2
        if obs["robot_0"]["self"][L.S_TARGET_KIND] == L.TARGET_TASK:
            assert b == (1 if 10 <= c % 50 < 40 else 2 if c % 50 >= 40 else 0)
        assert obs["robot_0"]["tasks"][0, L.T_PROGRESS] == pytest.approx(
            DT * ws["b1_iterations"][0, 0], abs=1e-6)
    assert k == 81
    m = env.metrics()
    assert m["tasks_completed"] == 1 and m["T_mission"] == pytest.approx(8.1)
    assert m["invalid_actions"] == 9 + 10
    assert rew["robot_0"] == pytest.approx(1.0 - 0.01 * DT)


def test_thesis_feedback_gaps_off_keeps_the_task_feasible():
    """Ablation thesis_feedback_gaps=False: the feedback stays 1 through the steps
    nobody is in control; the work windows are unchanged, so a robot that always
    targets the task finishes on the same step (81), with no masked action."""
    env = one_task_env(work_model="thesis", thesis_feedback_gaps=False)
    env.reset(seed=0)
    env.step({"robot_0": 0})
    for k, obs, _, done in target_until_done(env):
        if done:
            break
        assert obs["robot_0"]["action_mask"][1] == 1, k
    assert k == 81
    assert env.metrics()["invalid_actions"] == 0
    with pytest.raises(ConfigError, match="thesis_feedback_gaps"):
        one_task_env(work_model="thesis", thesis_feedback_gaps="no")


def test_thesis_first_iteration_option():
    """thesis_first_iteration=10: c = 10 on the first activation (step 2), B1 works
    at once: c = 10..39 (steps 2..31) and c = 60..79: completion on step 2 + 69 = 71."""
    env = one_task_env(work_model="thesis", thesis_first_iteration=10)
    env.reset(seed=0)
    env.step({"robot_0": 0})
    for k, obs, _, done in target_until_done(env):
        if done:
            break
        c_next = k + 1 - 2 + 10
        assert env.work_state()["iterations"][0, 0] == c_next
        assert obs["robot_0"]["action_mask"][1] == (0 if c_next % 50 < 10 else 1), k
        if k == 2:
            assert env.work_state()["b1_iterations"][0, 0] == 1
    assert k == 71
    assert env.metrics()["invalid_actions"] == 10  # c = 50..59


def test_thesis_counter_runs_while_not_active():
    """Activate on step 2 (c = 0), idle on steps 3..40, then target whenever allowed.
    B1 steps while active: c = 39, c = 60..89 (31), then 19 more from c = 110: the task
    completes on c = 128, step 130."""
    env = one_task_env(work_model="thesis")
    env.reset(seed=0)
    obs, *_ = env.step({"robot_0": 0})
    k = 1
    while env.agents:
        k += 1
        a = 1 if (k == 2 or k > 40) and obs["robot_0"]["action_mask"][1] else 0
        obs, _, term, *_ = env.step({"robot_0": a})
        if term["robot_0"]:
            break
    assert k == 130
    assert env.metrics()["invalid_actions"] == 0


def test_thesis_min_b1_iterations_dominates_short_work():
    """work_time 1 s (10 steps) but more than 30 B1 iterations are needed: c = 10..39
    gives 30, c = 60 the 31st: completion on step 2 + 60 = 62."""
    env = one_task_env(work_model="thesis", work_time=1.0)
    env.reset(seed=0)
    env.step({"robot_0": 0})
    k = 1
    while env.agents:
        k += 1
        _, _, term, *_ = env.step({"robot_0": 1})
        if term["robot_0"]:
            break
    assert k == 62


@pytest.mark.parametrize("work_time, pattern, step", [
    (0.25, [1, 0, 1, 0, 1], 6),  # ceil(2.5) = 3 active steps: steps 2, 4, 6
    (0.3, [1, 1, 1], 4),  # 0.3 / 0.1 in floating point must still be 3 steps
    (5.0, [1] * 50, 51),
])
def test_plain_completes_after_ceil_w_over_dt_active_steps(work_time, pattern, step):
    env = one_task_env(work_time=work_time)
    obs, _ = env.reset(seed=0)
    env.step({"robot_0": 0})
    k, active = 1, 0
    for a in pattern:
        obs, rew, term, *_ = env.step({"robot_0": a})
        k += 1
        active += a
        if not term["robot_0"]:
            assert obs["robot_0"]["tasks"][0, L.T_PROGRESS] == pytest.approx(active * DT)
    assert term["robot_0"] and k == step
    assert env.metrics()["T_mission"] == pytest.approx(step * DT)
    assert active == math.ceil(work_time / DT - 1e-9)


@pytest.mark.parametrize("model, step", [
    ("plain", 11),  # 0.5 s at half rate: 10 steps, 2..11
    ("thesis", 171),  # 100 B1 steps: c = 10..39, 60..89, 110..139, 160..169 -> 2 + 169
])
def test_slow_fault_halves_the_work_rate(model, step):
    env = one_task_env(work_model=model, work_time=0.5 if model == "plain" else 5.0,
                       faults=({"kind": "slow", "robot": 0, "at": 0.0, "factor": 0.5},))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step({"robot_0": 0})
    assert obs["robot_0"]["self"][L.S_SPEED_LIMIT] == 0.5
    k = 1
    while env.agents:
        k += 1
        obs, _, term, *_ = env.step({"robot_0": int(obs["robot_0"]["action_mask"][1])})
        if term["robot_0"]:
            break
    assert k == step


@pytest.mark.parametrize("first", [0, 7])
def test_observation_matches_work_state(first):
    """T_PROGRESS is the robot's own work; the mask is its thesis feedback window
    (iteration index of the next step, cycle index below 10 = closed)."""
    env = T.parallel_env("thesis-3-fail", work_model="thesis", loss_prob=0.3,
                         thesis_first_iteration=first)
    obs, _ = env.reset(seed=7)
    rng = np.random.default_rng(7)
    for _ in range(400):
        obs, *_ = env.step(masked_random(obs, rng))
        ws = env.work_state()
        for i, a in enumerate(env.possible_agents):
            tk, mask = obs[a]["tasks"], obs[a]["action_mask"]
            v = tk[:, L.T_VALID] > 0
            ids = tk[v, L.T_ID].astype(int)
            assert np.allclose(tk[v, L.T_PROGRESS], ws["progress"][i, ids], atol=1e-5)
            assert np.all(tk[~v] == 0)
            it = ws["iterations"][i, ids]
            active = obs[a]["self"][L.S_STATUS] == L.STATUS_ACTIVE
            expect = active & ((it < 0) | (it % 50 >= 10))
            assert np.array_equal(mask[1:][v], expect.astype(np.int8))
            assert np.all(mask[1:][~v] == 0) and mask[0] == 1


def test_two_robots_same_task_completes_once():
    env = T.parallel_env(n_robots=2, n_tasks=2, schedule="list", publish_times=(0.0, 0.0),
                         work_time=0.5)
    env.reset(seed=0)
    env.step({"robot_0": 0, "robot_1": 0})
    for _ in range(5):
        obs, rew, *_ = env.step({"robot_0": 1, "robot_1": 1})
    m = env.metrics()
    assert m["tasks_completed"] == 1 and m["tasks_completed_twice"] == 0
    assert m["redundant_finishes"] == 1  # the other robot finished too, on the same step
    assert rew["robot_0"] == pytest.approx(1.0 - 0.01 * 2 * DT)  # one completion, 2 waiting
    obs, *_ = env.step({"robot_0": 0, "robot_1": 0})  # FINISHED heard: task forgotten
    for a in obs:
        assert obs[a]["tasks"][:, L.T_VALID].sum() == 1
        assert obs[a]["tasks"][0, L.T_ID] == 1


# --------------------------------------------------------------------------- radio, faults


def test_late_joiner_learns_old_tasks_from_beacons():
    kw = dict(n_robots=2, n_tasks=3, schedule="list", publish_times=(0.0, 0.0, 0.0),
              faults=({"kind": "join", "robot": 1, "at": 1.0},), beacon_period=2.0)
    env = T.parallel_env(**kw)
    obs, _ = env.reset(seed=0)
    known = {}
    for k in range(1, 30):
        obs, *_ = env.step({"robot_0": 0, "robot_1": 1})
        o = obs["robot_1"]
        known[k] = int(o["tasks"][:, L.T_VALID].sum())
        if k < 10:
            assert o["self"][L.S_STATUS] == L.STATUS_NOT_DEPLOYED
            assert o["action_mask"].tolist() == [1, 0, 0, 0]
    assert obs["robot_0"]["tasks"][:, L.T_VALID].sum() == 3
    assert known[20] == 0 and known[21] == 3  # beacon at t = 2.0 s, heard at 2.1 s
    env2 = T.parallel_env(**{**kw, "beacon_period": math.inf})
    obs, _ = env2.reset(seed=0)
    for _ in range(60):
        obs, *_ = env2.step({"robot_0": 0, "robot_1": 0})
    assert obs["robot_1"]["tasks"][:, L.T_VALID].sum() == 0


def test_failed_robot_never_sends_again():
    env = T.parallel_env(n_robots=2, n_tasks=2, schedule="list", publish_times=(0.0, 0.0),
                         work_time=100.0, max_time=60.0,
                         faults=({"kind": "fail", "robot": 1, "at": 3.0},))
    obs, _ = env.reset(seed=0)
    heard = []  # (t, sender) of messages in robot 0's inbox
    while env.agents:
        acts = {a: (2 if obs[a]["action_mask"][2] else 0) for a in obs}
        obs, *_ = env.step(acts)
        t = float(obs["robot_0"]["time"][0])
        box = obs["robot_0"]["inbox"]
        heard += [(t, int(s)) for s in box[box[:, L.I_VALID] > 0, L.I_SENDER]]
        if t > 3.0 + 1e-9:
            o1 = obs["robot_1"]
            assert o1["self"][L.S_STATUS] == L.STATUS_FAILED
            assert o1["action_mask"].tolist() == [1, 0, 0]
            assert o1["self"][L.S_TARGET_ID] == -1
    from_1 = [t for t, s in heard if s == 1]
    assert from_1 and min(from_1) < 1.0  # it did talk before failing
    assert max(from_1) <= 3.0 + 1e-9  # sent before the fault, delivered by 3.0 s
    assert any(s == 0 and t > 50 for t, s in heard)  # robot 0 keeps broadcasting
    m = env.metrics()
    assert m["faults"] == 1 and m["tasks_completed"] == 0


def test_fail_after_tasks_orphan_recovery():
    env = T.parallel_env("thesis-3-fail", work_time=(0.5, 0.7, 0.9))
    obs, _ = env.reset(seed=2)
    while env.agents:  # robot i works on the (i+1)-th allowed slot, or the last one
        acts = {}
        for i, (a, o) in enumerate(obs.items()):
            allowed = np.flatnonzero(o["action_mask"])
            acts[a] = int(allowed[min(i + 1, len(allowed) - 1)])
        obs, *_ = env.step(acts)
    m = env.metrics()
    assert m["F_ratio"] == 100.0 and m["faults"] == 1
    assert m["recovery_time_mean"] >= 0.0  # robot 2's task was taken up (NaN fails)
    assert obs["robot_2"]["self"][L.S_STATUS] == L.STATUS_FAILED


# --------------------------------------------------------------------------- schedules


def test_start_gaps_schedule():
    cfg = TimedTasksConfig(n_tasks=20, max_gap=1.0)
    for seed in range(5):
        t = publish_times(cfg, np.random.default_rng(seed))
        gaps = np.diff(t)
        assert t[0] == 0.0 and len(t) == 20
        assert np.all(gaps >= 0) and np.all(gaps <= 1.0) and gaps.max() > 0.5


def test_groups_schedule_has_pauses():
    cfg = TimedTasksConfig(n_tasks=30, schedule="groups", group_size=9, group_pause=80.0)
    t = publish_times(cfg, np.random.default_rng(0))
    gaps = np.diff(t)
    pause = np.zeros(29, dtype=bool)
    pause[[8, 17, 26]] = True  # before tasks 9, 18, 27
    assert np.allclose(gaps[pause], 80.0)
    assert np.all(gaps[~pause] <= 1.0)
    assert t[9] - t[0] >= 80.0


def test_list_schedule_publishes_on_the_step_grid():
    env = T.parallel_env(n_robots=1, n_tasks=3, schedule="list",
                         publish_times=(0.25, 0.0, 1.0))
    obs, _ = env.reset(seed=0)
    seen = {}
    for k in range(1, 15):
        obs, *_ = env.step({"robot_0": 0})
        seen[k] = int(obs["robot_0"]["tasks"][:, L.T_VALID].sum())
    # 0.0 announced at reset (heard step 1); 0.25 at step 3 (heard 4); 1.0 at 10 (heard 11)
    assert (seen[1], seen[3], seen[4], seen[10], seen[11]) == (1, 1, 2, 2, 3)


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize("kw, field", [
    ({"n_robots": 0}, "n_robots"),
    ({"work_model": "fast"}, "work_model"),
    ({"work_time": -1.0}, "work_time"),
    ({"work_time": (1.0, 2.0)}, "work_time"),
    ({"schedule": "list", "publish_times": (0.0,)}, "publish_times"),
    ({"publish_times": (0.0,) * 20}, "publish_times"),
    ({"thesis_b2_start": 60}, "thesis_b2_start"),
    ({"thesis_first_iteration": 50}, "thesis_first_iteration"),
    ({"dt": 0.0}, "dt"),
    ({"broadcast_period_max": 0.1}, "broadcast_period_max"),
    ({"n_task_slots": 0}, "n_task_slots"),
    ({"faults": ({"kind": "fail", "robot": 3, "at": 1.0},)}, "robot"),
    ({"loss_prob": 1.5}, "loss_prob"),
])
def test_bad_config_names_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        T.parallel_env("thesis-1", **kw)


def test_unknown_keys_raise():
    with pytest.raises(ConfigError, match="unknown config key 'work_tme'"):
        T.parallel_env("thesis-1", work_tme=3.0)
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(TimedTasksConfig, {"n_robots": 2, "robots": 3})
    with pytest.raises(KeyError, match="thesis-9"):
        T.parallel_env("thesis-9")


def test_overrides_and_yaml_roundtrip():
    cfg = T.make_config("thesis-3-join", n_robots=4, loss_prob=0.25, comm_range=10.0,
                        work_model="thesis", task_wait=-0.5)
    assert cfg.radio.loss_prob == 0.25 and cfg.radio.comm_range == 10.0
    assert cfg.reward.task_wait == -0.5 and cfg.faults.events[0].kind == "join"
    assert from_yaml(to_yaml(cfg)) == cfg
    assert with_overrides(cfg, n_tasks=7).task_slots == 7


def test_bad_actions_raise():
    env = T.parallel_env("thesis-1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="robot_0"):
        env.step({"robot_0": 99})
    with pytest.raises(KeyError, match="robot_7"):
        env.step({"robot_7": 0})


# --------------------------------------------------------------------------- ALLIANCE


@pytest.mark.parametrize("model", ["plain", "thesis"])
def test_alliance_completes_thesis_1(model):
    from alliance_marl.policies.alliance import AlliancePolicy

    env = T.parallel_env("thesis-1", work_model=model)
    pol = AlliancePolicy.from_env(env, seed=0)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
    m = env.metrics()
    assert m["F_ratio"] == 100.0 and m["tasks_completed_twice"] == 0
    assert m["T_mission"] < (120 if model == "plain" else 400)
