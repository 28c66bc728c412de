"""Durable experiments: the episode journal, --resume, the clobber refusal, workers
that die, SIGINT mid-run and workers whose parent dies."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from alliance_marl.eval.experiments import Condition, Experiment
from alliance_marl.eval.report import JOURNAL, Journal, OutputExists, run_experiments
from alliance_marl.eval.sweep import JobsFailed, run_jobs

TINY = Experiment("tiny", "timed_tasks_v0", "thesis-1", "tiny grid",
                  conditions=(Condition("a"), Condition("b", {"loss_prob": 0.3})),
                  grid=(("n_robots", (1, 2)),), seeds=3, x="n_robots")
WALL = ("wall_time",)


def _csv(path):
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k not in WALL} for r in csv.DictReader(fh)]


def _tables(path):
    return [ln for ln in open(path).read().splitlines() if "wall time" not in ln]


def test_journal_resume_and_clobber_refusal(tmp_path):
    full = tmp_path / "full"
    run_experiments([TINY], out=str(full), workers=1, make_plots=False, quiet=True)
    lines = open(full / JOURNAL).read().splitlines()
    assert len(lines) == 12
    with pytest.raises(OutputExists, match="--resume"):
        run_experiments([TINY], out=str(full), workers=1, make_plots=False, quiet=True)
    # a run cut after 5 episodes, the last journal line half written
    part = tmp_path / "part"
    part.mkdir()
    with open(part / JOURNAL, "w") as fh:
        fh.write("\n".join(lines[:5]) + "\n" + lines[5][: len(lines[5]) // 2])
    res = run_experiments([TINY], out=str(part), workers=2, make_plots=False, quiet=True,
                          resume=True)
    assert res["resumed"] == 5
    assert _csv(part / "results.csv") == _csv(full / "results.csv")
    assert _tables(part / "tables.md") == _tables(full / "tables.md")
    assert len(Journal(str(part / JOURNAL)).read()) == 12
    (full / "tables.tex").write_text("stale")
    res = run_experiments([TINY], out=str(full), workers=1, make_plots=False, quiet=True,
                          overwrite=True)
    assert not (full / "tables.tex").exists()  # the old run's outputs are gone
    assert res["resumed"] == 0 and len(open(full / JOURNAL).read().splitlines()) == 12
    with pytest.raises(ValueError, match="seeds"):
        run_experiments([TINY], seeds=0, out=str(tmp_path / "z"), quiet=True)
    assert not (tmp_path / "z").exists()


def _die_once(job):
    """Kill this worker the first time it runs seed 1 (a marker file says it did)."""
    marker = os.path.join(job["dir"], f"died-{job['seed']}")
    if job["seed"] in job["die"] and (job["always"] or not os.path.exists(marker)):
        open(marker, "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    return {"seed": job["seed"], "pid": os.getpid()}


def test_a_killed_worker_is_replaced_and_its_job_retried(tmp_path):
    jobs = [{"seed": s, "dir": str(tmp_path), "die": [1], "always": False} for s in range(4)]
    rows = run_jobs(jobs, workers=2, fn=_die_once)
    assert [r["seed"] for r in rows] == [0, 1, 2, 3]
    assert os.path.exists(tmp_path / "died-1")
    # a job that kills every worker it gets fails after the retries; the rest is kept
    jobs = [{"seed": s, "dir": str(tmp_path), "die": [2], "always": True} for s in range(4)]
    with pytest.raises(JobsFailed) as exc:
        run_jobs(jobs, workers=2, fn=_die_once, retries=1)
    assert list(exc.value.failures) == [2] and "2 attempts" in exc.value.failures[2]
    assert [r and r["seed"] for r in exc.value.rows] == [0, 1, None, 3]


SCRIPT = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, {root!r})
    from alliance_marl.eval.sweep import run_jobs
    from tests.eval.test_durable import _slow
    jobs = [{{"seed": s, "dir": {d!r}}} for s in range(8)]
    run_jobs(jobs, workers=2, fn=_slow, on_row=lambda i, r: print("row", i, flush=True))
""")


