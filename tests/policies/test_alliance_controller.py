"""AllianceController: observation -> action mapping, busy handling, attempt records."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs.obs_layout import (
    FINISHED,
    PHASE_COLLECTING,
    PHASE_LOAD_DONE,
    PHASE_LOADING,
    PHASE_UNLOAD_DONE,
    PHASE_WORKING,
    STATUS_STALLED,
    TYPE_COLLECTION,
    TYPE_TIMED,
)

from .policy_fakes import Msg, Task, make_controller, make_obs, times


def test_targets_follow_slots_and_bases_even_with_gaps():
    # slots 0 and 2 hold tasks 7 and 9; slot 1 empty; 2 bases -> targets 4 and 5
    c = make_controller(n_slots=3, n_bases=2, delta_fast=100.0)
    tasks = [Task(7, slot=0), Task(9, slot=2)]
    mask = [1, 0, 0, 1, 0, 0]  # only task 9 (target 3) is applicable
    acts = [c.act(make_obs(t, tasks, n_slots=3, n_bases=2, mask=mask)) for t in times(10)]
    assert acts[:9] == [0] * 9 and acts[9] == 3
    assert c.active_key == (TYPE_COLLECTION, 9)
    c = make_controller(n_slots=3, n_bases=2, delta_fast=100.0)
    mask = [1, 0, 0, 0, 0, 1]  # only base 1 (1 + 3 + 1 = 5)
    acts = [c.act(make_obs(t, tasks, n_slots=3, n_bases=2, mask=mask)) for t in times(10)]
    assert acts[9] == 5 and c.active_key == (1, 1)


def test_slot_shift_keeps_the_active_task_not_the_slot():
    c = make_controller(n_slots=3, delta_fast=100.0, tie_break="lowest_id")
    for t in times(10):
        a = c.act(make_obs(t, [4, 8], n_slots=3))
    assert a == 1 and c.active_key == (TYPE_TIMED, 4)
    # task 2 (older id) appears in slot 0: task 4 moves to slot 1
    assert c.act(make_obs(1.0, [2, 4, 8], n_slots=3)) == 2
    assert c.motivation.motivation((TYPE_TIMED, 2)) == 0.0  # suppressed while 4 is active


def test_busy_loading_holds_the_set_then_own_finished_closes_it():
    c = make_controller(n_slots=2, n_bases=1, delta_fast=100.0, lam=1.5, phi=90.0)
    task = [Task(7, dx=3.0)]
    for t in times(10):
        a = c.act(make_obs(t, task, n_slots=2, n_bases=1, mask=[1, 1, 0, 0]))
    assert a == 1
    # loading for 3 s (> lambda): mask says idle only, a teammate's first message arrives
    for t in times(30, start=10):
        inbox = [Msg(1, 7, type=TYPE_COLLECTION)] if t == 1.5 else []
        a = c.act(make_obs(t, task, n_slots=2, n_bases=1, mask=[1, 0, 0, 0],
                           phase=PHASE_LOADING, inbox=inbox))
        assert a == 1, t
    assert c.active_key == (TYPE_COLLECTION, 7)
    # load done: the task is gone from the list; own FINISHED arrives one step later
    assert c.act(make_obs(4.0, [], n_slots=2, n_bases=1, mask=[1, 0, 0, 0],
                          phase=PHASE_LOAD_DONE)) == 0
    fin = Msg(0, 7, kind=FINISHED, type=TYPE_COLLECTION, sent=3.9)
    c.act(make_obs(4.1, [], n_slots=2, n_bases=1, mask=[1, 0, 0, 0], inbox=[fin]))
    (att,) = c.params.attempts.closed(robot=0)
    assert (att.key, att.start, att.end, att.outcome) == ((TYPE_COLLECTION, 7), 0.9, 3.9,
                                                          "finished")
    assert c.motivation.counts["finished"] == 1


def test_idle_only_mask_after_finishing_drops_the_claim_unless_held():
    # orchard UNLOAD_DONE: load 0, base no longer applicable -> the return set ends
    for hold, expected in ((False, 0), (True, 3)):
        c = make_controller(n_slots=2, n_bases=1, delta_fast=100.0, hold_on_idle_mask=hold)
        for t in times(10):
            a = c.act(make_obs(t, [], n_slots=2, n_bases=1, mask=[1, 0, 0, 1]))
        assert a == 3
        assert c.act(make_obs(1.0, [], n_slots=2, n_bases=1, mask=[1, 0, 0, 0],
                              phase=PHASE_UNLOAD_DONE)) == expected
    # timed tasks (thesis model): the feedback window resets the motivation (model page §5)
    c = make_controller(n_slots=2, delta_fast=100.0)
    for t in times(10):
        c.act(make_obs(t, [3], n_slots=2, phase=PHASE_WORKING))
    assert c.act(make_obs(1.0, [3], n_slots=2, mask=[1, 0, 0], phase=PHASE_WORKING)) == 0
    assert c.trace[-1]["event"] == "infeasible" and c.trace[-1]["m"][(TYPE_TIMED, 3)] == 0.0
    acts = [c.act(make_obs(t, [3], n_slots=2, phase=PHASE_WORKING)) for t in times(10, 11)]
    assert acts == [0] * 9 + [1]  # regrows from 0: ten more steps
    c.act(make_obs(3.5, [3], n_slots=2))
    att = c.params.attempts.closed(robot=0)
    assert [(a.start, a.end, a.outcome) for a in att] == [(0.9, 1.0, "infeasible")]


def test_stalled_robot_drops_its_task():
    c = make_controller(n_slots=2, n_bases=1, delta_fast=100.0)
    for t in times(10):
        c.act(make_obs(t, [7], n_slots=2, n_bases=1))
    assert c.act(make_obs(1.0, [7], n_slots=2, n_bases=1, mask=[1, 0, 0, 0],
                          status=STATUS_STALLED, phase=PHASE_COLLECTING)) == 0


def test_teammate_attempts_are_monitored():
    c = make_controller(tau=1.0, delta_fast=10.0)
    for t in times(60):
        inbox = []
        if 0.5 - 1e-9 <= t <= 2.0 + 1e-9 and round(t * 10) % 3 == 2:
            inbox.append(Msg(1, 5))  # 0.5, 0.8, ..., 2.0 (sent one step earlier)
        if abs(t - 2.3) < 1e-9:
            inbox.append(Msg(1, 5, kind=FINISHED, sent=2.2))
        if abs(t - 1.0) < 1e-9:
            inbox.append(Msg(2, 5))  # once, then silent
        c.act(make_obs(t, [5], inbox=inbox))
    log = c.params.attempts
    (a1,) = log.closed(robot=1)
    assert (a1.start, a1.end, a1.outcome) == (0.4, 2.2, "finished")
    (a2,) = log.closed(robot=2)
    assert (a2.outcome, a2.start, a2.end) == ("silent", 0.9, 0.9)
    assert log.durations(robot=1).tolist() == pytest.approx([1.8])


def test_velocity_mode_twist_towards_goal_avoid_and_busy():
    c = make_controller(n_slots=2, n_bases=1, delta_fast=100.0, action_mode="velocity")
    ahead = [Task(7, dx=5.0, dy=0.0)]
    for t in times(10):
        a = c.act(make_obs(t, ahead, n_slots=2, n_bases=1, mask=[1, 1, 0, 0]))
    assert a["target"] == 1 and a["twist"].dtype == np.float32 and a["twist"].shape == (2,)
    assert a["twist"].tolist() == pytest.approx([1.0, 0.0])
    a = c.act(make_obs(1.0, [Task(7, dx=0.0, dy=5.0)], n_slots=2, n_bases=1))
    assert a["twist"].tolist() == pytest.approx([0.2, 1.0])  # heading error pi/2 > 0.6: arc
    blocked = [1.0, 3.0, 0.2, 3.0, 3.0]  # rays right to left: centre sees a tree, left clearer
    a = c.act(make_obs(1.1, ahead, n_slots=2, n_bases=1, proximity=blocked))
    assert a["twist"].tolist() == pytest.approx([0.15, 1.0])
    a = c.act(make_obs(1.2, ahead, n_slots=2, n_bases=1, phase=PHASE_LOADING, mask=[1, 0, 0, 0]))
    assert a["target"] == 1 and a["twist"].tolist() == [0.0, 0.0]
    idle = make_controller(n_slots=2, n_bases=1, action_mode="velocity").act(
        make_obs(0.0, [], n_slots=2, n_bases=1))
    assert idle["target"] == 0 and idle["twist"].tolist() == [0.0, 0.0]


def test_float32_time_is_snapped_to_the_step_grid():
    c = make_controller(delta_fast=100.0)
    t0 = 1234.5  # float32 cannot hold 1234.5 + k * 0.1 exactly
    acts = [c.act(make_obs(float(np.float32(t0 + k * 0.1)), [5])) for k in range(10)]
    assert acts.index(1) == 9
    assert c.params.attempts.open_attempts()[0].start == pytest.approx(1235.4, abs=1e-9)
