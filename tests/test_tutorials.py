"""The tutorials' code runs against the current code.

Every ```` ```python ```` and ```` ```bash ```` block of ``docs/tutorials/*.md`` runs, in
page order, in a fresh interpreter per page whose working directory is a temporary
folder: the Python blocks of a page share one namespace, the shell blocks run with
``bash -euo pipefail`` and this interpreter's ``bin`` folder first on ``PATH`` (so
``alliance-marl`` and ``python`` are this environment's). A block fails the test if
it raises or exits non-zero.

A MyST comment line ``% test: slow (reason)`` right before a block moves it to
:func:`test_tutorial_slow_blocks`, marked ``slow`` (CI runs it; ``-m "not slow"``
skips it). The training tutorial's reinforcement-learning commands are marked so:
with their tiny budgets they learn nothing and run in seconds, but importing torch
and building the SB3 models for each of them would take the page test past its
budget. A slow block must not need what the page's other blocks made.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = ROOT / "docs" / "tutorials"
PAGES = sorted(p for p in TUTORIALS.glob("*.md") if p.name != "index.md")
RUN_LANGS = ("python", "bash")
FENCE = re.compile(r"^```(?P<lang>[^\s`]*)[^\n]*\n(?P<code>.*?)^```[ \t]*$", re.M | re.S)
MARK = re.compile(r"^% test: (?P<kind>\w+) \((?P<why>[^)]+)\)[ \t]*$")

# Run in the child interpreter: the blocks of one page, given as a JSON file.
RUNNER = r"""
import json, subprocess, sys, time
blocks = json.load(open(sys.argv[1], encoding="utf-8"))
ns = {"__name__": "__tutorial__"}
for b in blocks:
    t0 = time.perf_counter()
    print(f"--- {b['where']} ({b['lang']})", flush=True)
    if b["lang"] == "python":
        exec(compile(b["code"], b["where"], "exec"), ns)
    else:
        subprocess.run(["bash", "-euo", "pipefail", "-c", b["code"]], check=True)
    print(f"--- {b['where']}: {time.perf_counter() - t0:.1f} s", flush=True)
"""


def blocks(page: Path) -> list[dict]:
    """The fenced blocks of ``page`` that run: ``lang``, ``code``, ``where`` and
    ``mark`` (``None`` or the kind of a ``% test: KIND (why)`` line before it)."""
    text = page.read_text(encoding="utf-8")
    out = []
    for m in FENCE.finditer(text):
        lang = m.group("lang")
        line = text.count("\n", 0, m.start()) + 1
        before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        mark = MARK.match(before)
        if lang not in RUN_LANGS:
            assert mark is None, f"{page.name}:{line}: a test mark on a ```{lang} block"
            continue
        if before.startswith("% test"):
            assert mark, f"{page.name}:{line - 1}: expected '% test: slow (reason)'"
        kind = mark.group("kind") if mark else None
        assert kind in (None, "slow"), f"{page.name}:{line - 1}: unknown test mark {kind!r}"
        out.append({"lang": lang, "code": m.group("code"), "mark": kind,
                    "where": f"{page.name}:{line}"})
    return out


def run_blocks(page_blocks: list[dict], tmp_path: Path) -> None:
    spec = tmp_path / "blocks.json"
    spec.write_text(json.dumps(page_blocks), encoding="utf-8")
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.run([sys.executable, "-c", RUNNER, str(spec)], cwd=work, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (f"exit {proc.returncode}\n--- stdout (end)\n"
                                  f"{proc.stdout[-6000:]}\n--- stderr (end)\n"
                                  f"{proc.stderr[-6000:]}")


def test_every_tutorial_has_code_and_no_unrun_shell_fences():
    assert {p.stem for p in PAGES} == {"env", "alliance", "training", "compare", "experiments"}
    for page in PAGES:
        fences = [m.group("lang") for m in FENCE.finditer(page.read_text(encoding="utf-8"))]
        # a shell or Python block under another name would silently not run
        assert not set(fences) & {"sh", "shell", "console", "py", "python3", "pycon", ""}, (
            page.name, fences)
        assert any(b["mark"] is None for b in blocks(page)), f"{page.name} runs no block"


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_tutorial_runs(page, tmp_path):
    run_blocks([b for b in blocks(page) if b["mark"] is None], tmp_path)


@pytest.mark.slow
def test_tutorial_slow_blocks(tmp_path):
    slow = [b for p in PAGES for b in blocks(p) if b["mark"] == "slow"]
    assert slow, "no block is marked slow; drop this test"
    run_blocks(slow, tmp_path)
