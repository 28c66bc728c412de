"""ALLIANCE missions over 20 seeds: the surviving team completes every task, once,
with no faults, with a robot failing mid-mission, with 30 % Bernoulli loss and with a
robot joining late (model page §1.3, §2)."""

from __future__ import annotations

import pytest

from alliance_marl.eval.sweep import run_jobs

SEEDS = range(20)
# the 'small' orchard with one basket per picker keeps 80 missions affordable
ORCHARD = {"baskets_per_picker": 1}
CONDITIONS = {
    "no-faults": ({}, {}),
    "one-fails": ({"faults": [{"kind": "fail", "robot": 1, "at": 40.0}]},
                  {"faults": [{"kind": "fail", "robot": 2, "after_tasks": 10}]}),
    "loss-30": ({"loss_prob": 0.3}, {"loss_prob": 0.3}),
    "joins-late": ({"faults": [{"kind": "join", "robot": 1, "at": 30.0}]},
                   {"faults": [{"kind": "join", "robot": 2, "after_tasks": 10}]}),
}


def _jobs(env_id, preset, overrides):
    return [{"experiment": "alliance-missions", "condition": "c", "policy": "alliance",
             "seed": s, "env_id": env_id, "preset": preset, "overrides": overrides,
             "columns": {}} for s in SEEDS]


def _check(rows, where):
    for r in rows:
        assert r["F_ratio"] == 100.0, f"{where} seed {r['seed']}: F_ratio {r['F_ratio']}"
        assert r["tasks_completed_twice"] == 0, f"{where} seed {r['seed']}"


@pytest.mark.slow
@pytest.mark.parametrize("condition", sorted(CONDITIONS))
def test_orchard_missions_complete(condition):
    ov = {**ORCHARD, **CONDITIONS[condition][0]}
    rows = run_jobs(_jobs("orchard_v0", "small", ov), workers=2)
    _check(rows, f"orchard small {condition}")
    for r in rows:
        total = (r["apples_waiting"] + r["apples_on_board"] + r["apples_delivered"]
                 + r["apples_stranded"])
        assert total == r["apples_published"]
    if condition == "one-fails":
        assert all(r["faults"] == 1 for r in rows)


@pytest.mark.parametrize("condition", sorted(CONDITIONS))
def test_timed_missions_complete(condition):
    rows = run_jobs(_jobs("timed_tasks_v0", "thesis-1", CONDITIONS[condition][1]), workers=2)
    _check(rows, f"timed thesis-1 {condition}")


def test_timed_missions_complete_under_the_thesis_work_model():
    rows = run_jobs(_jobs("timed_tasks_v0", "thesis-1", {"work_model": "thesis"}), workers=2)
    _check(rows, "timed thesis-1 thesis model")
