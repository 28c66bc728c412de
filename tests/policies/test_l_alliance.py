"""L-ALLIANCE: monitors, the model page §3 parameter formulas, learning, persistence, registry."""

from __future__ import annotations

import json
import math

import pytest

from alliance_marl.envs import orchard_v0
from alliance_marl.envs.config import OrchardConfig
from alliance_marl.envs.hetero_presets import HETERO_PRESETS, hetero_preset
from alliance_marl.envs.obs_layout import ACTIVATED, FINISHED, TYPE_COLLECTION, TYPE_RETURN
from alliance_marl.eval.runner import run_episode
from alliance_marl.policies.alliance import AllianceParams
from alliance_marl.policies.l_alliance import (
    DistanceBands,
    LAlliancePolicy,
    LAllianceSettings,
    PerformanceMonitor,
    RobotLearner,
    SingleClass,
    StatsFormatError,
    fast_delay,
    learn_over_missions,
    load_stats,
    register,
    task_time,
)
from alliance_marl.policies.registry import list_policies, make_policy

from .policy_fakes import Msg, Task, make_controller, make_obs
from .test_alliance_policy import ALLOWED, StrictEnv

NEAR, FAR, RET = (TYPE_COLLECTION, 1), (TYPE_COLLECTION, 2), (TYPE_RETURN, 0)


# ---------------------------------------------------------------------- monitors
def test_monitor_task_time_is_mean_of_last_mu_plus_one_std():
    mon = PerformanceMonitor(mu=3)
    for x in (10.0, 20.0, 30.0, 50.0):
        mon.record(0, "near", x, "finished")
    w = [20.0, 30.0, 50.0]  # the last mu = 3 trials
    mean = (20 + 30 + 50) / 3
    pop = math.sqrt(((20 - mean) ** 2 + (30 - mean) ** 2 + (50 - mean) ** 2) / 3)
    assert mon.trials(0, "near") == w
    assert mon.task_time(0, "near") == pytest.approx(mean + pop, rel=1e-12)
    assert mon.task_time(0, "near") == pytest.approx(45.8055, abs=1e-4)
    sample = PerformanceMonitor(mu=3, std_ddof=1)
    for x in (10.0, 20.0, 30.0, 50.0):
        sample.record(0, "near", x, "finished")
    assert sample.task_time(0, "near") == pytest.approx(mean + pop * math.sqrt(3 / 2))
    assert task_time([7.0]) == 7.0 and task_time([]) is None
    assert mon.task_time(1, "near") is None and mon.task_time(0, "far") is None


def test_censored_attempts_are_lower_bounds_or_excluded():
    mon = PerformanceMonitor(mu=10)
    assert mon.record(0, "far", 0.1, "censored") == "censored_ignored"  # never creates one
    assert mon.task_time(0, "far") is None
    mon.record(0, "far", 20.0, "finished")
    mon.record(0, "far", 30.0, "finished")
    assert mon.record(0, "far", 12.0, "censored") == "censored_ignored"  # below the mean
    assert mon.record(0, "far", 60.0, "censored") == "censored_used"  # raises it
    assert mon.record(0, "far", 999.0, "excluded") == "excluded"
    assert mon.trials(0, "far") == [20.0, 30.0, 60.0]
    assert mon.counts(0, "far") == {"finished": 2, "censored_used": 1, "censored_ignored": 2,
                                    "excluded": 1}
    ex = PerformanceMonitor(censored="exclude")
    ex.record(0, "far", 20.0, "finished")
    assert ex.record(0, "far", 60.0, "censored") == "censored_ignored"
    assert ex.trials(0, "far") == [20.0]
    with pytest.raises(ValueError, match="value"):
        mon.record(0, "far", -1.0, "finished")