def _slow(job):
    with open(os.path.join(job["dir"], f"pid-{job['seed']}"), "w") as fh:
        fh.write(str(os.getpid()))
    time.sleep(0.5 if job["seed"] < 2 else 30)
    return {"seed": job["seed"]}


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie waiting for its reaper is gone too
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _start(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    p = subprocess.Popen([sys.executable, "-c", SCRIPT.format(root=root, d=str(tmp_path))],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=root)
    deadline = time.time() + 60
    while time.time() < deadline and len(list(tmp_path.glob("pid-*"))) < 4:
        time.sleep(0.1)
    assert len(list(tmp_path.glob("pid-*"))) >= 4, p.stderr.read() if p.poll() else ""
    pids = {int(f.read_text()) for f in tmp_path.glob("pid-*")}
    return p, pids


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_signals_stop_the_workers(tmp_path, sig):
    """SIGINT / SIGTERM: the parent stops its workers and exits; SIGKILL of the
    parent: the workers notice and exit by themselves."""
    p, pids = _start(tmp_path)
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode != 0
    if sig != signal.SIGKILL:
        assert out.count("row") == 2 and "Interrupted" in err
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(x) for x in pids):
        time.sleep(0.2)
    assert not any(_alive(x) for x in pids)


def test_cli_sigint_keeps_rows_and_resume_finishes(tmp_path):
    out = tmp_path / "r"
    # --no-batch: each episode reaches the journal as it ends (a batch's at its end)
    cmd = [sys.executable, "-m", "alliance_marl.cli", "compare", "--conditions", "no-faults",
           "--policies", "alliance", "greedy", "--seeds", "4", "--workers", "2",
           "--no-plots", "--no-batch", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        if (out / JOURNAL).exists() and len(open(out / JOURNAL).readlines()) >= 3:
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    kept = len(Journal(str(out / JOURNAL)).read())
    if p.returncode == 0:  # it finished before the signal arrived
        pytest.skip("the run ended before SIGINT")
    assert p.returncode == 130 and "--resume" in err and kept >= 3
    assert not (out / "results.csv").exists()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--resume" in r.stderr  # refuses to clobber
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{kept} from the journal" in r.stdout
    ref = tmp_path / "ref"
    r2 = subprocess.run(cmd[:-1] + [str(ref)], capture_output=True, text=True, timeout=300)
    assert r2.returncode == 0
    assert _csv(out / "results.csv") == _csv(ref / "results.csv")
    assert _tables(out / "tables.md") == _tables(ref / "tables.md")


def _descendants(pid):
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [(pid, 0)]
    while todo:
        p, depth = todo.pop()
        for c in kids.get(p, []):
            out.append((c, depth + 1))
            todo.append((c, depth + 1))
    return out


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to find the workers")
def test_cli_run_survives_a_killed_worker(tmp_path):
    out, ref = tmp_path / "r", tmp_path / "ref"
    cmd = [sys.executable, "-m", "alliance_marl.cli", "compare", "--conditions", "no-faults",
           "--policies", "alliance", "greedy", "--seeds", "4", "--workers", "2",
           "--no-plots", "--no-batch", "--out"]
    p = subprocess.Popen(cmd + [str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    deadline, victim = time.time() + 120, None
    while time.time() < deadline and victim is None and p.poll() is None:
        # the workers are the fork server's children (depth 2), once a row is written
        rows = len(open(out / JOURNAL).readlines()) if (out / JOURNAL).exists() else 0
        deep = [c for c, d in _descendants(p.pid) if d == 2]
        if rows >= 1 and deep:
            victim = deep[0]
            os.kill(victim, signal.SIGKILL)
        time.sleep(0.05)
    stdout, stderr = p.communicate(timeout=300)
    if victim is None:
        pytest.skip("the run ended before a worker could be killed")
    assert p.returncode == 0, stderr
    r = subprocess.run(cmd + [str(ref)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0
    assert _csv(out / "results.csv") == _csv(ref / "results.csv")
