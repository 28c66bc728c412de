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