def _learner(settings=None, teammates=(1,), **params):
    p = AllianceParams(**params)
    lr = RobotLearner(0, p, teammates=list(teammates),
                      settings=settings or LAllianceSettings(min_trials=3, active_budget=100),
                      classifier=DistanceBands([15.0]), slot_type=TYPE_COLLECTION, n_bases=1)
    # base right here; task 1 is 5 m from it ("near"), task 2 is 30 m ("far")
    lr.observe(make_obs(0.0, [Task(1, dx=5.0), Task(2, dx=30.0)], n_bases=1,
                        bases=[(0.0, 0.0)]))
    return lr, p


def test_attempts_from_the_log_are_counted_as_documented():
    lr, p = _learner()
    log, mon = p.attempts, lr.monitor
    log.open(0, NEAR, 1.0)
    log.close(0, NEAR, 11.0, "finished")  # own, exact times
    log.open(1, FAR, 2.0)
    log.close(1, FAR, 32.0, "finished")  # teammate, as heard
    assert mon.trials(0, "near") == [10.0] and mon.trials(1, "far") == [30.0]
    for outcome, counter in (("reset", "censored_ignored"), ("gone", "censored_ignored"),
                             ("acquiesced", "censored_used"), ("infeasible", "excluded")):
        log.open(0, NEAR, 0.0)
        log.close(0, NEAR, 50.0 if outcome == "acquiesced" else 3.0, outcome)
        assert mon.counts(0, "near")[counter] >= 1, outcome
    assert mon.trials(0, "near") == [10.0, 50.0]
    log.open(1, FAR, 0.0)
    log.close(1, FAR, 45.0, "silent")  # teammate went silent after 45 s: > mean 30
    assert mon.trials(1, "far") == [30.0, 45.0]
    log.open(0, RET, 0.0)
    log.close(0, RET, 20.0, "finished")
    assert mon.trials(0, "return:0") == [20.0]


def test_teammate_time_is_first_activated_to_finished_as_heard():
    c = make_controller(0, n_slots=2, n_bases=1)
    lr = RobotLearner(0, c.params, teammates=[1], settings=LAllianceSettings(),
                      classifier=DistanceBands([15.0]), slot_type=c.slot_type, n_bases=1)
    task = [Task(1, dx=5.0)]
    for step in range(80):
        t = round(step * 0.1, 10)
        inbox = []
        if 1.0 <= t <= 6.0 and step % 3 == 0:
            inbox = [Msg(1, 1, ACTIVATED, type=TYPE_COLLECTION, sent=round(t - 0.1, 10))]
        if step == 71:
            inbox = [Msg(1, 1, FINISHED, type=TYPE_COLLECTION, sent=7.0)]
        obs = make_obs(t, task if step <= 71 else [], n_slots=2, n_bases=1,
                       bases=[(0.0, 0.0)], inbox=inbox)
        lr.observe(obs)
        c.act(obs)
        lr.after_act(c.active_key)
    first = next(round(s * 0.1 - 0.1, 10) for s in range(80) if s * 0.1 >= 1.0 and s % 3 == 0)
    assert lr.monitor.trials(1, "near") == [pytest.approx(7.0 - first)]


# ---------------------------------------------------------------------- formulas
def _script(mon, data):
    for (robot, cls), trials in data.items():
        for x in trials:
            mon.record(robot, cls, x, "finished")


