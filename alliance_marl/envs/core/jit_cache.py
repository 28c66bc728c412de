"""numba's on-disk cache kept in step with the package's compiled sources.

numba checks a cached function against its own source file only (a hash of that
file), not against the files of the functions it calls or inlines, nor the constants
it read from other modules. The compiled steps here are built across
files: the orchard's batch step inlines the radio's and the world's functions, the
timed batch step compiles the kernels of :mod:`.kernels` into its own code. After an
edit to :mod:`.radio`, say, numba would load the batch step's cached machine code with
the old radio in it.

:func:`refresh` closes that gap. It keeps a digest of every source file that compiled
code is built from (:data:`SOURCES`: this package's ``envs/core`` and
``policies/alliance``) in a stamp file beside numba's cache. When the digest differs
from the stamped one (a source was edited, or there is no stamp yet), it deletes
numba's cache files of all those sources, wherever numba keeps them (``__pycache__``
beside the source, or ``NUMBA_CACHE_DIR``); numba compiles them again on first use.
This runs once per process, when :mod:`alliance_marl.envs.core` is imported, before
anything compiled is loaded, under a file lock, so that parallel processes (test
workers, pool workers) delete once. Where the stamp's folder cannot be written (an
installed copy, whose sources do not change), it does nothing.
``ALLIANCE_MARL_JIT_CACHE_CHECK=0`` turns it off.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[2]  # alliance_marl/
SOURCES = ("envs/core", "policies/alliance")
"""The folders (under the package) whose ``.py`` files compiled code is built from."""
STAMP = "jit-sources.sha256"
"""The stamp file's name, in ``envs/core/__pycache__``."""


def source_files(root: Path = _PACKAGE, folders: tuple[str, ...] = SOURCES) -> list[Path]:
    """The ``.py`` files of ``folders`` under ``root``, sorted."""
    return sorted(p for f in folders for p in (root / f).glob("*.py"))


def digest(files: list[Path]) -> str:
    """SHA-256 over the files' names and contents."""
    h = hashlib.sha256()
    for p in files:
        h.update(p.name.encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def refresh(files: list[Path] | None = None, stamp: Path | None = None) -> bool:
    """Delete numba's cache files of ``files`` (default :func:`source_files`) when their
    digest differs from the one in ``stamp`` (default
    ``envs/core/__pycache__/jit-sources.sha256``), then write the new digest. Returns
    whether the digest had changed; False, with nothing changed, when the stamp's
    folder cannot be written."""
    files = source_files() if files is None else files
    stamp = _PACKAGE / "envs/core/__pycache__" / STAMP if stamp is None else stamp
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(stamp.with_suffix(".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return False
    try:
        _lock(fd)
        now = digest(files)
        try:
            old = stamp.read_text().strip()
        except OSError:
            old = ""
        if old == now:
            return False
        drop_cached(files)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        try:
            tmp.write_text(now + "\n")
            os.replace(tmp, stamp)
        except OSError:
            return False
        return True
    finally:
        os.close(fd)  # releases the lock


def cache_dir(source: Path) -> Path | None:
    """The folder where numba keeps the cache of functions defined in ``source`` (its
    first cache locator that applies), or None; ``__pycache__`` beside it if numba's
    locators cannot be read."""
    try:
        from numba.core.caching import _CacheImpl

        classes = _CacheImpl._locator_classes
    except (ImportError, AttributeError):  # a numba without these internals
        return source.parent / "__pycache__"
    for cls in classes:
        loc = cls.from_function(_probe, str(source))
        if loc is not None:
            return Path(loc.get_cache_path())
    return None


def drop_cached(files: list[Path]) -> int:
    """Delete numba's cache files (index ``.nbi`` and data ``.nbc``) of the functions
    defined in ``files``; returns how many were deleted."""
    n = 0
    for src in files:
        where = cache_dir(src)
        if where is None or not where.is_dir():
            continue
        for p in where.glob(f"{src.stem}.*"):
            if p.suffix in (".nbi", ".nbc"):
                try:
                    p.unlink()
                    n += 1
                except FileNotFoundError:
                    pass
    return n


def _probe() -> None:
    """A function for numba's cache locators, which read a function's first line."""


def _lock(fd: int) -> None:
    try:
        import fcntl
    except ImportError:  # no fcntl (Windows): unlocked; a race only costs a recompile
        return
    fcntl.flock(fd, fcntl.LOCK_EX)


def refresh_once() -> None:
    """:func:`refresh`, unless ``ALLIANCE_MARL_JIT_CACHE_CHECK`` is ``0``; a file that
    cannot be read (a source removed meanwhile) leaves the cache as it is."""
    if os.environ.get("ALLIANCE_MARL_JIT_CACHE_CHECK", "1") != "0":
        try:
            refresh()
        except OSError:
            pass
