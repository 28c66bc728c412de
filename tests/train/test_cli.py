"""Smoke tests of ``alliance-marl train ...`` with tiny budgets."""

from __future__ import annotations

import argparse
import json

import pytest

from alliance_marl.train.cli import add_train_parser, main

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

TINY = ["--env", "timed_tasks_v0", "--set", "n_robots=2", "--set", "n_tasks=4",
        "--set", "max_time=200.0", "--quiet"]


def test_parser_hooks_into_a_main_parser():
    p = argparse.ArgumentParser(prog="alliance-marl")
    sub = p.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    args = p.parse_args(["train", "params", "--algo", "sac", "--timesteps", "10",
                         "--seed", "1", "2"])
    assert args.algo == "sac" and args.seed == [1, 2] and callable(args.func)
    args = p.parse_args(["train", "marl", "--timesteps", "10"])
    assert args.action_repeat == 5


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_params_smoke(tmp_path, capsys, algo):
    out = tmp_path / f"{algo}.npz"
    rc = main(["params", "--algo", algo, "--timesteps", "24", "--scope", "team",
               "--decision-period", "2", "--eval-seeds", "1", "--out", str(out),
               "--reward", "completed=0.5", *TINY])
    assert rc == 0 and out.exists()
    text = capsys.readouterr().out
    assert "rl-params" in text and "alliance" in text and "held-out" in text
    rc = main(["info", str(out)])
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "rl-params" and info["algo"] == algo
    assert info["training"]["env_steps"] > 0 and info["evaluation"]["seeds"] == [10_000]
    from alliance_marl.train.checkpoint import load_checkpoint

    assert load_checkpoint(out).config["tuning"]["reward"]["completed"] == 0.5


def test_train_params_several_seeds_through_the_sweep_runner(tmp_path, capsys):
    rc = main(["params", "--timesteps", "16", "--scope", "robot", "--decision-period", "2",
               "--seed", "0", "1", "--eval-seeds", "0", "--out", str(tmp_path), "--json",
               *TINY])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert [r["training"]["seed"] for r in res] == [0, 1]
    assert all((tmp_path / f"rl-params-timed_tasks_v0-s{s}.npz").exists() for s in (0, 1))


def test_train_marl_smoke(tmp_path, capsys):
    pytest.importorskip("sb3_contrib")
    out = tmp_path / "marl.npz"
    rc = main(["marl", "--timesteps", "64", "--action-repeat", "2", "--eval-seeds", "1",
               "--out", str(out), *TINY])
    assert rc == 0 and out.exists()
    assert "marl" in capsys.readouterr().out


def test_train_tune_smoke(tmp_path, capsys):
    pytest.importorskip("optuna")
    out = tmp_path / "best.json"
    rc = main(["tune", "--trials", "3", "--tune-seeds", "0", "1", "2", "3", "--out", str(out),
               "--env", "timed_tasks_v0", "--set", "n_robots=2", "--set", "n_tasks=4",
               "--quiet"])
    assert rc == 0
    data = json.loads(out.read_text())
    assert data["kind"] == "tuned-constants" and len(data["trials"]) == 3
    assert data["trials"][0]["params"]["phi"] == pytest.approx(90.0)  # hand-set first
    from alliance_marl.train.static_tuning import tuned_alliance_kwargs

    assert set(data["params"]) <= set(tuned_alliance_kwargs(str(out)))
    # a trial's seeds ran as one vector env; one by one the trials are the same
    rc = main(["tune", "--trials", "3", "--tune-seeds", "0", "1", "2", "3", "--out", str(out),
               "--env", "timed_tasks_v0", "--set", "n_robots=2", "--set", "n_tasks=4",
               "--quiet", "--no-batch"])
    assert rc == 0
    alone = json.loads(out.read_text())
    assert repr(alone["trials"]) == repr(data["trials"])
    assert len({t["value"] for t in data["trials"]}) > 1


def test_info_on_a_corrupted_file(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"\x00" * 64)
    assert main(["info", str(bad)]) == 2
    assert "not a readable" in capsys.readouterr().err


def test_held_out_seeds_are_enforced():
    from alliance_marl.train.train import held_out_seeds

    assert held_out_seeds(2) == [10_000, 10_001]
    with pytest.raises(ValueError, match="held-out"):
        held_out_seeds([3])
