"""The main CLI's input parsing: numbers in --set, counts that must be positive."""

from __future__ import annotations

import math
import sys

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


@pytest.mark.xdist_group("ray")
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


def test_names_get_a_suggestion_and_no_traceback(tmp_path, capsys):
    rc = cli_main(["compare", "--policies", "alliancee", "--seeds", "1", "--out",
                   str(tmp_path / "r"), "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 2 and "did you mean 'alliance'?" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()  # refused before anything ran
    assert cli_main(["run", "--preset", "defualt"]) == 2
    assert "did you mean 'default'?" in capsys.readouterr().err
    assert cli_main(["run", "--preset", "small", "--set", "n_robot=3"]) == 2
    assert "did you mean 'n_robots'?" in capsys.readouterr().err


def test_step_before_reset_says_so():
    from alliance_marl.envs import orchard_v0, timed_tasks_v0

    for mod in (orchard_v0, timed_tasks_v0):
        with pytest.raises(RuntimeError, match="before reset"):
            mod.parallel_env().step({})


def test_progress_lines_when_stderr_is_not_a_terminal(capsys, monkeypatch):
    from alliance_marl.eval import sweep

    monkeypatch.setattr(sweep, "PROGRESS_EVERY", 0.0)
    rows = sweep.run_jobs([{"x": i} for i in range(3)], workers=1, fn=dict)
    assert rows == [{"x": 0}, {"x": 1}, {"x": 2}]
    err = capsys.readouterr().err
    assert "[episodes] 3/3 (100 %)" in err


def test_help_names_presets_policies_and_experiments(capsys):
    with pytest.raises(SystemExit):
        cli_main(["--help"])
    out = capsys.readouterr().out
    for name in ("rl-params-literal", "hetero-speed-capacity", "thesis-3-fail", "compare"):
        assert name in out


def test_record_fails_before_the_episode_without_a_video_writer(tmp_path, capsys,
                                                               monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
    with pytest.raises(SystemExit) as exc:
        cli_main(["run", "--preset", "small", "--record", str(tmp_path / "ep.mp4")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "ffmpeg" in err and "ep.mp4" in err
    assert not (tmp_path / "ep.mp4").exists()


@pytest.mark.parametrize("ext", ["gif", "mp4"])
def test_record_writes_a_video_with_the_panel(tmp_path, ext):
    import imageio.v2 as imageio

    path = tmp_path / f"ep.{ext}"
    cli_main(["run", "--preset", "small", "--set", "max_time=20", "--record", str(path)])
    frames = imageio.mimread(str(path)) if ext == "gif" else None
    assert path.stat().st_size > 1000
    if frames is not None:
        assert len(frames) > 10 and frames[0].shape[1] > 300  # map plus panel


BAD_INPUT = [
    (["run", "--preset", "defualt"], "did you mean 'default'"),
    (["run", "--policy", "alliancee", "--preset", "small"], "did you mean 'alliance'"),
    (["compare", "--conditions", "no-fault", "--seeds", "1"], "did you mean 'no-faults'"),
    (["experiment", "thesis-9"], "did you mean 'thesis-3'"),
    (["run", "--policy", "rl-params:/nonexistent/ckpt.npz", "--preset", "small"],
     "/nonexistent/ckpt.npz"),
    (["run", "--preset", "small", "--set", "n_robot=3"], "did you mean 'n_robots'"),
    (["compare", "--policies", "rl-params:/nonexistent/ckpt.npz", "--seeds", "1"],
     "/nonexistent/ckpt.npz"),
]


@pytest.mark.parametrize("args,needle", BAD_INPUT, ids=[a[0] + ":" + a[-1] for a, _ in
                                                        BAD_INPUT])
def test_user_errors_are_one_line_and_exit_2_in_a_subprocess(args, needle, tmp_path):
    import subprocess

    p = subprocess.run([sys.executable, "-m", "alliance_marl.cli", *args], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], lines
    assert not any(tmp_path.iterdir())  # nothing written before the check


def test_debug_shows_the_traceback(tmp_path):
    import subprocess

    p = subprocess.run([sys.executable, "-m", "alliance_marl.cli", "run", "--preset",
                        "defualt", "--debug"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode != 0 and "Traceback" in p.stderr and "UnknownName" in p.stderr


def test_config_command_prints_the_resolved_config_and_its_keys(capsys):
    from alliance_marl.envs.config import from_yaml

    assert cli_main(["config", "--preset", "small", "--set", "loss_prob=0.3"]) == 0
    cfg = from_yaml(capsys.readouterr().out)
    assert cfg.radio.loss_prob == 0.3 and cfg.n_robots == 2
    assert cli_main(["config", "--env", "timed_tasks_v0", "--keys"]) == 0
    keys = capsys.readouterr().out.split()
    assert "n_tasks" in keys and "loss_prob" in keys
