"""Radio channel models and faults (model page §1.2, §1.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import orchard_v0
from alliance_marl.envs.config import RadioConfig
from alliance_marl.envs.core import radio as rd
from tests.conftest import rollout


def _blast(cfg, steps=2000, n=4, dt=0.1, xy=None, seed=0):
    radio = rd.Radio(cfg, n, 1, dt, np.random.default_rng(seed))
    xy = np.zeros((n, 2)) if xy is None else xy
    got = []
    for k in range(steps):
        radio.send(k, k * dt, np.arange(n), xy, np.zeros(n, dtype=np.int64), rd.COLLECTION,
                   rd.ACTIVATED, xy)
        rcv, msgs = radio.collect(k, np.ones(n, dtype=bool))
        got.append((k, rcv, msgs))
    return radio, got


@pytest.mark.parametrize("p", [0.1, 0.3, 0.7])
def test_bernoulli_loss_rate_within_binomial_tolerance(p):
    radio, _ = _blast(RadioConfig(loss_prob=p))
    c = radio.counts
    lost = c["messages_lost"]
    n = 2000 * 4 * 3  # links to the 3 other robots; own copies are never lost
    accounted = c["messages_delivered"] + lost
    assert n + 8000 - 16 <= accounted <= n + 8000  # the last step's deliveries are pending
    sd = math.sqrt(n * p * (1 - p))
    assert abs(lost - n * p) < 4 * sd, (lost, n * p)


def test_own_messages_are_always_heard():
    radio, got = _blast(RadioConfig(loss_prob=0.9, comm_range=0.001),
                        xy=np.arange(8.0).reshape(4, 2))
    for _k, rcv, msgs in got[1:]:
        assert sorted(rcv.tolist()) == [0, 1, 2, 3]
        assert (msgs[:, rd.F_SENDER] == rcv).all()


def test_gilbert_elliott_is_bursty():
    cfg = RadioConfig(loss_model="gilbert_elliott", ge_p_good_to_bad=0.02,
                      ge_p_bad_to_good=0.1, ge_loss_bad=1.0, ge_loss_good=0.0)
    n = 2
    radio = rd.Radio(cfg, n, 1, 0.1, np.random.default_rng(1))
    xy = np.zeros((n, 2))
    seq = []
    for k in range(20000):
        radio.send(k, k * 0.1, np.array([0]), xy[:1], np.array([0]), rd.COLLECTION,
                   rd.ACTIVATED, xy)
        rcv, _ = radio.collect(k, np.ones(n, dtype=bool))
        seq.append(1 in rcv.tolist() if k else True)
    lost = ~np.array(seq[1:])
    rate = lost.mean()
    pi_bad = 0.02 / 0.12
    assert abs(rate - pi_bad) < 0.05
    # P(loss | previous loss) far above the marginal rate: losses come in bursts
    cond = lost[1:][lost[:-1]].mean()
    assert cond > 0.8 and cond > rate + 0.5


def test_latency_and_jitter_are_respected():
    dt = 0.1
    radio = rd.Radio(RadioConfig(latency=0.5, jitter=0.3), 3, 1, dt, np.random.default_rng(0))
    xy = np.zeros((3, 2))
    delays = []
    for k in range(300):
        if k < 100:
            radio.send(k, k * dt, np.array([0]), xy[:1], np.array([0]), rd.COLLECTION,
                       rd.ACTIVATED, xy)
        rcv, msgs = radio.collect(k, np.ones(3, dtype=bool))
        for r, m in zip(rcv, msgs, strict=True):
            if r != 0:
                delays.append(k * dt - m[rd.F_TIME])
    d = np.array(delays)
    assert len(d) == 200
    assert d.min() >= 0.5 - 1e-9 and d.max() <= 0.8 + dt + 1e-9
    assert d.std() > 0.05, "jitter should spread the delays"


def test_minimum_delay_is_one_step():
    radio = rd.Radio(RadioConfig(), 2, 1, 0.1, np.random.default_rng(0))
    xy = np.zeros((2, 2))
    radio.send(5, 0.5, np.array([0]), xy[:1], np.array([3]), rd.COLLECTION, rd.ACTIVATED, xy)
    assert len(radio.collect(5, np.ones(2, dtype=bool))[0]) == 0
    rcv, msgs = radio.collect(6, np.ones(2, dtype=bool))
    assert sorted(rcv.tolist()) == [0, 1]
    assert (msgs[:, rd.F_TASK] == 3).all() and (msgs[:, rd.F_KIND] == rd.ACTIVATED).all()


def test_range_is_respected():
    xy = np.array([[0.0, 0.0], [5.0, 0.0], [20.0, 0.0]])
    radio = rd.Radio(RadioConfig(comm_range=10.0), 3, 1, 0.1, np.random.default_rng(0))
    radio.send(0, 0.0, np.array([0]), xy[:1], np.array([0]), rd.COLLECTION, rd.ACTIVATED, xy)
    rcv, _ = radio.collect(1, np.ones(3, dtype=bool))
    assert sorted(rcv.tolist()) == [0, 1]
    assert radio.counts["messages_out_of_range"] == 1


def test_receiver_radio_failure_drops_delivery():
    radio = rd.Radio(RadioConfig(), 3, 1, 0.1, np.random.default_rng(0))
    xy = np.zeros((3, 2))
    radio.send(0, 0.0, np.array([0]), xy[:1], np.array([0]), rd.COLLECTION, rd.ACTIVATED, xy)
    rcv, _ = radio.collect(1, np.array([True, False, True]))
    assert sorted(rcv.tolist()) == [0, 2]
    assert radio.counts["messages_receiver_down"] == 1  # not radio loss
    assert radio.counts["messages_lost"] == 0
    assert radio.counts["messages_delivered"] == 2


def test_a_failed_robot_is_counted_apart_from_radio_loss():
    """In a lossless orchard where one robot fails, messages to it are 'receiver down',
    never 'lost'; with loss configured too, both counters grow."""
    from alliance_marl.eval.runner import run_episode

    def run(loss):
        return run_episode("alliance", preset="small", seed=3, overrides={
            "loss_prob": loss, "faults": ({"kind": "fail", "robot": 1, "at": 20.0},)})

    m = run(0.0)
    assert m["faults"] >= 1 and m["messages_receiver_down"] > 0
    assert m["messages_lost"] == 0 and m["announcements_lost"] == 0
    m = run(0.3)
    assert m["messages_lost"] > 0 and m["messages_receiver_down"] > 0


def test_sequence_numbers_count_per_sender():
    radio = rd.Radio(RadioConfig(), 2, 1, 0.1, np.random.default_rng(0))
    xy = np.zeros((2, 2))
    radio.send(0, 0.0, np.array([0, 0, 1]), np.zeros((3, 2)), np.array([0, 1, 2]),
               rd.COLLECTION, rd.ACTIVATED, xy)
    _, msgs = radio.collect(1, np.ones(2, dtype=bool))
    by_sender = {}
    for m in msgs:
        by_sender.setdefault(int(m[rd.F_SENDER]), set()).add(int(m[rd.F_SEQ]))
    assert by_sender == {0: {0, 1}, 1: {0}}


_CHANNELS = {
    "ideal": {},
    "loss-range": {"loss_prob": 0.3, "comm_range": 6.0},
    "jitter-loss": {"loss_prob": 0.2, "latency": 0.15, "jitter": 0.4},
    "ge-per-link": {"loss_model": "gilbert_elliott", "ge_p_good_to_bad": 0.1,
                    "ge_p_bad_to_good": 0.2, "ge_loss_bad": 0.9, "comm_range": 8.0},
    "ge-global-jitter": {"loss_model": "gilbert_elliott", "ge_per_link": False,
                         "ge_p_good_to_bad": 0.1, "ge_loss_bad": 1.0, "jitter": 0.3},
}


def _traffic(radio, steps=300, burst=3, seed=1, grow=None, swap=None):
    """Random send calls (robots and two sources, several per step), random receivers
    down, one collect per step; returns everything the radio gave and its counters.
    ``swap(radio, k)`` may replace the radio mid-run (a pickled copy)."""
    rng = np.random.default_rng(seed)
    n, out = radio.n_robots, []
    for k in range(steps):
        if swap is not None:
            radio = swap(radio, k)
        xy = rng.uniform(0.0, 10.0, (n, 2))
        for _ in range(int(rng.integers(0, burst + 1))):
            m = int(rng.integers(1, 2 * n + 1)) if grow is None or k != grow else 400
            snd = rng.integers(0, radio.n_nodes, m)
            radio.send(k, k * 0.1, snd, rng.uniform(0.0, 10.0, (m, 2)), rng.integers(0, 9, m),
                       rd.COLLECTION, rng.integers(0, 3, m), xy)
        up = rng.random(n) > 0.2
        rcv, msgs = radio.collect(k, up if k % 3 else None)
        out.append((rcv.tolist(), msgs.tolist()))
    return out, radio.counts, radio.rng.random()


def _radio(kw, compiled=True, n=4):
    return rd.Radio(RadioConfig(**kw), n, 2, 0.1, np.random.default_rng(7), compiled=compiled)


@pytest.mark.parametrize("kw", list(_CHANNELS.values()), ids=list(_CHANNELS))
def test_the_compiled_radio_equals_its_python_functions(kw):
    """``compiled=False`` (an env's ``kernels="python"``) runs the same functions as
    plain Python: the same deliveries, counters and generator state."""
    a, b = _traffic(_radio(kw)), _traffic(_radio(kw, compiled=False))
    assert a == b
    counts = a[1]
    assert counts["messages_delivered"] > 0 and counts["messages_receiver_down"] > 0
    if kw:  # the channel did lose or delay what is checked
        assert counts["messages_lost"] + counts["announcements_out_of_range"] > 0


@pytest.mark.parametrize("kw", list(_CHANNELS.values()), ids=list(_CHANNELS))
def test_a_ring_that_grows_in_flight_or_is_pickled_keeps_its_messages(kw):
    import pickle

    ref = _traffic(_radio(kw))
    small = _radio(kw)
    cap0 = small.capacity
    grown = _traffic(small, grow=150)  # one send call of 400 messages at step 150
    assert small.capacity > cap0
    big = _radio(kw)
    big.reserve(5000)
    assert _traffic(big, grow=150) == grown
    copied = _traffic(_radio(kw), swap=lambda r, k: pickle.loads(pickle.dumps(r))
                      if k % 50 == 7 else r)
    assert copied == ref
    assert ref != grown  # the grown run did send more


def test_bind_moves_the_counters_and_ring_ends_into_the_given_row():
    """:meth:`Radio.bind`: the counters, head and tail move to the given row, values
    kept, and later sends count there."""
    radio = _radio({})
    radio.send(0, 0.0, np.array([0, 5]), None, np.array([1, 2]), rd.COLLECTION, rd.ANNOUNCE,
               None)
    row = np.zeros(rd.N_RI + 3, dtype=np.int64)
    radio.bind(row)
    assert row[rd.RI_MSG_SENT] == 1 and row[rd.RI_ANN_SENT] == 1 and row[rd.RI_TAIL] == 2
    rcv, _ = radio.collect(1, None)
    assert len(rcv) == 8 and radio.counts["messages_delivered"] == 4
    assert row[rd.RI_MSG_DELIVERED] == 4 and row[rd.RI_HEAD] == 2


# ---------------------------------------------------------------------- env level


def _idle(env):
    return lambda o: dict.fromkeys(env.agents, 0)


def test_late_joiner_learns_old_tasks_through_beacons():
    env = orchard_v0.parallel_env("small", n_robots=2, beacon_period=2.0, max_time=100.0,
                                  schedule=((0.0, 12.0, 8.0, 10), (1.0, 15.0, 12.0, 10)),
                                  faults=[{"kind": "join", "robot": 1, "at": 20.0}])
    hist = rollout(env, _idle(env), 300)
    status = [int(h["robot_1"]["self"][L.S_STATUS]) for h in hist]
    assert status[0] == L.STATUS_NOT_DEPLOYED and status[-1] == L.STATUS_ACTIVE
    known_at_join = [int(h["robot_1"]["tasks"][:, L.T_VALID].sum()) for h in hist[195:201]]
    assert known_at_join[0] == 0, "before joining it hears nothing"
    later = hist[200 + 25]["robot_1"]
    assert sorted(later["tasks"][later["tasks"][:, L.T_VALID] > 0, L.T_ID].tolist()) == [0, 1]
    assert hist[150]["robot_1"]["action_mask"].sum() == 1, "not deployed: only idle"


def test_failed_robot_never_moves_or_sends_and_its_load_is_stranded():
    # robot 0 loads a basket, then fails; robot 1 does nothing
    env = orchard_v0.parallel_env("small", n_robots=2, max_time=200.0, broadcast_period=0.3,
                                  schedule=((0.0, 9.0, 8.0, 10), (0.0, 15.0, 8.0, 12)),
                                  start_poses=((7.5, 7.5, 0.0), (3.0, 12.0, 0.0)),
                                  faults=[{"kind": "fail", "robot": 0, "after_tasks": 1}])

    def policy(o):
        r = o["robot_0"]
        ids = r["tasks"][:, L.T_ID]
        valid = r["tasks"][:, L.T_VALID] > 0
        k = np.flatnonzero(valid & (ids == 0))
        return {"robot_0": L.slot_action(int(k[0])) if len(k) else 0, "robot_1": 0}

    obs, _ = env.reset(seed=0)
    fail_step, pose_at_fail, sent_at_fail = None, None, None
    for step in range(1500):
        if not env.agents:
            break
        obs, _, _, _, infos = env.step(policy(obs))
        m = env.unwrapped.metrics()
        st = obs["robot_0"]["self"]
        if fail_step is None and st[L.S_STATUS] == L.STATUS_FAILED:
            fail_step, pose_at_fail, sent_at_fail = step, st[:3].copy(), m["messages_sent"]
            assert infos["robot_0"]["faults"][0]["kind"] == "fail"
        if fail_step is not None:
            np.testing.assert_array_equal(st[:3], pose_at_fail)
            assert m["messages_sent"] == sent_at_fail, "a failed robot sends nothing"
            assert obs["robot_0"]["action_mask"].sum() == 1
    assert fail_step is not None
    m = env.unwrapped.metrics()
    assert m["apples_stranded"] == 10
    total = m["apples_waiting"] + m["apples_on_board"] + m["apples_delivered"] + \
        m["apples_stranded"]
    assert total == m["apples_published"] == 22
    assert m["faults"] == 1


def test_radio_fault_silences_a_working_robot():
    env = orchard_v0.parallel_env("small", n_robots=2, max_time=60.0, broadcast_period=0.2,
                                  schedule=((0.0, 21.0, 16.0, 10),),
                                  faults=[{"kind": "radio", "robot": 0, "at": 5.0,
                                           "duration": 10.0}])

    def policy(o):
        return {"robot_0": 1 if o["robot_0"]["tasks"][0, L.T_VALID] else 0, "robot_1": 0}

    hist = rollout(env, policy, 400)
    heard = [int((h["robot_1"]["inbox"][:, L.I_VALID] > 0).sum()) for h in hist]
    assert sum(heard[10:45]) > 0
    assert sum(heard[55:148]) == 0, "radio down: robot 1 hears nothing from robot 0"
    assert sum(heard[160:250]) > 0, "radio restored"


def test_stall_and_slowdown():
    env = orchard_v0.parallel_env("small", n_robots=1, max_time=60.0, action_mode="velocity",
                                  schedule=((0.0, 21.0, 16.0, 10),),
                                  start_poses=((2.0, 17.0, 0.0),),
                                  faults=[{"kind": "stall", "robot": 0, "at": 1.0,
                                           "duration": 2.0},
                                          {"kind": "slow", "robot": 0, "at": 4.0,
                                           "factor": 0.5}])
    go = {"target": 0, "twist": np.array([1.0, 0.0], dtype=np.float32)}
    hist = rollout(env, lambda o: {"robot_0": go}, 60)
    x = np.array([h["robot_0"]["self"][L.S_X] for h in hist])
    v = np.diff(x) / 0.1
    assert v[2:9].max() == pytest.approx(1.0, abs=1e-4)
    assert np.abs(v[11:29]).max() == 0.0, "stalled"
    assert v[45:58].max() == pytest.approx(0.5, abs=1e-4), "slowed to half speed"


def test_random_faults_from_mttf_are_reproducible():
    kw = dict(n_robots=3, mttf=100.0, max_time=300.0)
    logs = []
    for _ in range(2):
        env = orchard_v0.parallel_env("small", **kw)
        rollout(env, _idle(env), 3000, seed=5)
        logs.append(env.unwrapped.metrics()["faults"])
    assert logs[0] == logs[1] and logs[0] >= 1


def test_faults_next_is_the_first_step_with_something_to_do():
    """``Faults.next_t`` / ``next_after``: every step before them returns nothing (and
    draws nothing); the step at them fires."""
    from alliance_marl.envs.config import FaultConfig
    from alliance_marl.envs.core.faults import NO_AFTER, Faults

    cfg = FaultConfig(events=({"kind": "stall", "robot": 0, "at": 2.0, "duration": 3.0},
                              {"kind": "fail", "robot": 1, "after_tasks": 4}), mttf=50.0,
                      mttr=5.0)
    f = Faults(cfg, 3, np.random.default_rng(1))
    assert f.next_t == min(2.0, float(f.next_random.min())) and f.next_after == 4
    fired = []
    for k in range(1, 2000):
        t = round(k * 0.1, 9)
        done = 4 if t > 10.0 else 0
        due = not (t + 1e-9 < f.next_t and done < f.next_after)
        state = f.rng.bit_generator.state
        recs = f.step(t, done)
        if not due:
            assert recs == [] and f.rng.bit_generator.state == state, t
        fired += recs
    sched = [(r.kind, r.robot, r.time) for r in fired if r.source == "schedule"]
    assert sched[:3] == [("stall", 0, 2.0), ("stall_end", 0, 5.0), ("fail", 1, 10.1)]
    assert sum(r.source == "random" for r in fired) >= 2
    assert Faults(FaultConfig(), 2, np.random.default_rng(0)).next_after == NO_AFTER