def test_parameters_follow_spec_section_3_exactly():
    lr, p = _learner(lam=123.0)
    _script(lr.monitor, {(0, "near"): [8.0, 10.0, 12.0], (0, "far"): [40.0] * 3,
                         (0, "return:0"): [25.0] * 3, (1, "near"): [20.0], (1, "far"): [30.0],
                         (1, "return:0"): [6.0]})
    theta, dmin, dmax = 100.0, 1.0, 10.0
    tt_near = 10.0 + math.sqrt(8.0 / 3.0)  # mean + population std of 8, 10, 12
    low, high = 6.0, 40.0  # min / max over every (robot, class)
    scale = (dmax - dmin) / (high - low)
    # near: 11.63 < teammate's 20 and nobody on it -> category 1 (longest first)
    assert lr.category(NEAR) == 1
    assert p.delta_fast(NEAR, 0.0) == pytest.approx(theta / (dmax - (tt_near - low) * scale))
    # far: 40 > teammate's 30 -> category 2 (shortest first)
    assert lr.category(FAR) == 2
    assert p.delta_fast(FAR, 0.0) == pytest.approx(theta / (dmin + (40.0 - low) * scale))
    # return: the teammate returns faster -> category 2
    assert p.delta_fast(RET, 0.0) == pytest.approx(theta / (dmin + (25.0 - low) * scale))
    # phi = psi = task_time(i, j) as printed; delta_slow = theta / phi; lambda fixed
    assert p.phi(1, NEAR, 0.0) == pytest.approx(tt_near)
    assert p.delta_slow(1, NEAR, 0.0) == pytest.approx(theta / tt_near)
    assert p.psi(FAR, 5.0) == pytest.approx(40.0)
    assert p.lam(NEAR, 0.0) == 123.0 and p.lam(FAR, 99.0) == 123.0
    # a teammate on the near task makes it category 2: the switch of formula
    p.attempts.open(1, NEAR, 0.0)
    assert lr.category(NEAR) == 2
    assert p.delta_fast(NEAR, 0.0) == pytest.approx(theta / (dmin + (tt_near - low) * scale))
    p.attempts.open(1, RET, 0.0)  # a teammate returning is not doing this robot's return
    assert p.delta_fast(RET, 0.0) == pytest.approx(theta / (dmin + (25.0 - low) * scale))


def test_categories_off_makes_every_task_shortest_first():
    lr, p = _learner(LAllianceSettings(categories=False, active_budget=100))
    _script(lr.monitor, {(0, "near"): [10.0] * 3, (0, "far"): [40.0] * 3,
                         (0, "return:0"): [25.0] * 3, (1, "near"): [20.0], (1, "far"): [50.0]})
    assert lr.category(NEAR) == lr.category(FAR) == 2  # both better than the teammate
    assert p.delta_fast(NEAR, 0.0) == pytest.approx(100.0 / 1.0)
    assert p.delta_fast(FAR, 0.0) == pytest.approx(100.0 / (1.0 + 30.0 * 9.0 / 40.0))


def test_distance_normalisation_scales_per_metre_times_by_the_task():
    p = AllianceParams()
    lr = RobotLearner(0, p, teammates=[1], classifier=SingleClass(), slot_type=TYPE_COLLECTION,
                      n_bases=1, settings=LAllianceSettings(normalise="base_distance"))
    lr.observe(make_obs(0.0, [Task(1, dx=5.0), Task(2, dx=30.0)], n_bases=1,
                        bases=[(0.0, 0.0)]))
    for _ in range(3):
        p.attempts.open(0, NEAR, 0.0)
        p.attempts.close(0, NEAR, 10.0, "finished")  # 10 s over 5 m: 2 s/m
        p.attempts.open(0, RET, 0.0)
        p.attempts.close(0, RET, 20.0, "finished")  # returns are not normalised
    p.attempts.open(1, FAR, 0.0)
    p.attempts.close(1, FAR, 90.0, "finished")  # teammate: 90 s over 30 m: 3 s/m
    assert lr.monitor.trials(0, "collection") == [2.0] * 3
    assert lr.monitor.trials(1, "collection") == [3.0]
    # tt(i, 1) = 10, tt(i, 2) = 60, tt(k, 1) = 15, tt(k, 2) = 90, return 20: low 10, high 90
    assert p.psi(FAR, 0.0) == pytest.approx(60.0)
    assert lr.category(NEAR) == lr.category(FAR) == 1
    assert p.delta_fast(NEAR, 0.0) == pytest.approx(100.0 / 10.0)
    assert p.delta_fast(FAR, 0.0) == pytest.approx(100.0 / (10.0 - 50.0 * 9.0 / 80.0))


