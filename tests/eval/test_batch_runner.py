"""Episodes of one env config run as one vector env (``run_job_group``; the runner's
``batch``): the rows equal those of the episodes run alone, but for ``wall_time``."""

from __future__ import annotations

import csv
import dataclasses
import os

import pytest

from alliance_marl.envs.factory import env_module, make_env
from alliance_marl.envs.vector import make_vector_env
from alliance_marl.eval.report import run_experiments
from alliance_marl.policies.batched import BatchedTeamPolicy
from alliance_marl.policies.rollout import env_key, group_key, run_job, run_job_group
from alliance_marl.util.jobs import JobsFailed, _groups, run_jobs
from tests.eval.test_durable import TINY, WALL


def _jobs(env_id, preset, overrides, policies, seeds, times=False):
    return [{"experiment": "x", "condition": "c", "policy": p, "policy_name": p, "seed": s,
             "env_id": env_id, "preset": preset, "overrides": dict(overrides),
             "columns": {"k": 1}, "policy_kwargs": {}, "completion_times": times}
            for p in policies for s in seeds]


def _strip(row):
    return {k: v for k, v in row.items() if k not in WALL}


@pytest.mark.parametrize("env_id,preset,overrides,policies,fast", [
    ("timed_tasks_v0", "thesis-1", {"n_robots": 3}, ("alliance", "greedy"), True),
    ("orchard_v0", "small", {"max_time": 90.0}, ("alliance", "greedy", "random"), True),
    ("orchard_v0", "small", {"max_time": 90.0, "loss_prob": 0.3, "faults": (
        {"kind": "fail", "robot": 0, "at": 30.0},)}, ("alliance", "greedy"), True),
    ("orchard_v0", "small", {"max_time": 90.0, "loss_prob": 0.2, "jitter": 0.3},
     ("alliance",), True),
    ("orchard_v0", "small", {"max_time": 90.0, "loss_model": "gilbert_elliott"},
     ("alliance",), True),
    ("orchard_v0", "small", {"max_time": 90.0, "schedule": [[5.0, 3.0, 3.0, 10]]},
     ("alliance",), False),
], ids=["timed", "orchard", "orchard-lossy-faults", "orchard-jitter",
        "orchard-gilbert-elliott", "orchard-schedule"])
def test_a_group_gives_the_rows_of_its_episodes_alone(env_id, preset, overrides, policies,
                                                      fast, monkeypatch):
    jobs = _jobs(env_id, preset, overrides, policies, (3, 4, 5), times=True)
    venv = make_vector_env(env_module(env_id), len(jobs), preset, None, None, "next_step",
                           overrides)
    assert venv.fast_path is fast
    alone = [run_job(j) for j in jobs]
    calls = []
    act = BatchedTeamPolicy.act
    monkeypatch.setattr(BatchedTeamPolicy, "act",
                        lambda self, *a, **k: calls.append(1) or act(self, *a, **k))
    together = run_job_group(jobs)
    assert bool(calls) is fast  # the group ran batched, or fell back to one by one
    assert [list(r) for r in together] == [list(r) for r in alone]  # same keys, same order
    assert repr([_strip(r) for r in together]) == repr([_strip(r) for r in alone])
    metrics = {repr({k: v for k, v in _strip(r).items() if k not in ("seed", "policy")})
               for r in together}
    assert len(metrics) > len(policies)  # the seeds' episodes differ
    assert all(r["wall_time"] > 0 for r in together)


def test_a_group_has_one_env_config():
    jobs = (_jobs("timed_tasks_v0", "thesis-1", {}, ("alliance",), (0,))
            + _jobs("timed_tasks_v0", "thesis-1", {"kernels": "python"}, ("alliance",), (0,)))
    assert env_key(jobs[0]) != env_key(jobs[1])
    # uncompiled kernels are out of the batch step's scope: their jobs run alone
    assert group_key(jobs[0]) == env_key(jobs[0]) and group_key(jobs[1]) is None
    with pytest.raises(ValueError, match="2 env configs"):
        run_job_group(jobs)


def _tag(job):
    return {"seed": job["seed"], "g": job["g"]}


def _tag_group(jobs):
    if any(j.get("boom") for j in jobs):
        raise RuntimeError("boom")
    n = len(jobs)
    return [{"seed": j["seed"], "g": j["g"], "size": n} for j in jobs]


def _short_group(jobs):
    return _tag_group(jobs)[:-1]


