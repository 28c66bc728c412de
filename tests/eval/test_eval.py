"""Evaluation suite: runner determinism, tables, plots, sweeps, CLI smoke tests."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys

import pytest

from alliance_marl.eval import tables
from alliance_marl.eval.experiments import EXPERIMENTS, Condition, Experiment, resolve
from alliance_marl.eval.runner import run_episode
from alliance_marl.eval.stats import mean_ci, t975
from alliance_marl.eval.sweep import run_jobs

TINY = Experiment("tiny", "timed_tasks_v0", "thesis-1", "tiny grid",
                  conditions=(Condition("a"), Condition("b", {"loss_prob": 0.3})),
                  grid=(("n_robots", (1, 2)),), seeds=2, x="n_robots")


def test_runner_is_deterministic_across_calls():
    a = run_episode("alliance", "timed_tasks_v0", "thesis-1", seed=3,
                    overrides={"n_robots": 2, "loss_prob": 0.2})
    b = run_episode("alliance", "timed_tasks_v0", "thesis-1", seed=3,
                    overrides={"n_robots": 2, "loss_prob": 0.2})
    for k in a:
        if k != "wall_time":
            assert a[k] == pytest.approx(b[k], nan_ok=True), k
    c = run_episode("alliance", "timed_tasks_v0", "thesis-1", seed=4,
                    overrides={"n_robots": 2, "loss_prob": 0.2})
    assert (a["T_task_mean"], a["messages_lost"]) != (c["T_task_mean"], c["messages_lost"])


def test_runner_orchard_alliance_completes():
    row = run_episode("alliance", "orchard_v0", "small", seed=0)
    assert row["F_ratio"] == 100.0 and row["tasks_completed_twice"] == 0
    assert row["steps"] > 0 and row["wall_time"] > 0


def test_mean_ci_matches_t_interval():
    m, h, n = mean_ci([1.0, 2.0, 3.0, 4.0, float("nan")])
    assert (m, n) == (2.5, 4)
    assert h == pytest.approx(3.182 * math.sqrt(1.6666667 / 4), rel=1e-4)
    assert t975(200) == pytest.approx(1.972, abs=0.003)


def test_jobs_cover_the_grid():
    jobs = list(TINY.jobs())
    assert len(jobs) == 2 * 2 * 1 * 2
    assert {(j["condition"], j["columns"]["n_robots"], j["seed"]) for j in jobs} == {
        (c, n, s) for c in "ab" for n in (1, 2) for s in (0, 1)}
    assert all(j["overrides"]["loss_prob"] == 0.3 for j in jobs if j["condition"] == "b")


def test_table_format_on_a_tiny_grid(tmp_path):
    rows = run_jobs(TINY.jobs(), workers=1)
    path = tmp_path / "r.csv"
    tables.write_csv(rows, str(path))
    with open(path) as fh:
        header = next(csv.reader(fh))
    assert header[:5] == ["experiment", "condition", "policy", "seed", "n_robots"]
    assert header[5:10] == tables.METRIC_COLUMNS
    recs = tables.aggregate(rows)
    assert len(recs) == 4 and all(r["seeds"] == 2 for r in recs)
    md = tables.markdown(recs, "tiny")
    lines = md.strip().splitlines()
    assert lines[2].startswith("| condition | policy | n_robots | seeds | F_ratio %")
    assert len(lines) == 4 + 4 and "±" in md
    tex = tables.latex(recs)
    assert tex.startswith("\\begin{tabular}") and "\\pm" in tex


def test_thesis_reference_beside_ours():
    rows = run_jobs(EXPERIMENTS["thesis-1"].jobs(seeds=2), workers=1)
    rows = [r for r in rows if r["n_robots"] in (1, 10)]
    recs = tables.aggregate(rows)
    r10 = [r for r in recs if r["n_robots"] == 10 and r["work_model"] == "plain"][0]
    assert r10["reference"] == (140.449, 75.153, 35.109)
    md = tables.markdown(recs)
    assert "140.449" in md and "thesis T_mission" in md


def test_local_pool_matches_in_process():
    jobs = list(TINY.jobs())
    a = run_jobs(jobs, workers=1)
    b = run_jobs(jobs, workers=2)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_time"} for r in rs]  # noqa
    assert json.dumps(strip(a), default=str) == json.dumps(strip(b), default=str)


@pytest.mark.xdist_group("ray")
@pytest.mark.slow
def test_ray_backend_matches_local():
    ray = pytest.importorskip("ray")
    jobs = list(TINY.jobs())
    a = run_jobs(jobs, workers=1)
    try:
        b = run_jobs(jobs, backend="ray")
        # groups of episodes (the runner's batches) on the same Ray session
        from alliance_marl.util.jobs import run_jobs as run_units
        from tests.eval.test_batch_runner import ray_group_check

        ray_group_check(lambda *args, **kw: run_units(*args, backend="ray", **kw))
    finally:
        ray.shutdown()
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_time"} for r in rs]  # noqa
    assert json.dumps(strip(a), default=str) == json.dumps(strip(b), default=str)


def test_plots_are_written(tmp_path):
    pytest.importorskip("matplotlib")
    from alliance_marl.eval import plots

    recs = tables.aggregate(run_jobs(TINY.jobs(), workers=1))
    p = plots.plot_sweep(recs, "n_robots", "T_mission", str(tmp_path / "t.png"))
    t = plots.plot_timeline({"a": [1.0, 2.0, 5.0]}, str(tmp_path / "tl.png"))
    for f in (p, t):
        assert os.path.getsize(f) > 1000
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_resolve_groups_and_errors():
    assert [e.name for e in resolve("thesis")] == ["thesis-1", "thesis-2", "thesis-3"]
    assert len(resolve("all")) == len(EXPERIMENTS)
    with pytest.raises(ValueError, match="unknown experiment"):
        resolve("nope")


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "alliance_marl.cli", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def test_cli_run_json():
    p = _cli("run", "--env", "timed_tasks_v0", "--policy", "alliance", "--seed", "1",
             "--set", "n_robots=2", "--set", "loss_prob=0.1", "--json")
    assert p.returncode == 0, p.stderr
    m = json.loads(p.stdout)
    assert m["F_ratio"] == 100.0 and m["tasks_published"] == 20


def test_cli_experiment_writes_results(tmp_path):
    out = tmp_path / "res"
    p = _cli("experiment", "thesis-3", "--seeds", "2", "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert (out / "results.csv").exists() and (out / "tables.md").exists()
    assert (out / "run.yaml").exists() and (out / "thesis-3_timeline.png").exists()
    text = (out / "tables.md").read_text()
    assert "145.425" in text  # the thesis's base T_mission beside ours
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert "completion_times" not in header


def test_timeline_jobs_return_the_completion_times():
    from alliance_marl.eval.report import _mark_timeline_jobs
    from alliance_marl.eval.sweep import run_job

    jobs = list(resolve("thesis-3")[0].jobs(seeds=2))
    _mark_timeline_jobs(jobs)
    marked = [j for j in jobs if j.get("completion_times")]
    assert len(marked) == 6 and {j["seed"] for j in marked} == {0}  # 3 scenarios x 2 models
    row = run_job(marked[0])
    times = row["completion_times"]
    assert len(times) == row["tasks_published"] == 20
    assert max(times) == pytest.approx(row["T_mission"])  # the first task is published at 0 s


def test_cli_help_on_every_command():
    for cmd in ([], ["run"], ["experiment"], ["compare"]):
        p = _cli(*cmd, "--help")
        assert p.returncode == 0 and "usage" in p.stdout.lower()
    p = _cli("bench", "--help")
    assert p.returncode == 0 and "robots" in p.stdout


def test_bench_prints_its_tables(capsys):
    from alliance_marl import bench

    assert bench.main(["--robots", "2", "--modes", "task", "velocity", "--steps", "30",
                       "--repeat", "1", "--kernels", "python", "--preset", "small"]) == 0
    out = capsys.readouterr().out
    assert "kernels: python" in out and "env.step alone" in out
    rows = [line.split() for line in out.splitlines() if line.split()[:1] == ["2"]]
    assert [r[1] for r in rows] == ["task", "velocity"]
    assert all(float(r[2].replace(",", "")) > 0 for r in rows)
    assert bench.main(["--alliance", "--robots", "2", "--steps", "30", "--repeat", "2",
                       "--policies", "alliance", "alliance-eta"]) == 0
    out = capsys.readouterr().out
    assert "best of 2" in out and out.count(" 2 ") >= 4
    assert sum(" alliance-eta " in line for line in out.splitlines()) == 2  # both envs
    assert bench.main(["--vector", "--env", "timed", "--robots", "2", "--num-envs", "1", "4",
                       "--steps", "40", "--repeat", "1", "--per-world"]) == 0
    out = capsys.readouterr().out
    assert "timed_tasks_v0 preset=thesis-1" in out
    rows = [line.split() for line in out.splitlines() if line.split()[:1] == ["2"]]
    assert [r[3] for r in rows] == ["fast", "per-world", "fast", "per-world"]
    for r in rows:  # the step calls alone take part of the loop's time
        vec, alone = (float(r[i].replace(",", "")) for i in (4, 7))
        assert alone >= vec > 0
    with pytest.raises(SystemExit):
        bench.main(["--repeat", "0"])
    # --set: overrides of the envs timed; the faults and loss run the fast path
    assert bench.main(["--vector", "--robots", "2", "--num-envs", "2", "--steps", "40",
                       "--repeat", "1", "--preset", "small", "--per-world", "--set",
                       "loss_prob=0.3", "--set", "faults=[{kind: fail, robot: 0, at: 1.0}]"]
                      ) == 0
    out = capsys.readouterr().out
    assert "overrides {'loss_prob': 0.3, 'faults'" in out
    paths = [line.split()[3] for line in out.splitlines() if line.split()[:1] == ["2"]]
    assert paths == ["fast", "per-world"]
    with pytest.raises(SystemExit):
        bench.main(["--set", "loss_prob=2"])
    assert "radio.loss_prob = 2" in capsys.readouterr().err
    # with --alliance alone, of both envs' rows; an env without the field says n/a
    assert bench.main(["--alliance", "--robots", "2", "--steps", "30", "--repeat", "1",
                       "--set", "loss_prob=0.2"]) == 0
    out = capsys.readouterr().out
    assert "overrides {'loss_prob': 0.2}" in out
    assert sum(" alliance " in line and "n/a" not in line for line in out.splitlines()) == 2
    assert bench.main(["--alliance", "--robots", "2", "--steps", "30", "--repeat", "1",
                       "--set", "gps_noise=0.1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    timed_row = next(line for line in lines if line.lstrip().startswith("timed"))
    assert "n/a" in timed_row and "gps_noise" in timed_row
    assert any(line.lstrip().startswith("orchard") and " alliance " in line for line in lines)
    with pytest.raises(SystemExit):  # the rows' robot counts are --robots
        bench.main(["--set", "n_robots=5"])
    assert "give the robot counts with --robots" in capsys.readouterr().err


def test_cli_bad_input_is_a_clear_error():
    p = _cli("run", "--policy", "alliance", "--set", "n_robotz=3")
    assert p.returncode != 0 and "n_robotz" in p.stderr


def test_policy_labels_run_one_registry_policy_with_several_settings():
    from alliance_marl.eval.experiments import policy_label

    assert policy_label("greedy") == ("greedy", "greedy")
    assert policy_label("fast=alliance") == ("fast", "alliance")
    with pytest.raises(ValueError, match="LABEL=NAME"):
        policy_label("=alliance")
    e = Experiment("labels", "timed_tasks_v0", "thesis-1", "labels",
                   policies=("alliance", "slow=alliance"), seeds=1,
                   policy_kwargs={"slow": {"delta_fast": 2.0}})
    jobs = list(e.jobs())
    assert [(j["policy"], j["policy_name"]) for j in jobs] == [("alliance", "alliance"),
                                                               ("slow", "alliance")]
    # a label alone selects its entry
    assert [j["policy_name"] for j in e.jobs(policies=("slow",))] == ["alliance"]
    rows = run_jobs(jobs, workers=1)
    by = {r["policy"]: r for r in rows}
    assert set(by) == {"alliance", "slow"}
    # δ_fast = 2 /s: a free task activates after θ/δ_fast = 50 s (±30 % rate jitter)
    # instead of 1 s
    assert by["slow"]["first_work_delay"] > 30 > 5 > by["alliance"]["first_work_delay"]
    assert "heterogeneous-ablation" in EXPERIMENTS


def test_thesis_notes_give_ratios_per_work_model_and_the_experiment_notes():
    from alliance_marl.eval.report import _notes

    e = Experiment("thesis-x", "timed_tasks_v0", "thesis-1", "d", notes=("why.",))
    ref = (100.0, 50.0, 10.0)
    recs = [{"condition": "base", "policy": "alliance", "work_model": wm, "reference": ref,
             "T_mission": (tm, 0.0, 2), "T_task_mean": (mu, 0.0, 2), "F_ratio": (100.0, 0, 2)}
            for wm, tm, mu in (("plain", 20.0, 10.0), ("plain", 40.0, 30.0),
                               ("thesis", 150.0, 100.0))]
    lines = _notes(e, recs)
    assert "*Ratio ours / thesis on T_mission over the 3 cells with a published figure: " \
        "0.20 … 1.50.*" in lines
    assert "*plain: ratio ours / thesis T_mission 0.20 … 0.40, μ(T_task) 0.20 … 0.60 " \
        "(2 cells).*" in lines
    assert any(x.startswith("*thesis: ratio ours / thesis T_mission 1.50 … 1.50") for x in lines)
    assert "*Note: why.*" in lines
    assert EXPERIMENTS["thesis-1"].notes and EXPERIMENTS["thesis-2"].notes


def test_thesis_dynamics_ablation_jobs():
    """Each condition removes one cause; the identical-rates label runs alliance
    without rate jitter."""
    jobs = list(EXPERIMENTS["thesis-1-dynamics"].jobs(seeds=1))
    assert len(jobs) == 3 * 10 * 2
    by = {(j["condition"], j["policy"], j["columns"]["n_robots"]): j for j in jobs}
    j = by[("no-gaps", "alliance-identical", 2)]
    assert j["overrides"] == {"work_model": "thesis", "thesis_feedback_gaps": False,
                              "n_robots": 2}
    assert j["policy_name"] == "alliance" and j["policy_kwargs"] == {"rate_jitter": 0.0}
    assert by[("first-10", "alliance", 3)]["overrides"]["thesis_first_iteration"] == 10
    assert by[("literal", "alliance", 1)]["policy_kwargs"] == {}
    (row,) = run_jobs([j], workers=1)
    assert row["F_ratio"] == 100.0 and row["thesis_feedback_gaps"] is False


def test_paired_differences_against_alliance():
    rows = []
    for s, (a, g) in enumerate([(10.0, 8.0), (12.0, 13.0), (14.0, 11.0)]):
        for pol, v in (("alliance", a), ("greedy", g)):
            rows.append({"experiment": "x", "condition": "c", "policy": pol, "seed": s,
                         "F_ratio": 100.0, "T_task_mean": v, "T_mission": 2 * v})
    rows.append({"experiment": "x", "condition": "c", "policy": "greedy", "seed": 9,
                 "F_ratio": 100.0, "T_task_mean": 1.0, "T_mission": 2.0})  # no partner
    (rec,) = tables.paired(rows)
    d = [-2.0, 1.0, -3.0]
    m, ci, n = mean_ci(d)
    assert rec["policy"] == "greedy" and rec["seeds"] == 3 and rec["wins"] == 2
    assert rec["T_task_mean"][0] == pytest.approx(m) and rec["T_task_mean"][1] == pytest.approx(ci)
    assert rec["T_mission"][0] == pytest.approx(2 * m)
    assert "picker_wait_total" not in rec  # metrics absent from the rows are skipped
    md = tables.markdown_paired([rec])
    assert f"| c | greedy | 3 | {m:.2f} ± {ci:.2f} |" in md and "| 2/3 |" in md
    assert tables.paired([r for r in rows if r["policy"] == "greedy"]) == []


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_compact_table_leads_with_the_key_metrics_and_the_paired_delta():
    rows = []
    for s, (a, g) in enumerate([(10.0, 8.0), (12.0, 13.0), (14.0, 11.0)]):
        for pol, v in (("alliance", a), ("greedy", g)):
            rows.append({"experiment": "x", "condition": "c", "policy": pol, "seed": s,
                         "F_ratio": 100.0, "T_mission": 2 * v, "T_task_mean": v,
                         "T_task_std": 1.0, "T_task_p95": v + 1, "apples_published": 5,
                         "collisions": s})
    recs = tables.aggregate(rows)
    md = tables.markdown_compact(recs, tables.paired(rows))
    head, _, ref, greedy = md.strip().splitlines()
    assert _cells(head) == ["condition", "policy", "seeds", "F_ratio %", "T_mission s",
                                "μ(T_task) s", "p95 s", "Δ μ(T_task) s vs alliance"]
    m, ci, _ = mean_ci([-2.0, 1.0, -3.0])
    assert _cells(greedy)[-1] == f"{m:.2f} ± {ci:.2f}"
    assert _cells(ref)[-1] == "(reference)"
    assert "collisions" not in md and "σ" not in md
    # without the reference policy there is no Δ column
    solo = tables.aggregate([r for r in rows if r["policy"] == "greedy"])
    assert "Δ" not in tables.markdown_compact(solo, [])


def test_thesis_ratio_headers_name_what_they_divide():
    rows = run_jobs(EXPERIMENTS["thesis-3"].jobs(seeds=1), workers=1)
    recs = tables.aggregate(rows)
    for md, n_ratios in ((tables.markdown(recs), 3), (tables.markdown_compact(recs), 2)):
        head = _cells(md.splitlines()[0])
        assert len(head) == len(set(head)), head  # no two columns with the same header
        ratios = [h for h in head if "ours / thesis" in h]
        assert len(ratios) == n_ratios and "T_mission ours / thesis" in ratios
        assert "picker_wait_mean" not in head
    base = [r for r in recs if r["condition"] == "base" and r["work_model"] == "plain"][0]
    compact = tables.markdown_compact(recs).splitlines()
    head = _cells(compact[0])
    line = [ln for ln in compact if ln.startswith("| base | alliance | plain |")][0]
    ratio = float(_cells(line)[head.index("T_mission ours / thesis")])
    assert ratio == pytest.approx(base["T_mission"][0] / base["reference"][0], abs=0.005)
