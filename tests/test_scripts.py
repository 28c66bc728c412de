"""The developer scripts in ``scripts/`` that are not run by other tests."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "nrt_refcounts.py"


def _module():
    spec = importlib.util.spec_from_file_location("nrt_refcounts", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_nrt_refcounts_names_and_arguments():
    mod = _module()
    short = mod._short
    assert short("_ZN13alliance_marl4envs4core7batched13batch_step_pyB4v118B52c8") == \
        "alliance_marl.envs.core.batched.batch_step_py"
    assert short("::alliance_marl::envs::core::kernels::drive_begin_py[abi:v162](Array<")\
        == "alliance_marl.envs.core.kernels.drive_begin_py"
    assert short("") == "?"
    with pytest.raises(SystemExit) as exc:
        mod.main(["--num-envs", "0"])
    assert exc.value.code == 2


@pytest.mark.skipif(shutil.which("gdb") is None, reason="needs gdb")
def test_nrt_refcounts_counts_a_batch_step():
    run = subprocess.run([sys.executable, str(SCRIPT), "--num-envs", "2", "--steps", "3",
                          "--warmup", "5", "--callers", "3"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    m = re.search(r"NRT_incref ([\d,]+), NRT_decref ([\d,]+): ([\d.,]+) \+ ([\d.,]+)",
                  run.stdout)
    assert m, run.stdout
    inc, dec = (int(g.replace(",", "")) for g in m.groups()[:2])
    assert inc > 0 and dec > 0
    assert float(m.group(3).replace(",", "")) == pytest.approx(inc / 6, abs=0.05)
    callers = [line for line in run.stdout.splitlines() if line.startswith("  ")]
    assert len(callers) == 3 and any("alliance_marl" in line for line in callers)