def test_groups_split_each_key_evenly():
    jobs = [{"g": s % 2} for s in range(7)]
    todo = list(range(7))

    def key(j):
        return j["g"]

    # even jobs 0 2 4 6, odd 1 3 5, by first appearance; at most 3 per chunk
    assert _groups(jobs, todo, key, 3) == [[0, 2], [4, 6], [1, 3, 5]]
    # as many groups as workers or more: as they are
    assert _groups(jobs, todo, key, 3, 1, 2) == [[0, 2], [4, 6], [1, 3, 5]]
    assert _groups(jobs, todo, key, 64, 1, 2) == [[0, 2, 4, 6], [1, 3, 5]]
    # fewer: a key's chunks hold at most a workers-th of its jobs
    assert _groups(jobs, todo, key, 64, 1, 3) == [[0, 2], [4, 6], [1], [3], [5]]
    assert _groups([{"g": 0}] * 8, list(range(8)), key, 64, 1, 2) == [[0, 1, 2, 3],
                                                                       [4, 5, 6, 7]]
    # chunks smaller than group_min and None keys: one job each
    assert _groups(jobs, todo, key, 3, 3) == [[0], [2], [4], [6], [1, 3, 5]]
    assert _groups(jobs, todo, lambda j: j["g"] or None, 3) == [[0], [1, 3, 5], [2], [4],
                                                                [6]]
    assert _groups(jobs, [1, 3, 6], key, 3) == [[1, 3], [6]]  # only the jobs to run


