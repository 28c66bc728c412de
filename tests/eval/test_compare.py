"""The main comparison: ``alliance-marl compare`` and its experiment definition."""

from __future__ import annotations

import csv
import os
import re

import pytest

from alliance_marl.cli import main as cli_main
from alliance_marl.eval.experiments import EXPERIMENTS, HELD_OUT_SEED0
from alliance_marl.train.tuning_env import TRAIN_SEED_LIMIT


def test_compare_covers_every_policy_and_condition():
    e = EXPERIMENTS["compare"]
    assert set(e.policies) == {"alliance", "alliance-eta", "es-params", "l-alliance", "tuned",
                               "rl-params", "rl-params-literal", "mappo", "ippo", "greedy",
                               "hungarian-oracle",
                               "auction-centralised", "random"}
    assert [c.name for c in e.conditions] == ["no-faults", "loss-30", "one-fails",
                                              "slow-robot", "central-fails"]
    assert e.seeds >= 10 and e.env_id == "orchard_v0" and e.preset == "default"
    jobs = list(e.jobs())
    assert len(jobs) == len(e.policies) * len(e.conditions) * e.seeds
    # held out: never a training or tuning seed
    assert HELD_OUT_SEED0 == TRAIN_SEED_LIMIT
    assert min(j["seed"] for j in jobs) == HELD_OUT_SEED0


def test_compare_cli_writes_results(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "cmp"
    rc = cli_main(["compare", "--seeds", "1", "--preset", "small", "--conditions",
                   "no-faults", "loss-30", "--policies", "alliance", "tuned", "rl-params",
                   "greedy", "--out", str(out), "--workers", "1"])
    assert rc == 0
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["condition"], r["policy"]) for r in rows} == {
        (c, p) for c in ("no-faults", "loss-30") for p in ("alliance", "tuned", "rl-params",
                                                           "greedy")}
    assert {r["experiment"] for r in rows} == {"compare"}
    assert {int(r["seed"]) for r in rows} == {HELD_OUT_SEED0}
    assert all(float(r["F_ratio"]) == 100.0 for r in rows)
    loss = [r for r in rows if r["condition"] == "loss-30"]
    assert all(int(r["messages_lost"]) > 0 for r in loss)
    table = (out / "tables.md").read_text()
    assert "| loss-30 | rl-params | 1 |" in table
    assert "| loss-30 | rl-params | 1 |" in capsys.readouterr().out
    for m in ("T_mission", "T_task_mean"):
        png = out / f"compare_{m}.png"
        assert os.path.getsize(png) > 1000


def test_central_fails_reaches_only_the_centralised_policies():
    e = EXPERIMENTS["compare"]
    jobs = [j for j in e.jobs(seeds=1) if j["condition"] == "central-fails"]
    kw = {j["policy"]: j["policy_kwargs"] for j in jobs}
    assert kw["hungarian-oracle"] == {"central_fails_at": 300.0}
    assert kw["auction-centralised"] == {"central_fails_at": 300.0}
    assert kw["alliance"] == {} and kw["greedy"] == {} and kw["es-params"] == {}
    assert kw["l-alliance"]["learn_missions"] == 3  # the experiment's own kwargs stay
    assert all(j["overrides"] == {} for j in jobs)


@pytest.mark.slow
def test_new_conditions_complete_on_the_default_orchard():
    from alliance_marl.eval.sweep import run_job

    e = EXPERIMENTS["compare"]
    want = {("slow-robot", "alliance-eta"), ("slow-robot", "greedy"),
            ("central-fails", "hungarian-oracle"), ("central-fails", "alliance-eta")}
    rows = {(j["condition"], j["policy"]): run_job(j) for j in e.jobs(seeds=1)
            if (j["condition"], j["policy"]) in want}
    assert set(rows) == want
    # the slowed robot keeps its claims; ALLIANCE's takeover still completes every task
    assert rows[("slow-robot", "alliance-eta")]["F_ratio"] == 100.0
    assert rows[("central-fails", "alliance-eta")]["F_ratio"] == 100.0
    # without its planner the centralised team leaves the later baskets
    assert rows[("central-fails", "hungarian-oracle")]["F_ratio"] < 100.0
    assert rows[("slow-robot", "greedy")]["T_mission"] > rows[("slow-robot",
                                                               "alliance-eta")]["T_mission"]


def test_compare_cli_bad_condition(capsys):
    assert cli_main(["compare", "--conditions", "no-such", "--seeds", "1"]) == 2
    assert re.search(r"unknown condition 'no-such'.*no-faults", capsys.readouterr().err)


def test_tuned_policy_uses_the_shipped_constants():
    from alliance_marl.envs import orchard_v0
    from alliance_marl.policies.registry import make_policy
    from alliance_marl.train.policies import default_checkpoint
    from alliance_marl.train.static_tuning import load_tuned

    env = orchard_v0.parallel_env()
    data = load_tuned(default_checkpoint("tuned", env))
    rec = make_policy("tuned", env).record()
    for k, v in data["params"].items():
        assert rec["params"]["robot_0"][k] == pytest.approx(v)
    assert rec["options"]["rate_jitter"] == data["alliance_kwargs"]["rate_jitter"]
