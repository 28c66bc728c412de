"""Task rules (model page §1.1) on tiny layouts, through the public constructor only."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import orchard_v0
from tests.conftest import rollout

# 'small' layout: trees at x = 6, 9, ..., 21 on rows y = 6, 10, 14; alley centres at
# y = 4, 8, 12, 16; one base at (1.5, 10).


def make(**kw):
    base = dict(max_time=300.0, broadcast_period=0.3)
    base.update(kw)
    return orchard_v0.parallel_env("small", **base)


def run(env, policy, steps, seed=0):
    """(last observations, every observation) of :func:`tests.conftest.rollout`."""
    history = rollout(env, policy, steps, seed)
    return history[-1], history


def slot_of(o, task_id):
    ids = o["tasks"][:, L.T_ID]
    valid = o["tasks"][:, L.T_VALID] > 0
    hit = np.flatnonzero(valid & (ids == task_id))
    return int(hit[0]) if len(hit) else None


def claim(o, task_id):
    k = slot_of(o, task_id)
    return 0 if k is None else L.slot_action(k)


def test_only_the_claimant_loads():
    env = make(n_robots=2, schedule=((0.0, 12.0, 8.0, 10),),
               start_poses=((3.0, 7.5, 0.0), (12.0, 8.6, 0.0)))
    obs, hist = run(env, lambda o: {"robot_0": claim(o["robot_0"], 0), "robot_1": 0}, 400)
    loads = [(h["robot_0"]["self"][L.S_LOAD], h["robot_1"]["self"][L.S_LOAD]) for h in hist]
    assert max(l1 for _, l1 in loads) == 0, "a robot standing at the pickup must not load"
    assert loads[-1][0] == 10
    assert env.unwrapped.metrics()["tasks_completed"] == 1


def test_passing_robot_claiming_another_task_does_not_load():
    env = make(n_robots=2, schedule=((0.0, 12.0, 8.0, 10), (0.0, 18.0, 8.0, 12)),
               start_poses=((3.0, 7.5, 0.0), (4.0, 8.5, 0.0)))
    obs, hist = run(env, lambda o: {"robot_0": claim(o["robot_0"], 0),
                                    "robot_1": claim(o["robot_1"], 1)}, 600)
    m = env.unwrapped.metrics()
    assert m["tasks_completed"] == 2
    assert hist[-1]["robot_0"]["self"][L.S_LOAD] == 10
    assert hist[-1]["robot_1"]["self"][L.S_LOAD] == 12


def test_no_partial_load_and_mask_is_capacity_feedback():
    env = make(n_robots=1, capacity=30, threshold=11, amount_max=20,
               schedule=((0.0, 9.0, 8.0, 20), (0.0, 15.0, 8.0, 20)),
               start_poses=((3.0, 7.5, 0.0),))
    def policy(o):
        r = o["robot_0"]
        if r["self"][L.S_LOAD] == 0:
            return {"robot_0": claim(r, 0)}
        return {"robot_0": claim(r, 1)}  # does not fit: masked out

    obs, hist = run(env, policy, 600)
    last = hist[-1]["robot_0"]
    assert last["self"][L.S_LOAD] == 20, "the second basket (20) must not load into 10 free"
    k = slot_of(last, 1)
    assert k is not None and last["action_mask"][L.slot_action(k)] == 0
    m = env.unwrapped.metrics()
    assert m["invalid_actions"] > 0
    assert m["apples_waiting"] == 20 and m["tasks_completed"] == 1


def test_threshold_gates_return_and_unload_zeroes_load():
    env = make(n_robots=1, capacity=40, threshold=15, amount_min=10, amount_max=10,
               schedule=((0.0, 9.0, 8.0, 10), (0.0, 12.0, 8.0, 10)),
               start_poses=((3.0, 7.5, 0.0),))
    base = L.base_action(env.config.n_task_slots, 0)
    seen_masks = []

    def policy(o):
        r = o["robot_0"]
        load = r["self"][L.S_LOAD]
        seen_masks.append((load, int(r["action_mask"][base]), int(r["self"][L.S_PHASE])))
        if load >= 15:
            return {"robot_0": base}
        for j in (0, 1):
            if slot_of(r, j) is not None:
                return {"robot_0": claim(r, j)}
        return {"robot_0": base}

    obs, hist = run(env, policy, 1500)
    m = env.unwrapped.metrics()
    assert m["apples_delivered"] == 20 and m["apples_on_board"] == 0
    assert all(mask == 0 for load, mask, ph in seen_masks if 0 < load < 15
               and ph not in (L.PHASE_LOADING, L.PHASE_UNLOADING)), \
        "below the threshold the base is masked out (before the end of work)"
    assert any(mask == 1 for load, mask, _ in seen_masks if load >= 15)
    assert any(ph == L.PHASE_UNLOADING for _, _, ph in seen_masks)
    assert not env.agents, "all work done and delivered: the episode terminates"


def test_loading_takes_load_time_and_cannot_be_interrupted():
    env = make(n_robots=1, load_time=4.0, schedule=((0.0, 9.0, 8.0, 10),),
               start_poses=((7.5, 7.5, 0.0),))
    phases = []

    def policy(o):
        r = o["robot_0"]
        phases.append(int(r["self"][L.S_PHASE]))
        # try to abandon the task while loading: ignored
        return {"robot_0": 0 if L.PHASE_LOADING in phases else claim(r, 0)}

    run(env, policy, 200)
    n_loading = phases.count(L.PHASE_LOADING)
    assert n_loading == pytest.approx(4.0 / 0.1, abs=1)
    assert env.unwrapped.metrics()["tasks_completed"] == 1


def test_collisions_are_prevented_and_counted():
    env = make(n_robots=2, action_mode="velocity", schedule=((0.0, 12.0, 8.0, 10),),
               start_poses=((4.0, 6.0, 0.0), (4.0, 12.0, 0.0)))
    go = {"target": 0, "twist": np.array([1.0, 0.0], dtype=np.float32)}
    obs, hist = run(env, lambda o: {"robot_0": go, "robot_1": {"target": 0, "twist":
                    np.zeros(2, dtype=np.float32)}}, 100)
    x = [h["robot_0"]["self"][L.S_X] for h in hist]
    lim = 6.0 - (env.config.tree_radius + env.config.robot_radius)
    assert max(x) <= lim + 1e-6, "robot must stop at the tree"
    assert max(x) > lim - 0.11, "robot should reach the tree"
    m = env.unwrapped.metrics()
    assert m["collisions_tree"] == 1, "one sustained contact is one collision event"


def test_robots_never_interpenetrate_head_on():
    env = make(n_robots=2, action_mode="velocity", schedule=((0.0, 12.0, 8.0, 10),),
               start_poses=((2.0, 17.0, 0.0), (8.0, 17.0, np.pi)))
    go = {"target": 0, "twist": np.array([1.0, 0.0], dtype=np.float32)}
    obs, hist = run(env, lambda o: {"robot_0": go, "robot_1": go}, 100)
    d = [np.hypot(h["robot_0"]["self"][L.S_X] - h["robot_1"]["self"][L.S_X],
                  h["robot_0"]["self"][L.S_Y] - h["robot_1"]["self"][L.S_Y]) for h in hist]
    assert min(d) >= 2 * env.config.robot_radius - 1e-6
    assert env.unwrapped.metrics()["collisions_robot"] >= 1


def test_robot_finding_its_task_gone_forgets_it():
    env = make(n_robots=2, schedule=((0.0, 9.0, 8.0, 10),),
               start_poses=((8.0, 7.5, 0.0), (3.0, 8.5, 0.0)))
    obs, hist = run(env, lambda o: {"robot_0": claim(o["robot_0"], 0),
                                    "robot_1": claim(o["robot_1"], 0)}, 300, seed=1)
    assert env.unwrapped.metrics()["tasks_completed"] == 1
    assert env.unwrapped.metrics()["tasks_completed_twice"] == 0
    assert hist[-1]["robot_1"]["self"][L.S_LOAD] == 0
    assert slot_of(hist[-1]["robot_1"], 0) is None
