"""Each script in examples/ runs on its tiny budget and prints the metrics it promises."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
METRICS = re.compile(
    r"^METRICS (?P<label>\S+) episodes=(?P<episodes>\d+) F_ratio=(?P<F>[\d.]+|nan) "
    r"T_mission=(?P<T>[-\d.]+|nan) T_task_mean=(?P<Tt>[-\d.]+|nan) "
    r"tasks=(?P<done>\d+)/(?P<pub>\d+) invalid_actions=(?P<inv>\d+) "
    r"return=(?P<ret>[-\d.]+|nan)", re.M)


def _run(name: str, *, flag: bool = True, timeout: float = 240.0) -> str:
    env = {**os.environ, "PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1"}
    env.pop("ALLIANCE_MARL_EXAMPLE_TINY", None)
    args = [sys.executable, str(EXAMPLES / name)]
    if flag:
        args.append("--tiny")
    else:
        env["ALLIANCE_MARL_EXAMPLE_TINY"] = "1"
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def _metrics(out: str) -> dict[str, dict[str, str]]:
    rows = {m["label"]: m.groupdict() for m in METRICS.finditer(out)}
    for label, r in rows.items():
        assert int(r["episodes"]) == 1, (label, r)  # the tiny budget: one episode
        assert 0.0 <= float(r["F"]) <= 100.0, (label, r)
        assert int(r["pub"]) > 0 and int(r["done"]) <= int(r["pub"]), (label, r)
        # F_ratio is completed / published of the same episode
        assert float(r["F"]) == pytest.approx(100.0 * int(r["done"]) / int(r["pub"]), abs=0.01)
    return rows


def test_sb3_team_view():
    out = _run("sb3_team_view.py")
    m = re.search(r"^trained MaskablePPO for (\d+) steps", out, re.M)
    assert m and int(m[1]) >= 512, out
    assert re.search(r"observation \(612,\), action MultiDiscrete\(\[8 8\]\), masks \(16,\)",
                     out), out
    rows = _metrics(out)
    assert set(rows) == {"maskable-ppo-team", "random-masked"}, out
    assert rows["maskable-ppo-team"]["inv"] == "0" and rows["random-masked"]["inv"] == "0"


def test_sb3_robot_view_via_env_variable():
    out = _run("sb3_robot_view.py", flag=False)  # ALLIANCE_MARL_EXAMPLE_TINY=1
    m = re.search(r"^trained shared MaskablePPO for (\d+) slot-steps \((\d+) env steps", out,
                  re.M)
    assert m and int(m[1]) >= 512 and int(m[2]) > 0, out
    assert "1 copies x 2 robots = 2 slots" in out
    rows = _metrics(out)
    assert set(rows) == {"maskable-ppo-robot", "random-masked", "alliance"}, out
    assert all(r["inv"] == "0" for r in rows.values()), out


def test_torchrl_rollout_matches_the_plain_runner():
    out = _run("torchrl_rollout.py")
    assert "group_map={'robot': ['robot_0', 'robot_1']}" in out, out
    assert re.search(r"^alliance seed 10000: TorchRL episode equals run_episode: True$", out,
                     re.M), out
    rows = _metrics(out)
    assert set(rows) == {"alliance", "random-masked"}, out
    assert all(r["inv"] == "0" for r in rows.values()), out  # both respect the masks
    assert int(rows["alliance"]["done"]) > 0


def test_rllib_pettingzoo():
    out = _run("rllib_pettingzoo.py")
    assert re.search(r"^iteration 1: env steps 200", out, re.M), out
    rows = _metrics(out)
    assert set(rows) == {"rllib-ppo", "random-masked"}, out
    assert all(r["inv"] == "0" for r in rows.values()), out  # masked at evaluation
