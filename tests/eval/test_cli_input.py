"""The main CLI's input parsing: numbers in --set, counts that must be positive."""

from __future__ import annotations

import math

import pytest

from alliance_marl.cli import main as cli_main
from alliance_marl.cli import parse_set


def test_set_reads_numbers_yaml_leaves_as_text():
    got = parse_set(["jitter=1e-3", "comm_range=inf", "x=-Infinity", "n=3", "f=1.5e3",
                     "l=[1, 2]", "name=abc", "flag=true", "y=2.5"])
    assert got["jitter"] == 0.001 and got["f"] == 1500.0 and got["y"] == 2.5
    assert math.isinf(got["comm_range"]) and got["comm_range"] > 0
    assert math.isinf(got["x"]) and got["x"] < 0
    assert got["n"] == 3 and isinstance(got["n"], int)
    assert got["l"] == [1, 2] and got["name"] == "abc" and got["flag"] is True
    with pytest.raises(SystemExit, match="key=value"):
        parse_set(["novalue"])
    assert math.isnan(parse_set(["x=nan"])["x"])
    from alliance_marl.envs import orchard_v0
    from alliance_marl.envs.config import ConfigError

    with pytest.raises(ConfigError, match="loss_prob = nan: expected a finite number"):
        orchard_v0.parallel_env(**parse_set(["loss_prob=nan"]))


@pytest.mark.parametrize("flag", ["--seeds", "--workers"])
@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_counts_below_one_are_refused_before_anything_runs(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as exc:
        cli_main(["compare", "--out", str(tmp_path / "r"), flag, value])
    assert exc.value.code == 2
    assert "expected an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_workers_accepts_auto():
    from alliance_marl.cli import workers_arg

    assert workers_arg("auto") is None and workers_arg("3") == 3


def test_an_unanswering_ray_address_fails_fast(tmp_path, capsys):
    import time

    from alliance_marl.eval.sweep import _check_address

    t0 = time.perf_counter()
    with pytest.raises(ConnectionError, match="no Ray head at 127.0.0.1:1"):
        _check_address("127.0.0.1:1")
    assert time.perf_counter() - t0 < 15
    _check_address("auto")  # left to Ray
    with pytest.raises(ValueError, match="host:port"):
        _check_address("nonsense")
    ray = pytest.importorskip("ray")
    if ray.is_initialized():  # an earlier test's local Ray: the address is not used
        return
    rc = cli_main(["compare", "--seeds", "1", "--preset", "small", "--conditions",
                   "no-faults", "--policies", "greedy", "--backend", "ray", "--address",
                   "127.0.0.1:1", "--out", str(tmp_path / "r"), "--no-plots"])
    assert rc == 2 and "no Ray head" in capsys.readouterr().err
