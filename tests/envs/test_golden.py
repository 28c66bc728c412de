"""Today's trajectories equal the recorded ones (``tests/envs/golden.py``)."""

from __future__ import annotations

import json

import pytest

from tests.envs import golden

RECORD = json.loads(golden.PATH.read_text())

pytestmark = pytest.mark.skipif(
    RECORD["platform"] != golden.platform_id(),
    reason=f"hashes recorded on {RECORD['platform']}, not {golden.platform_id()}")


@pytest.mark.parametrize("name", sorted(golden.CASES))
def test_trajectory_matches_the_recorded_hash(name):
    if golden.CASES[name][5].get("physics") == "bullet":
        pytest.importorskip("pybullet")
    assert golden.trajectory_hash(name) == RECORD["hashes"][name], (
        f"{name}: the trajectory changed; if that is intended, rewrite the record with "
        "python -m tests.envs.golden --write")


def test_every_case_is_recorded():
    assert set(RECORD["hashes"]) == set(golden.CASES)


@pytest.mark.parametrize("name", ["orchard-faults-loss", "orchard-alliance-velocity",
                                  "orchard-bullet", "orchard-expiry", "timed-thesis-fail",
                                  "timed-fused", "timed-expiry"])
def test_uncompiled_kernels_give_the_recorded_trajectory(name):
    """``kernels="python"`` runs the kernels' Python functions: same trajectory."""
    if golden.CASES[name][5].get("physics") == "bullet":
        pytest.importorskip("pybullet")
    assert golden.trajectory_hash(name, kernels="python") == RECORD["hashes"][name]


def test_numba_disable_jit_gives_the_recorded_trajectory():
    """With ``NUMBA_DISABLE_JIT=1`` every kernel, nested ones too, runs as Python."""
    import os
    import subprocess
    import sys

    name = "orchard-task"
    out = subprocess.run(
        [sys.executable, "-m", "tests.envs.golden", "--case", name],
        env={**os.environ, "NUMBA_DISABLE_JIT": "1"}, capture_output=True, text=True,
        check=True, cwd=golden.PATH.parents[2])
    assert out.stdout.split()[-1] == RECORD["hashes"][name]