def test_teammate_based_phi_option():
    lr, p = _learner(LAllianceSettings(phi_source="teammate", active_budget=100))
    _script(lr.monitor, {(0, "near"): [10.0] * 3, (0, "far"): [40.0] * 3,
                         (0, "return:0"): [20.0] * 3, (1, "near"): [20.0]})
    assert p.phi(1, NEAR, 0.0) == pytest.approx(20.0)  # task_time_i(k, j)
    assert p.delta_slow(1, NEAR, 0.0) == pytest.approx(100.0 / 20.0)
    assert p.phi(1, FAR, 0.0) == pytest.approx(40.0)  # k unknown on far: own time
    assert p.psi(NEAR, 0.0) == pytest.approx(10.0)  # psi stays task_time_i(i, j)


def test_no_teammate_knowledge_means_category_2_and_high_equal_low_is_guarded():
    lr, p = _learner()
    _script(lr.monitor, {(0, "near"): [10.0] * 3, (0, "far"): [40.0] * 3,
                         (0, "return:0"): [20.0] * 3})
    assert {lr.category(k) for k in (NEAR, FAR, RET)} == {2}
    assert p.delta_fast(NEAR, 0.0) == pytest.approx(100.0 / 1.0)  # shortest: min_delay
    assert p.delta_fast(FAR, 0.0) == pytest.approx(100.0 / 10.0)  # longest: max_delay
    same, q = _learner()
    _script(same.monitor, {(0, "near"): [10.0] * 3, (0, "far"): [10.0] * 3,
                           (0, "return:0"): [10.0] * 3, (1, "near"): [10.0]})
    assert same.category(NEAR) == 2  # equal, not better: category 2
    assert q.delta_fast(NEAR, 0.0) == q.delta_fast(FAR, 0.0) == pytest.approx(100.0)
    assert fast_delay(10.0, 10.0, 10.0, 1.0, 10.0, 1) == 10.0  # guard, category 1
    assert fast_delay(10.0, 10.0, 10.0, 1.0, 10.0, 2) == 1.0


def test_active_learning_uses_constants_then_adaptive_is_pessimistic():
    lr, p = _learner(delta_fast=50.0, phi=90.0, psi=80.0)
    _script(lr.monitor, {(0, "near"): [10.0] * 3, (0, "return:0"): [20.0] * 3,
                         (0, "far"): [40.0, 40.0], (1, "far"): [30.0]})
    assert lr.phase == "active"
    assert p.delta_fast(FAR, 0.0) == 50.0 and p.phi(1, FAR, 0.0) == 90.0
    assert p.psi(FAR, 0.0) == 80.0  # far not learned yet: ALLIANCE constants
    assert p.delta_fast(NEAR, 0.0) == pytest.approx(100.0 / 1.0)  # learned: formula
    lr.monitor.record(0, "far", 40.0, "finished")
    assert lr.phase == "adaptive"
    assert p.phi(1, FAR, 0.0) == pytest.approx(40.0)
    budget, q = _learner(LAllianceSettings(min_trials=3, active_budget=6),
                         teammates=(1, 2))
    _script(budget.monitor, {(0, "near"): [10.0] * 4, (0, "return:0"): [20.0] * 2,
                             (1, "far"): [30.0], (2, "far"): [25.0], (1, "near"): [50.0]})
    assert budget.phase == "adaptive"  # 6 own trials: budget used up, far never learned
    assert budget.category(FAR) == 2  # assumed as slow as the slowest teammate on far
    scale = 9.0 / (50.0 - 10.0)
    assert q.delta_fast(FAR, 0.0) == pytest.approx(100.0 / (1.0 + (30.0 - 10.0) * scale))
    assert q.phi(1, FAR, 0.0) == pytest.approx(30.0) == q.psi(FAR, 0.0)
    alone, r = _learner(LAllianceSettings(min_trials=3, active_budget=6))
    _script(alone.monitor, {(0, "near"): [10.0] * 4, (0, "return:0"): [20.0] * 2,
                            (1, "near"): [50.0]})
    assert alone.phase == "adaptive"
    assert r.psi(FAR, 0.0) == pytest.approx(50.0)  # no teammate time on far: high
    assert r.delta_fast(FAR, 0.0) == pytest.approx(100.0 / 10.0)


