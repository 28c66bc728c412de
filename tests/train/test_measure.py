"""The held-out comparison's summary: paired changes and table (synthetic rows)."""

from __future__ import annotations

import pytest

from alliance_marl.train.measure import CONDITIONS, format_table, summarise


def _row(cond, pol, seed, t):
    return {"condition": cond, "policy": pol, "seed": seed, "T_task_mean": t,
            "F_ratio": 100.0, "picker_wait_total": 10 * t, "T_mission": 100.0}


def test_summary_pairs_seeds_against_alliance():
    rows = [_row("none", "alliance", s, t) for s, t in [(10_000, 40.0), (10_001, 50.0)]]
    rows += [_row("none", "rl-params", s, t) for s, t in [(10_000, 36.0), (10_001, 45.0)]]
    out = summarise(rows)
    d = out["none"]["rl-params"]
    assert d["T_task_mean"]["mean"] == pytest.approx(40.5)
    assert d["T_task_change_pct"]["mean"] == pytest.approx(-10.0)
    assert d["T_task_change_pct"]["n"] == 2
    assert "T_task_change_pct" not in out["none"]["alliance"]
    table = format_table(out)
    assert "| none | rl-params | 40.50" in table and "-10.0" in table


def test_conditions():
    assert set(CONDITIONS) == {"none", "loss30", "fail1"}
    assert CONDITIONS["loss30"] == {"loss_prob": 0.3}
