"""Classical baselines (greedy, random, Hungarian oracle, centralised auction).

Mission completion over many seeds is marked ``slow`` (a 'small' mission is ~2,000
env steps); a few seeds of each run in the fast tier.
"""

from __future__ import annotations

import itertools
import math
import types

import numpy as np
import pytest

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.eval.sweep import run_jobs
from alliance_marl.policies.baselines import (
    BASELINES,
    DECENTRALISED,
    AuctionPolicy,
    GreedyController,
    GreedyPolicy,
    HungarianOraclePolicy,
    RandomPolicy,
    register_baselines,
)

from .policy_fakes import Msg, Task, make_obs

NAMES = ("greedy", "random", "hungarian-oracle", "auction-centralised")

# 'small' layout: trees at x = 6, 9, ..., 21 on rows y = 6, 10, 14; alley centres at
# y = 4, 8, 12, 16; one base at (1.5, 10); headland travel lines at x = 4.5 / 22.5.


def run(env, policy, seed, check=None):
    """One episode; ``check(obs, actions)`` is called before every step. Returns the
    metrics plus ``terminated`` (the mission ended before ``max_time``)."""
    policy.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    terminated = False
    while env.agents:
        actions = policy.act(obs)
        if check is not None:
            check(obs, actions)
        obs, _, terms, _, _ = env.step(actions)
        terminated = any(terms.values())
    m = dict(env.unwrapped.metrics())
    m["terminated"] = terminated
    return m


def make_policy(name, env, **kw):
    return BASELINES[name].from_env(env, **kw)


def assert_complete(m, where):
    assert m["F_ratio"] == 100.0, f"{where}: F_ratio {m['F_ratio']} ({m['tasks_outstanding']} "\
        "tasks left)"
    assert m["tasks_completed_twice"] == 0, where
    assert m["faults"] == 0, where


def small_env(**kw):
    return orchard_v0.parallel_env("small", **kw)


SCHED6 = ((0.0, 9.0, 8.0, 10), (0.0, 18.0, 16.0, 10), (2.0, 12.0, 4.0, 10),
          (5.0, 15.0, 12.0, 10), (8.0, 6.0, 16.0, 10), (12.0, 21.0, 8.0, 10))


def sched_env(**kw):
    """'small' with six scripted baskets in the first 12 s and three robots: a short,
    contended mission."""
    return small_env(**{"n_robots": 3, "schedule": SCHED6, "max_time": 400.0, **kw})


# --------------------------------------------------------------------- completion


@pytest.mark.parametrize("name", NAMES)
def test_completes_small_fast_tier(name):
    # 'small' with one basket per picker (half the mission); the full preset: slow tier
    env = small_env(baskets_per_picker=1)
    pol = make_policy(name, env)
    m = run(env, pol, 0)
    assert_complete(m, f"{name} small seed 0")
    assert m["terminated"] and m["invalid_actions"] == 0


def _sweep(name, preset, seeds):
    """Every seed completes the whole mission (two worker processes)."""
    jobs = [{"experiment": "baselines", "condition": preset, "policy": name, "seed": s,
             "env_id": "orchard_v0", "preset": preset, "overrides": {}, "columns": {}}
            for s in seeds]
    max_time = orchard_v0.parallel_env(preset).config.max_time
    for row in run_jobs(jobs, workers=2):
        where = f"{name} {preset} seed {row['seed']}"
        assert_complete(row, where)
        assert row["sim_time"] < max_time and row["apples_on_board"] == 0, where


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_completes_small_20_seeds(name):
    _sweep(name, "small", range(20))


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_completes_default(name):
    _sweep(name, "default", range(3))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("preset", ["thesis-1", "thesis-3-fail", "thesis-3-join"])
def test_completes_timed_tasks(name, preset):
    env = timed_tasks_v0.parallel_env(preset)
    pol = make_policy(name, env)
    for seed in ((0, 1) if preset == "thesis-1" else (0,)):
        m = run(env, pol, seed)
        assert m["F_ratio"] == 100.0 and m["terminated"], (preset, seed, m["F_ratio"])
        assert m["tasks_completed_twice"] == 0