# ---------------------------------------------------------------------- real missions
@pytest.fixture(scope="module")
def learned():
    """hetero-small (fast robot_0, slow robot_1) learned over 3 missions."""
    cfg = hetero_preset("hetero-small")
    kw = {"n_bands": 2, "min_trials": 2, "rate_jitter": 0.3}
    stats = learn_over_missions(lambda: orchard_v0.parallel_env(config=cfg), 3, seed=1000,
                                **kw)
    return cfg, kw, stats


def test_learning_converges_slow_robot_less_eager_for_far_tasks(learned):
    _, _, stats = learned
    fast, slow = stats["robots"]["robot_0"], stats["robots"]["robot_1"]
    assert fast["phase"] == "adaptive" and slow["phase"] == "adaptive"
    f, s = fast["classes"]["far"], slow["classes"]["far"]
    assert f["learned"] and s["learned"]
    assert s["own_task_time"] > f["own_task_time"]  # it is slower there, and knows it
    assert s["delta_fast"] < f["delta_fast"]
    assert s["category"] == 2 and f["category"] == 1


@pytest.mark.parametrize("seed, fault", [(0, {"kind": "fail", "robot": 1, "at": 60.0}),
                                         (1, {"kind": "fail", "robot": 0, "at": 100.0})])
def test_missions_complete_under_a_fail_fault(learned, seed, fault):
    _, kw, stats = learned  # the small field: knowledge carried to another mission type
    row = run_episode("l-alliance", preset="small", seed=seed, overrides={"faults": [fault]},
                      policy_kwargs={**kw, "stats": stats})
    assert row["F_ratio"] == 100.0 and row["faults"] == 1
    assert row["tasks_completed_twice"] == 0


def test_save_load_round_trip(learned, tmp_path):
    cfg, kw, stats = learned
    env = orchard_v0.parallel_env(config=cfg)
    pol = LAlliancePolicy.from_env(env, stats=stats, **kw)
    assert pol.stats() == stats
    path = tmp_path / "learned.json"
    pol.save(path)
    assert json.loads(path.read_text()) == stats  # plain JSON
    back = LAlliancePolicy.from_env(env, stats=str(path), **kw)
    assert back.stats() == stats and back.parameters() == pol.parameters()
    for a in pol.possible_agents:
        lp, lb = pol.learners[a], back.learners[a]
        assert lp.monitor.task_times() == lb.monitor.task_times()


def _corrupt(stats, tmp_path, edit):
    data = json.loads(json.dumps(stats))
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="something-else"), "not L-ALLIANCE statistics"),
    (lambda d: d.update(version=99), "version = 99 is not supported"),
    (lambda d: d["robots"]["robot_0"]["monitors"]["0"]["far"]["trials"].__setitem__(0, "x"),
     r"robots\.robot_0\.monitors\.0\.far\.trials\[0\] = 'x'"),
    (lambda d: d["robots"]["robot_0"]["monitors"]["0"]["far"]["trials"].__setitem__(0, -3.0),
     r"trials\[0\] = -3\.0: expected a finite time"),
    (lambda d: d["robots"]["robot_1"]["monitors"]["0"]["near"].update(task_time=1.0),
     r"robots\.robot_1\.monitors\.0\.near\.task_time = 1\.0 does not match"),
    (lambda d: d["robots"]["robot_0"].update(extra=1), r"unknown key\(s\) \['extra'\]"),
    (lambda d: d["settings"].update(mu=0), "settings: L-ALLIANCE option mu"),
    (lambda d: d["robots"]["robot_0"]["monitors"].update(bob={}), "'bob' is not a robot index"),
])
def test_corrupted_or_foreign_file_raises_a_clear_error(learned, tmp_path, edit, message):
    _, _, stats = learned
    with pytest.raises(StatsFormatError, match=message):
        load_stats(_corrupt(stats, tmp_path, edit))