@pytest.mark.parametrize("workers", [1, 2])
def test_run_jobs_groups_by_key(workers):
    jobs = [{"seed": s, "g": s % 2} for s in range(8)]
    seen = []
    rows = run_jobs(jobs, _tag, workers=workers, group=lambda j: j["g"], group_fn=_tag_group,
                    group_min=2, on_row=lambda i, r: seen.append(i), skip={2: {"seed": 2}})
    assert [r["seed"] for r in rows] == list(range(8))  # job order
    assert sorted(seen) == [0, 1, 3, 4, 5, 6, 7]  # every job once; the skipped one not run
    assert rows[2] == {"seed": 2}
    # even seeds 0, 4, 6 (2 skipped) and odd 1, 3, 5, 7
    assert [r["size"] for i, r in enumerate(rows) if i != 2] == [3, 4, 4, 3, 4, 3, 4]
    # a job alone runs through fn (its row has no "size")
    rows = run_jobs(jobs, _tag, workers=workers, group=lambda j: j["g"] or None,
                    group_fn=_tag_group, group_min=2)
    assert [r.get("size", "fn") for r in rows] == ["fn", 4] * 4
    # one key: split so that each worker gets a group
    rows = run_jobs([{"seed": s, "g": 0} for s in range(8)], _tag, workers=workers,
                    group=lambda j: j["g"], group_fn=_tag_group)
    assert [r["size"] for r in rows] == [8 // workers] * 8
    if workers == 2:  # the pool reports every job of a group that failed
        jobs[3]["boom"] = True
        for group_fn in (_tag_group, _short_group):  # raises; returns a row too few
            with pytest.raises(JobsFailed) as exc:
                run_jobs(jobs, _tag, workers=2, group=lambda j: j["g"], group_fn=group_fn,
                         group_min=2)
            failed = [1, 3, 5, 7] if group_fn is _tag_group else list(range(8))
            assert sorted(exc.value.failures) == failed
            assert [r is None for r in exc.value.rows] == [i in failed for i in range(8)]


def _odd(job):
    return job["g"]


def test_group_options_are_checked():
    with pytest.raises(ValueError, match="group_fn"):
        run_jobs([{"seed": 0, "g": 0}], _tag, group=_odd)
    with pytest.raises(ValueError, match="group_size"):
        run_jobs([{"seed": 0, "g": 0}], _tag, group=_odd, group_fn=_tag_group, group_size=0)
    with pytest.raises(ValueError, match="group_min"):
        run_jobs([{"seed": 0, "g": 0}], _tag, group=_odd, group_fn=_tag_group, group_min=True)


def test_experiments_batched_and_not_write_the_same_results(tmp_path):
    def rows(d):
        with open(d / "results.csv", newline="") as fh:
            return [{k: v for k, v in r.items() if k not in WALL} for r in csv.DictReader(fh)]

    exp = dataclasses.replace(TINY, seeds=4)  # groups of 4 ideal-radio episodes
    for batch in (True, False):
        run_experiments([exp], out=str(tmp_path / str(batch)), workers=2, make_plots=False,
                        quiet=True, batch=batch)
    assert rows(tmp_path / "True") == rows(tmp_path / "False")
    assert len(rows(tmp_path / "True")) == 16


def _die_group(jobs):
    """Kill this worker while it holds the group with seed 1 (once, or every time)."""
    from tests.eval.test_durable import _die_once

    return [_die_once(j) for j in jobs]


def test_a_group_whose_worker_died_is_retried_whole(tmp_path):
    def jobs(always):
        return [{"seed": s, "g": s % 2, "dir": str(tmp_path), "die": [1], "always": always}
                for s in range(8)]

    rows = run_jobs(jobs(False), _tag, workers=2, group=lambda j: j["g"],
                    group_fn=_die_group, group_min=2)
    assert [r["seed"] for r in rows] == list(range(8))
    assert os.path.exists(tmp_path / "died-1")
    # the odd group was run again whole, in another worker: its rows share one pid
    assert len({rows[i]["pid"] for i in (1, 3, 5, 7)}) == 1
    with pytest.raises(JobsFailed) as exc:
        run_jobs(jobs(True), _tag, workers=2, group=lambda j: j["g"], group_fn=_die_group,
                 group_min=2, retries=1)
    assert sorted(exc.value.failures) == [1, 3, 5, 7]
    assert all("2 attempts" in why for why in exc.value.failures.values())
    assert [r is None for r in exc.value.rows] == [s % 2 == 1 for s in range(8)]



def ray_group_check(run) -> None:
    """On Ray (``run``: ``run_jobs`` with its backend) a group is one task: its rows are
    the episodes' rows run alone, and share the batch's wall time per episode (rows run
    alone each have their own). Called by ``tests/eval/test_eval.py``'s Ray test, which
    starts Ray once for both."""
    jobs = (_jobs("orchard_v0", "small", {"max_time": 30.0, "loss_prob": 0.2},
                  ("alliance", "greedy"), (0, 1))
            + _jobs("timed_tasks_v0", "thesis-1", {"n_robots": 2}, ("alliance",), (0, 1, 2)))
    alone = run_jobs(jobs, run_job, workers=1)
    rows = run(jobs, run_job, group=group_key, group_fn=run_job_group, group_min=3)
    assert repr([_strip(r) for r in rows]) == repr([_strip(r) for r in alone])
    assert len({r["wall_time"] for r in rows[:4]}) == 1  # the orchard group
    assert len({r["wall_time"] for r in rows[4:]}) == 1  # the timed group
    assert len({r["wall_time"] for r in alone}) == len(alone)


def test_run_episodes_batched_gives_the_rows_of_the_episodes_alone(monkeypatch):
    """``run_episodes`` with a policy factory: one vector env on the compiled step, the
    rows of :func:`run_episode` per seed, in seed order."""
    from alliance_marl.policies.alliance.policy import AlliancePolicy
    from alliance_marl.policies.rollout import run_episode, run_episodes

    calls = []
    act = BatchedTeamPolicy.act
    monkeypatch.setattr(BatchedTeamPolicy, "act",
                        lambda self, *a, **k: calls.append(self.num_envs) or act(self, *a, **k))
    ov = {"max_time": 90.0, "loss_prob": 0.2}
    seeds = [5, 3, 4]
    together = run_episodes(lambda e: AlliancePolicy.from_env(e, rate_jitter=0.3), seeds,
                            "orchard_v0", "small", ov)
    alone = []
    for s in seeds:
        env = make_env("orchard_v0", "small", ov)
        alone.append(run_episode(AlliancePolicy.from_env(env, rate_jitter=0.3), env=env,
                                 seed=s))
    assert repr([_strip(r) for r in together]) == repr([_strip(r) for r in alone])
    assert calls and set(calls) == {3}  # one batch of the three episodes
    assert len({repr(_strip(r)) for r in together}) == 3  # the seeds' episodes differ
    by_name = [run_episodes("alliance", seeds, "orchard_v0", "small", ov, batch=b)
               for b in (True, False)]
    assert repr([_strip(r) for r in by_name[0]]) == repr([_strip(r) for r in by_name[1]])
    with pytest.raises(TypeError, match="registered name or a function"):
        run_episodes(AlliancePolicy.from_env(make_env("orchard_v0", "small", ov)), seeds,
                     "orchard_v0", "small", ov)
