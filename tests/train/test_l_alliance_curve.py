"""L-ALLIANCE's learning curve: missions learned, validation on fresh teams."""

from __future__ import annotations

import csv

import pytest

from alliance_marl.train.cli import main as train_main
from alliance_marl.train.l_alliance_curve import COLUMNS, l_alliance_curve


def test_curve_learns_missions_and_writes_csv(tmp_path):
    out = tmp_path / "c.csv"
    rc = train_main(["l-alliance-curve", "--preset", "small", "--set", "max_time=150",
                     "--estimator", "regression", "--missions", "0", "2", "--val-seeds",
                     "1", "--out", str(out), "--quiet"])
    assert rc == 0
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["missions"]) for r in rows] == [0, 2]
    assert list(rows[0]) == list(COLUMNS)
    assert int(rows[0]["env_steps"]) == 0 < int(rows[1]["env_steps"])
    # zero missions: the untrained team, whatever it learned later
    again = l_alliance_curve("small", [0], 1, overrides={"max_time": 150.0},
                             progress=False, estimator="regression")
    assert again[0]["val_T_task_mean"] == pytest.approx(float(rows[0]["val_T_task_mean"]))
    with pytest.raises(ValueError, match="missions"):
        l_alliance_curve("small", [-1], 1, progress=False)


def test_batched_validation_gives_the_rows_of_the_episodes_alone(monkeypatch):
    """The validation and reference episodes of a point run as one vector env (on its
    compiled step); every row is the one of the episodes run one by one."""
    from alliance_marl.policies.batched import BatchedTeamPolicy

    calls = []
    act = BatchedTeamPolicy.act
    monkeypatch.setattr(BatchedTeamPolicy, "act",
                        lambda self, *a, **k: calls.append(self.num_envs) or act(self, *a, **k))
    kw = {"overrides": {"max_time": 120.0}, "progress": False, "estimator": "regression"}
    together = l_alliance_curve("small", [0, 1], 3, **kw)
    assert calls and set(calls) == {3}  # ran batched, three episodes a batch
    calls.clear()
    alone = l_alliance_curve("small", [0, 1], 3, batch=False, **kw)
    assert not calls
    assert repr(together) == repr(alone)