def test_unreadable_or_mismatched_files_raise_clear_errors(learned, tmp_path):
    cfg, kw, stats = learned
    bad = tmp_path / "x.json"
    bad.write_text('{"format": "alliance_marl.l_alliance.stats", "version": 1,')
    with pytest.raises(StatsFormatError, match=r"not valid JSON \(line 1"):
        load_stats(bad)
    bad.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(StatsFormatError, match="not a text"):
        load_stats(bad)
    data = json.loads(json.dumps(stats))
    data["robots"]["robot_0"]["monitors"]["0"]["far"]["trials"][0] = math.nan
    bad.write_text(json.dumps(data))  # writes a bare NaN
    with pytest.raises(StatsFormatError, match="contains NaN"):
        load_stats(bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_stats(tmp_path / "missing.json")
    env = orchard_v0.parallel_env(config=cfg)
    with pytest.raises(StatsFormatError, match="classifier"):
        LAlliancePolicy.from_env(env, stats=stats, n_bands=3)
    three = orchard_v0.parallel_env(config=HETERO_PRESETS["hetero-sensor"])
    with pytest.raises(StatsFormatError):
        LAlliancePolicy.from_env(three, stats=stats, n_bands=2)


# ---------------------------------------------------------------------- API
def test_registered_and_reads_only_the_public_surface():
    register()
    register()  # idempotent
    assert "l-alliance" in list_policies()
    env = StrictEnv(OrchardConfig(n_task_slots=3), n_agents=3, n_slots=3, n_bases=1)
    pol = make_policy("l-alliance", env, seed=0, phi=[30.0, 40.0, 50.0])
    assert set(env.accessed) <= ALLOWED
    acts = pol.act({"robot_0": make_obs(0.0, [4], n_slots=3, n_bases=1)})
    assert acts == {"robot_0": 0}
    assert pol.params("robot_2").phi(0, (0, 1), 0.0) == 50.0  # constants while learning
    rec = pol.record()
    assert rec["policy"] == "l-alliance" and rec["l_alliance"]["mu"] == 10
    for kw in ({"classifier": "robot"}, {"normalise": "robot_distance"}):
        alt = LAlliancePolicy.from_env(env, seed=0, **kw)
        assert alt.act({"robot_1": make_obs(0.0, [4], n_slots=3, n_bases=1)}) == {"robot_1": 0}
    with pytest.raises(TypeError, match="delta_slow"):
        LAlliancePolicy.from_env(env, delta_slow=3.0)
    with pytest.raises(ValueError, match="phi_source"):
        LAlliancePolicy.from_env(env, phi_source="nobody")


@pytest.mark.parametrize("name", sorted(HETERO_PRESETS))
def test_hetero_presets_are_valid_parallel_envs(name):
    from pettingzoo.test import parallel_api_test

    cfg = hetero_preset(name)
    assert isinstance(cfg, OrchardConfig)
    parallel_api_test(orchard_v0.parallel_env(config=cfg), num_cycles=30)
    if name == "hetero-degrading":
        assert [(e.kind, e.robot, e.factor) for e in cfg.faults.events] == [("slow", 0, 0.25)]
    if name == "hetero-sensor":
        assert cfg.load_time == (8.0, 8.0, 60.0) and cfg.unload_time == 12.0
    with pytest.raises(KeyError, match="available"):
        hetero_preset("nope")
