"""numba's cache kept in step with the compiled sources (envs/core/jit_cache.py)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from alliance_marl.envs.core import jit_cache


def _files(tmp_path, **texts):
    out = []
    for name, text in texts.items():
        p = tmp_path / f"{name}.py"
        p.write_text(textwrap.dedent(text))
        out.append(p)
    return out


def _cached(folder, *names):
    folder.mkdir(exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"x")


def test_refresh_drops_the_sources_cache_once_per_change(tmp_path):
    files = _files(tmp_path, a="x = 1\n", b="y = 2\n")
    stamp = tmp_path / "stamp" / jit_cache.STAMP
    cache = tmp_path / "__pycache__"
    ours = ("a.f-3.py311.nbi", "a.f-3.py311.1.nbc", "b.g-1.py311.nbi")
    others = ("c.h-1.py311.nbi", "a.cpython-311.pyc", "ab.k-2.py311.nbi")
    _cached(cache, *ours, *others)
    assert jit_cache.refresh(files, stamp)  # no stamp yet: dropped
    assert sorted(p.name for p in cache.iterdir()) == sorted(others)
    assert stamp.read_text().strip() == jit_cache.digest(files)

    _cached(cache, *ours)
    assert not jit_cache.refresh(files, stamp)  # same sources: kept
    assert all((cache / n).exists() for n in ours)

    files[1].write_text("y = 3\n")  # one edited: every source's cache dropped
    assert jit_cache.refresh(files, stamp)
    assert sorted(p.name for p in cache.iterdir()) == sorted(others)
    assert stamp.read_text().strip() == jit_cache.digest(files)


def test_refresh_does_nothing_where_the_stamp_cannot_be_written(tmp_path):
    files = _files(tmp_path, a="x = 1\n")
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    _cached(tmp_path / "__pycache__", "a.f-3.py311.nbi")
    assert not jit_cache.refresh(files, blocker / "sub" / jit_cache.STAMP)
    assert (tmp_path / "__pycache__" / "a.f-3.py311.nbi").exists()


def test_the_package_sources_are_the_compiled_ones():
    names = {p.name for p in jit_cache.source_files()}
    assert {"kernels.py", "radio.py", "world.py", "batched.py", "timed_batched.py",
            "typed_lists.py", "kernel.py"} <= names


_RUN = """
import sys
sys.path.insert(0, {root!r})
if {refresh}:
    from pathlib import Path
    from alliance_marl.envs.core import jit_cache
    files = [Path({root!r}) / "callee.py", Path({root!r}) / "caller.py"]
    jit_cache.refresh(files, Path({root!r}) / "stamp" / jit_cache.STAMP)
import caller
print(caller.g())
"""


def _run(tmp_path, refresh: bool) -> str:
    code = _RUN.format(root=str(tmp_path), refresh=refresh)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True)
    return out.stdout.strip()


def test_a_cached_caller_is_compiled_again_after_its_callee_changed(tmp_path):
    """A cached function that calls one from another file (which numba does not check)
    runs the edited callee once the sources are refreshed."""
    _files(tmp_path, callee="""
        import numba

        @numba.njit(cache=True)
        def f():
            return 1
        """, caller="""
        import numba
        from callee import f

        @numba.njit(cache=True)
        def g():
            return f() + 10
        """)
    assert _run(tmp_path, refresh=True) == "11"
    assert list((tmp_path / "__pycache__").glob("caller.g-*.nbi"))  # cached
    (tmp_path / "callee.py").write_text((tmp_path / "callee.py").read_text()
                                        .replace("return 1", "return 2"))
    assert _run(tmp_path, refresh=True) == "12"