@pytest.mark.parametrize("name", NAMES)
def test_completes_timed_thesis_work_model(name):
    env = timed_tasks_v0.parallel_env("thesis-1", work_model="thesis")
    m = run(env, make_policy(name, env), 0)
    assert m["F_ratio"] == 100.0 and m["terminated"] and m["tasks_completed_twice"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_completes_timed_load_experiment(name):
    env = timed_tasks_v0.parallel_env("thesis-2")
    m = run(env, make_policy(name, env), 0)
    assert m["F_ratio"] == 100.0 and m["terminated"] and m["tasks_completed_twice"] == 0


def _same(a, b):
    return a.keys() == b.keys() and all(
        a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
        for k in a)


def test_determinism_same_seed_same_metrics():
    cases = [(sched_env(max_time=20.0), ("greedy", "random"))]
    if timed_tasks_v0 is not None:  # the centralised ones have no randomness of their own
        cases.append((timed_tasks_v0.parallel_env("thesis-1"), ("random", "hungarian-oracle")))
    for env, names in cases:
        for name in names:
            pol = make_policy(name, env)
            assert _same(run(env, pol, 3), run(env, pol, 3)), name
    env = cases[-1][0]
    pol = make_policy("random", env)
    assert not _same(run(env, pol, 3), run(env, pol, 4)), "random ignores its seed"


# --------------------------------------------------------------------- Hungarian


TINY_TASKS = ((9.0, 8.0), (16.0, 8.0), (22.0, 8.0))  # A, B, C in alley y = 8
TINY_ROBOTS = ((3.0, 8.0, 0.0), (12.0, 8.0, 0.0), (20.0, 8.0, 0.0))


def tiny_env(**kw):
    sched = tuple((0.0, x, y, 10) for x, y in TINY_TASKS)
    return small_env(n_robots=3, schedule=sched, start_poses=TINY_ROBOTS,
                     broadcast_period=0.3, max_time=120.0, **kw)


def brute_force(cost):
    n = cost.shape[0]
    best = min(itertools.permutations(range(cost.shape[1]), n),
               key=lambda p: sum(cost[i, p[i]] for i in range(n)))
    return best, sum(cost[i, best[i]] for i in range(n))


def test_hungarian_is_optimal_on_a_tiny_layout():
    env = tiny_env(v_max=(1.0, 0.5, 1.0))
    pol = HungarianOraclePolicy.from_env(env)
    pol.reset(seed=0)
    obs, _ = env.reset(seed=0)
    first = None
    loaded_by = {}
    while env.agents:
        act = pol.act(obs)
        if first is None and len(pol.last_assignment) == 3 and all(
                p is not None for p in pol.last_assignment.values()):
            first = dict(pol.last_assignment)
        st = env.unwrapped.oracle_state()
        for r in np.flatnonzero(st["robot_phase"] == L.PHASE_LOADING):
            loaded_by.setdefault(int(st["robot_target_id"][r]), int(r))
        obs, *_ = env.step(act)
    # independent cost: every point lies in one alley, so the route is |dx|; speed per
    # robot; the load time is the same for all and does not change the optimum
    v = np.array([1.0, 0.5, 1.0])
    cost = np.array([[abs(rx - tx) / v[i] for tx, _ in TINY_TASKS]
                     for i, (rx, _, _) in enumerate(TINY_ROBOTS)])
    best, best_cost = brute_force(cost)
    greedy_like = [int(np.argmin(row)) for row in cost]
    assert len(set(greedy_like)) < 3, "the layout must make nearest-task choices collide"
    assert first is not None, "the planner never assigned all three robots"
    got = tuple(first[r][1] for r in range(3))
    assert all(first[r][0] == "task" for r in range(3))
    assert got == best, f"Hungarian {got} (cost {sum(cost[i, got[i]] for i in range(3))}), " \
        f"brute force {best} (cost {best_cost})"
    assert loaded_by == {j: r for r, j in enumerate(best)}
    m = env.unwrapped.metrics()
    assert m["F_ratio"] == 100.0 and m["tasks_completed_twice"] == 0


def test_hungarian_never_reassigns_a_busy_robot():
    env = small_env(n_robots=2, schedule=((0.0, 9.0, 8.0, 10), (12.0, 8.0, 8.0, 10)),
                    start_poses=((8.0, 8.0, 0.0), (3.0, 12.0, 0.0)), max_time=120.0)
    pol = HungarianOraclePolicy.from_env(env)
    pol.reset(seed=0)
    obs, _ = env.reset(seed=0)
    was_loading = None
    while env.agents:
        act = pol.act(obs)
        st = env.unwrapped.oracle_state()
        busy = np.flatnonzero((st["robot_phase"] == L.PHASE_LOADING)
                              | (st["robot_phase"] == L.PHASE_UNLOADING))
        for r in busy:
            plan = pol.plans[r]
            kind = "task" if st["robot_phase"][r] == L.PHASE_LOADING else "base"
            assert plan == (kind, int(st["robot_target_id"][r])), (st["time"], r, plan)
            was_loading = True
        obs, *_ = env.step(act)
    assert was_loading and pol.n_solves >= 3
    assert env.unwrapped.metrics()["F_ratio"] == 100.0


def test_hungarian_sends_full_robots_to_base():
    # capacity 35: after one 20-basket the next does not fit; threshold 16 reached
    env = small_env(n_robots=1, capacity=35, threshold=16, amount_max=20,
                    schedule=((0.0, 9.0, 8.0, 20), (0.0, 12.0, 8.0, 20)),
                    start_poses=((3.0, 8.0, 0.0),), max_time=300.0)
    for cls in (HungarianOraclePolicy, AuctionPolicy, GreedyPolicy):
        pol = cls.from_env(env)
        loads_at_unload = _unload_recorder()
        m = run(env, pol, 0, check=loads_at_unload)
        assert m["F_ratio"] == 100.0 and m["terminated"], cls.__name__
        assert m["apples_delivered"] == 40
        assert loads_at_unload.loads == [20.0, 20.0], (cls.__name__, loads_at_unload.loads)


class _unload_recorder:
    """``check`` callback: robot_0's load when each unload starts."""

    def __init__(self):
        self.loads, self.prev = [], None

    def __call__(self, obs, actions):
        o = obs["robot_0"]["self"]
        if o[L.S_PHASE] == L.PHASE_UNLOADING and self.prev != L.PHASE_UNLOADING:
            self.loads.append(float(o[L.S_LOAD]))
        self.prev = o[L.S_PHASE]


def test_route_estimate_follows_the_lanes():
    from alliance_marl.policies.baselines.common import FieldMap

    fm = FieldMap.from_config(small_env().unwrapped.config)
    assert fm.headland_x == (4.5, 22.5)
    same = fm.route_length(np.array([9.0, 8.0]), np.array([18.0, 8.0]))
    assert same == pytest.approx(9.0)  # one alley: straight along it
    # alley y=8 to alley y=16: out to the left headland (x = 4.5), up, back in
    cross = fm.route_length(np.array([9.0, 8.0]), np.array([6.0, 16.0]))
    assert cross == pytest.approx((9.0 - 4.5) + 8.0 + (6.0 - 4.5))
    # to the base (1.5, 10) from the right end of an alley: the left side is shorter
    home = fm.route_length(np.array([[20.0, 12.0]]), np.array([[1.5, 10.0]]))
    assert home[0] == pytest.approx(18.5 + 2.0)
    assert FieldMap.from_config(types.SimpleNamespace(dt=0.1)) is None


# --------------------------------------------------------------------- greedy claims


def test_greedy_skips_a_task_a_teammate_claims_then_reclaims_after_timeout():
    c = GreedyController(0, n_slots=4, n_bases=0, timeout=1.0)
    tasks = [Task(5), Task(6)]
    # teammate 1 claims task 5 (the oldest, which greedy would take first)
    a = c.act(make_obs(1.0, tasks, inbox=[Msg(1, 5, L.ACTIVATED, L.TYPE_TIMED, sent=0.9)]))
    assert a == L.slot_action(1), "greedy took a task a teammate announced"
    assert c.my_task == 6
    # a second robot hears both claims and keeps hearing them: it never takes either
    c2 = GreedyController(2, n_slots=4, n_bases=0, timeout=1.0)
    both = [Msg(1, 5, L.ACTIVATED, L.TYPE_TIMED), Msg(0, 6, L.ACTIVATED, L.TYPE_TIMED)]
    for k in range(30):
        t = round(1.0 + 0.1 * k, 6)
        assert c2.act(make_obs(t, tasks, inbox=both if k % 5 == 0 else [])) == 0
    # the claimer of 5 falls silent; once its claim times out task 5 is taken
    out = []
    for k in range(15):
        t = round(4.0 + 0.1 * k, 6)
        inbox = [Msg(0, 6, L.ACTIVATED, L.TYPE_TIMED)] if k % 3 == 0 else []
        out.append(c2.act(make_obs(t, tasks, inbox=inbox)))
    # last heard robot 1 at t = 3.5 (k = 25): dead after 4.5 s
    assert out[:5] == [0] * 5 and out[6:] == [L.slot_action(0)] * 9, out
    assert c2.my_task == 5


def test_greedy_tie_rule_lower_index_keeps_a_task_claimed_at_the_same_time():
    c0 = GreedyController(0, n_slots=2, n_bases=0, timeout=1.0)
    c1 = GreedyController(1, n_slots=2, n_bases=0, timeout=1.0)
    tasks = [Task(3), Task(4)]
    assert c0.act(make_obs(0.0, tasks)) == 1 and c1.act(make_obs(0.0, tasks)) == 1
    both = [Msg(0, 3, sent=0.0), Msg(1, 3, sent=0.0)]  # each hears both first messages
    assert c0.act(make_obs(0.1, tasks, inbox=both)) == 1, "robot 0 (lower index) keeps 3"
    assert c1.act(make_obs(0.1, tasks, inbox=both)) == 2, "robot 1 yields and takes 4"
    # an earlier first message beats a lower index
    d0 = GreedyController(0, n_slots=2, n_bases=0, timeout=1.0)
    d1 = GreedyController(1, n_slots=2, n_bases=0, timeout=1.0)
    d1.act(make_obs(0.0, tasks))
    d0.act(make_obs(0.1, tasks))  # robot 0 took 3 later (had not heard robot 1 yet)
    late = [Msg(1, 3, sent=0.0), Msg(0, 3, sent=0.1)]
    assert d0.act(make_obs(0.2, tasks, inbox=late)) == 2
    assert d1.act(make_obs(0.2, tasks, inbox=late)) == 1


def test_greedy_never_claims_a_task_it_heard_claimed_in_a_rollout():
    env = sched_env(loss_prob=0.2)
    pol = GreedyPolicy.from_env(env)
    ctrl = pol.controllers
    timeout = next(iter(ctrl.values())).timeout
    heard = {a: {} for a in env.possible_agents}  # agent -> sender -> (task, last arrival)
    current = dict.fromkeys(env.possible_agents)
    n_claims = [0]

    def check(obs, actions):
        for a, o in obs.items():
            t = float(o["time"][0])
            me = int(a.split("_")[1])
            for row in o["inbox"][o["inbox"][:, L.I_VALID] > 0]:
                s = int(row[L.I_SENDER])
                if s != me and row[L.I_KIND] == L.ACTIVATED:
                    subj = int(row[L.I_TASK]) if row[L.I_TYPE] != L.TYPE_RETURN else None
                    heard[a][s] = (subj, t)
            act = actions[a]
            tid = int(o["tasks"][act - 1, L.T_ID]) if 1 <= act <= ctrl[a].n_slots else None
            if tid is not None and tid != current[a]:
                n_claims[0] += 1
                live = [s for s, (j, ta) in heard[a].items() if j == tid and t - ta <= timeout]
                assert not live, f"{a} claimed task {tid} at t={t} while {live} held it"
            current[a] = tid

    m = run(env, pol, 0, check=check)
    assert n_claims[0] >= 6 and m["F_ratio"] == 100.0 and m["tasks_completed_twice"] == 0
    assert m["messages_lost"] > 0
    assert sum(len(c.yields) for c in ctrl.values()) >= 1, "no simultaneous claim resolved"


# --------------------------------------------------------------------- random


def _only_feasible(obs, actions):
    for a, act in actions.items():
        assert obs[a]["action_mask"][act] == 1, (a, act, obs[a]["action_mask"])


def test_random_only_picks_feasible_targets():
    # orchard: see test_decentralised_policies_never_touch_the_oracle (same check)
    env = small_env(max_time=120.0)
    assert run(env, RandomPolicy.from_env(env), 2, check=_only_feasible)["invalid_actions"] == 0
    if timed_tasks_v0 is not None:  # the thesis model closes feedback windows
        env = timed_tasks_v0.parallel_env("thesis-1", work_model="thesis")
        m = run(env, RandomPolicy.from_env(env), 0, check=_only_feasible)
        assert m["invalid_actions"] == 0 and m["F_ratio"] == 100.0


def test_random_prefers_non_idle_and_is_seeded():
    # small preset: 6 slots, 1 base; three tasks known, the base not allowed
    obs = make_obs(0.0, [Task(0), Task(1), Task(2)], n_slots=6, n_bases=1,
                   mask=[1, 1, 1, 1, 0, 0, 0, 0])
    picks = {RandomPolicy.from_env(_strict(small_env()), seed=s).controllers["robot_0"]
             .act(obs) for s in range(20)}
    assert picks == {1, 2, 3}
    a = RandomPolicy.from_env(_strict(small_env()), seed=7).controllers["robot_0"].act(obs)
    b = RandomPolicy.from_env(_strict(small_env()), seed=7).controllers["robot_0"].act(obs)
    assert a == b


# --------------------------------------------------------------------- information model


class _StrictUnwrapped:
    def __init__(self, config):
        object.__setattr__(self, "config", config)

    def __getattr__(self, name):
        raise AttributeError(f"decentralised policy touched env.unwrapped.{name}")


def _strict(env):
    """Only ``possible_agents``, the spaces and ``unwrapped.config``; ``oracle_state``,
    ``world``, ``state`` and anything else raise."""
    return types.SimpleNamespace(possible_agents=list(env.possible_agents),
                                 observation_space=env.observation_space,
                                 action_space=env.action_space,
                                 unwrapped=_StrictUnwrapped(env.unwrapped.config))


class _OneAgentView(dict):
    """Observations for one agent; touching another agent's entry raises."""

    def __init__(self, obs, agent):
        super().__init__({agent: obs[agent]})
        self.agent = agent


@pytest.mark.parametrize("name", DECENTRALISED)
def test_decentralised_policies_see_only_their_own_observation(name):
    """Built from an env proxy whose oracle, world and state raise; at every step the
    actions equal those of a twin policy whose controllers are called one agent at a
    time with only that agent's observation; only mask entries 1 are chosen; every
    task is completed."""
    envs = [sched_env()]
    if timed_tasks_v0 is not None:
        envs.append(timed_tasks_v0.parallel_env("thesis-1"))
    for env in envs:
        joint = BASELINES[name].from_env(_strict(env), seed=5)
        split = BASELINES[name].from_env(_strict(env), seed=5)
        assert not joint.centralised
        split.reset(seed=5)

        def check(obs, actions, split=split):
            a_split = {}
            for a in obs:  # one call per agent, with only that agent's dict
                a_split.update(split.act(_OneAgentView(obs, a)))
            assert actions == a_split, f"{name}: actions depend on teammates' observations"
            _only_feasible(obs, actions)

        m = run(env, joint, 5, check=check)
        assert m["F_ratio"] == 100.0 and m["invalid_actions"] == 0


@pytest.mark.parametrize("name", ["hungarian-oracle", "auction-centralised"])
def test_centralised_policies_are_labelled_and_need_the_whole_team(name):
    env = small_env()
    pol = make_policy(name, env)
    assert pol.centralised and ("oracle" in pol.name or "centralised" in pol.name)
    with pytest.raises(ValueError, match="oracle_state"):
        BASELINES[name].from_env(_strict(env))  # needs unwrapped.oracle_state
    obs, _ = env.reset(seed=0)
    with pytest.raises(KeyError, match="whole team"):
        pol.act({"robot_0": obs["robot_0"]})


@pytest.mark.parametrize("name", NAMES)
def test_velocity_mode_is_rejected_with_a_clear_error(name):
    env = small_env(action_mode="velocity")
    with pytest.raises(ValueError, match="task mode only"):
        make_policy(name, env)


def test_registration():
    names = register_baselines()
    register_baselines()  # idempotent
    from alliance_marl.policies.registry import list_policies
    from alliance_marl.policies.registry import make_policy as by_name

    assert {"greedy", "random", "hungarian", "hungarian-oracle", "auction",
            "auction-centralised"} <= set(names) <= set(list_policies())
    env = small_env()
    assert isinstance(by_name("hungarian", env), HungarianOraclePolicy)
    assert isinstance(by_name("auction", env), AuctionPolicy)
    assert isinstance(by_name("random", env, seed=1), RandomPolicy)
    g = by_name("greedy", env, timeout=3.0)
    assert isinstance(g, GreedyPolicy) and g.controllers["robot_1"].timeout == 3.0


# --------------------------------------------------------------------- faults


FAULT_SCHED = ((0.0, 9.0, 8.0, 10), (0.0, 15.0, 16.0, 10))


@pytest.mark.parametrize("name", NAMES)
def test_tasks_of_a_failed_robot_are_taken_over(name):
    env = small_env(n_robots=2, schedule=FAULT_SCHED, broadcast_period=(0.3, 0.25),
                    start_poses=((3.0, 8.0, 0.0), (3.0, 12.0, 0.0)),
                    faults=[{"kind": "fail", "robot": 0, "at": 4.0}], max_time=400.0)
    pol = make_policy(name, env)
    held = {}

    def check(obs, actions):
        st = env.unwrapped.oracle_state()
        if st["time"] < 4.0 and st["robot_target_kind"][0] == L.TARGET_TASK:
            held["task"] = int(st["robot_target_id"][0])

    m = run(env, pol, 0, check=check)
    assert "task" in held, "robot 0 should hold a task when it fails"
    assert m["faults"] == 1 and m["F_ratio"] == 100.0 and m["terminated"]
    assert m["tasks_completed_twice"] == 0
    assert math.isfinite(m["recovery_time_mean"]), "the orphaned task was never taken up"
    if name == "greedy":  # the survivor reclaims once robot 0's claim has timed out
        c = pol.controllers["robot_1"]
        assert any(j == held["task"] and t >= 4.0 + c.timeout - 0.05
                   for t, j in c.claims_made), c.claims_made
    if name == "auction-centralised":
        assert [(j, r) for _, j, r in pol.reauctioned] == [(held["task"], 0)]


def test_greedy_reclaims_after_a_stall_and_the_staller_resumes():
    env = small_env(n_robots=2, schedule=FAULT_SCHED, broadcast_period=(0.3, 0.25),
                    start_poses=((3.0, 8.0, 0.0), (3.0, 12.0, 0.0)),
                    faults=[{"kind": "stall", "robot": 0, "at": 4.0, "duration": 30.0}],
                    max_time=400.0)
    m = run(env, GreedyPolicy.from_env(env), 0)
    assert m["F_ratio"] == 100.0 and m["terminated"] and m["tasks_completed_twice"] == 0


# ---------------------------------------------------------------- central node failure


@pytest.mark.parametrize("name", ["hungarian-oracle", "auction-centralised"])
def test_central_node_failure_freezes_the_plans(name):
    from alliance_marl.envs import orchard_v0
    from alliance_marl.policies.registry import make_policy

    def run(**kw):
        env = orchard_v0.parallel_env("small")
        pol = make_policy(name, env, **kw)
        pol.reset(seed=0)
        obs, _ = env.reset(seed=0)
        acts = []
        while env.agents:
            a = pol.act(obs)
            acts.append(a)
            obs, *_ = env.step(a)
        return acts, env.unwrapped.metrics(), pol.record()

    ok, m_ok, _ = run()
    late, m_late, rec = run(central_fails_at=60.0)
    assert rec["central_node"] == {"host": "base 0", "fails_at": 60.0}
    steps = int(round(60.0 / 0.1))
    assert ok[:steps] == late[:steps]  # the same team until the node fails
    assert m_ok["F_ratio"] == 100.0 and m_late["F_ratio"] < 100.0
    assert m_late["tasks_completed_twice"] == 0
    # the robots still finish what they were sent to and unload it (the fallback)
    assert m_late["apples_delivered"] > 0
    _, m_dead, _ = run(central_fails_at=0.0)
    assert m_dead["tasks_completed"] == 0 and m_dead["apples_delivered"] == 0


def test_central_node_rejects_a_bad_failure_time():
    from alliance_marl.policies.baselines.central import CentralNode

    for bad in (-1.0, float("nan"), "300", True):
        with pytest.raises(ValueError, match="central_fails_at"):
            CentralNode(bad)
