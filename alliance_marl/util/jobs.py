"""Run jobs (plain dicts) through a function: a local pool of worker processes
(default) or Ray tasks.

:func:`run_jobs` returns the result rows in job order, so every backend and worker
count gives identical results for the same jobs. A progress bar (tqdm, when installed)
shows on stderr. Experiments (:mod:`alliance_marl.eval.sweep`) and learners
(:mod:`alliance_marl.train`) run their episodes through it.

Faults (local pool)
    Each worker is a process that runs one job (or one group, below) at a time, so the
    runner knows which jobs a worker held when it died. A worker that dies (killed, out
    of memory, a crash in native code) is replaced and its job retried, at most
    ``retries`` times;
    then the job is reported as failed and the others still run. A job that raises a
    Python exception fails at once (it would raise again). Failed jobs end the run
    with :class:`JobsFailed`, which carries the rows that did finish.
    Workers ignore SIGINT (Ctrl-C reaches the whole process group; the parent decides)
    and exit by themselves when the run's process dies (a pipe they watch closes). On
    SIGINT or SIGTERM the parent stops its workers and raises :class:`Interrupted`.
Durability
    ``on_row(index, row)`` is called in the parent as each job finishes, in completion
    order (:func:`alliance_marl.eval.report.run_experiments` appends it to its
    journal there). ``skip`` maps job indices to rows already known (a resumed run):
    those jobs are not run.

Groups
    With ``group`` (a key of a job) and ``group_fn``, jobs of the same key go to a
    worker together, and ``group_fn(list of jobs)`` returns their rows in that order
    (:func:`alliance_marl.policies.rollout.run_job_group` runs them as one vector env).
    The jobs of a key are split evenly into chunks of at most ``group_size``, and of at
    most a ``workers``-th of a key's jobs when there would be fewer groups than
    workers, so that every worker gets a share. A job whose key is None, and each job
    of a chunk smaller than ``group_min`` (a vector env of two or three episodes is
    slower than running them one by one), runs alone through ``fn``. Rows, ``on_row``
    and ``skip`` stay per job; a group whose worker died is retried whole, and a group
    that fails (raises, or returns the wrong number of rows) fails all its jobs.

The function must be importable by name in a fresh process (a module-level function):
the pool's workers start with ``forkserver`` or ``spawn``, and Ray ships it to its
workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from multiprocessing.connection import wait
from typing import Any

__all__ = ["run_jobs", "JobsFailed", "Interrupted", "RETRIES"]

RETRIES = 2
"""Times a job is retried after its worker died."""
GROUP_SIZE = 64
"""Most jobs of one group run together (``run_jobs(group=...)``)."""
GROUP_MIN = 4
"""Fewest jobs of one group run together; smaller chunks go out job by job. With
ALLIANCE on the vector env's compiled step, a batch of 2 took 1.3-1.7x as long as its
episodes one by one, 3 0.95-1.2x, 4 0.8-0.9x and 8 0.5-0.6x (default orchard and
thesis-2)."""


class JobsFailed(RuntimeError):
    """Some jobs failed; ``rows`` holds the finished ones (None for failed jobs) and
    ``failures`` ``{index: reason}``."""

    def __init__(self, failures: Mapping[int, str], rows: list[Any]) -> None:
        self.failures = dict(failures)
        self.rows = rows
        first = next(iter(self.failures.items()))
        super().__init__(f"{len(self.failures)} of {len(rows)} jobs failed; job {first[0]}: "
                         f"{first[1].strip().splitlines()[-1] if first[1].strip() else ''}")


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the run; ``rows`` holds the finished ones."""

    def __init__(self, signum: int, rows: list[Any]) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.rows = rows


PROGRESS_EVERY = 30.0
"""Seconds between plain progress lines when stderr is not a terminal."""


def _progress(total: int, desc: str):
    """tqdm on a terminal; otherwise (a log file, CI) a plain line every
    :data:`PROGRESS_EVERY` seconds, so long runs are not silent."""
    if sys.stderr.isatty():
        try:
            from tqdm import tqdm
        except ImportError:
            pass
        else:
            return tqdm(total=total, desc=desc, file=sys.stderr, leave=False)
    return _Ticker(total, desc)


class _Ticker:
    """Progress without tqdm: ``\r`` updates on a terminal, else timed lines."""

    def __init__(self, total: int, desc: str, every: float = PROGRESS_EVERY) -> None:
        self.total, self.n, self.desc, self.every = total, 0, desc, every
        self.tty = sys.stderr.isatty()
        self.t0 = self.last = time.monotonic()
        self.start_n: int | None = None

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.start_n is None:  # run_jobs's first update counts the rows already known
            self.start_n = self.n
            return
        if self.tty:
            print(f"\r{self.desc}: {self.n}/{self.total}", end="", file=sys.stderr)
            return
        now = time.monotonic()
        if now - self.last >= self.every or (self.n == self.total and self.n):
            self.last = now
            el = now - self.t0
            done = self.n - (self.start_n or 0)
            left = (self.total - self.n) * el / done if done else float("nan")
            eta = f", about {left:.0f} s left" if left == left and self.n < self.total \
                else ""
            print(f"[{self.desc}] {self.n}/{self.total} ({100 * self.n / max(self.total, 1):.0f}"
                  f" %), {el:.0f} s{eta}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def run_jobs(jobs: Iterable[dict[str, Any]], fn: Callable[[dict[str, Any]], Any],
             workers: int | None = None, backend: str = "local", address: str | None = None,
             desc: str = "jobs", *,
             on_row: Callable[[int, dict[str, Any]], None] | None = None,
             skip: Mapping[int, dict[str, Any]] | None = None,
             retries: int = RETRIES,
             group: Callable[[dict[str, Any]], Any] | None = None,
             group_fn: Callable[[list[dict[str, Any]]], list[Any]] | None = None,
             group_size: int = GROUP_SIZE,
             group_min: int = GROUP_MIN) -> list[dict[str, Any]]:
    """``fn(job)`` for every job; rows come back in job order (see the module
    docstring). With ``group`` and ``group_fn``: jobs of one key run together
    (module docstring, Groups).

    ``backend="local"``: ``workers`` processes (default: CPU count; 1 = in this
    process). ``backend="ray"``: one Ray task per job (or group) on
    ``ray.init(address=address)``
    (Ray core only; ``pip install 'alliance_marl[distributed]'``); Ray retries tasks
    whose worker died itself.
    """
    jobs = list(jobs)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"workers = {workers!r}: expected an integer >= 1")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries = {retries!r}: expected an integer >= 0")
    if backend not in ("local", "ray"):
        raise ValueError(f"backend {backend!r}: expected 'local' or 'ray'")
    rows: list[Any] = [None] * len(jobs)
    for i, r in (skip or {}).items():
        rows[i] = r
    todo = [i for i in range(len(jobs)) if rows[i] is None]
    bar = _progress(len(jobs), desc)
    bar.update(len(jobs) - len(todo))

    def done(i: int, row: dict[str, Any]) -> None:
        rows[i] = row
        if on_row is not None:
            on_row(i, row)
        bar.update(1)

    units, unit_fn, unit_done, names = jobs, fn, done, None
    if group is not None:
        if group_fn is None:
            raise ValueError("run_jobs: group needs group_fn")
        for name, v in (("group_size", group_size), ("group_min", group_min)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} = {v!r}: expected an integer >= 1")
        members = _groups(jobs, todo, group, group_size, group_min, workers or _cpus())
        units = [(fn, group_fn, [jobs[i] for i in m]) for m in members]
        unit_fn = _run_unit

        def unit_done(u: int, out: list[Any]) -> None:
            for i, row in zip(members[u], out, strict=True):
                done(i, row)

        def names(u: int) -> str:
            m = members[u]
            if len(m) == 1:
                return f"job {m[0]}"
            ids = ", ".join(map(str, m)) if len(m) <= 6 else f"{m[0]}, {m[1]}, ..., {m[-1]}"
            return f"the group of {len(m)} jobs {ids}"

        todo = list(range(len(units)))
    try:
        if backend == "ray":
            _run_ray(units, todo, address, unit_done, unit_fn)
        else:
            workers = workers or _cpus()
            if workers == 1 or len(todo) <= 1:
                for i in todo:
                    unit_done(i, unit_fn(units[i]))
            else:
                failures = _Pool(min(workers, len(todo)), unit_fn, retries, names).run(
                    units, todo, unit_done, rows)
                if failures and group is not None:  # per job, as without groups
                    failures = {i: why for u, why in failures.items() for i in members[u]}
                if failures:
                    raise JobsFailed(failures, rows)
    finally:
        bar.close()
    return rows


def _cpus() -> int:
    return os.cpu_count() or 1


def _groups(jobs: list[dict[str, Any]], todo: list[int], key: Callable[[dict[str, Any]], Any],
            group_size: int, group_min: int = 1, workers: int = 1) -> list[list[int]]:
    """The jobs ``todo`` by ``key``, in order of first appearance, each key's split
    evenly into chunks (job order inside each) of at most ``group_size`` jobs, and of at
    most a ``workers``-th of them when there would be fewer groups than workers; a job
    whose key is None, and each job of a chunk smaller than ``group_min``, is a group
    of its own."""
    by: dict[Any, list[int]] = {}
    for i in todo:
        k = key(jobs[i])
        by.setdefault(("alone", i) if k is None else ("key", k), []).append(i)

    def split(share: int) -> list[list[int]]:
        out: list[list[int]] = []
        for m in by.values():
            cap = min(group_size, -(-len(m) // share))
            n = -(-len(m) // cap)  # chunks
            for c in range(n):
                chunk = m[len(m) * c // n:len(m) * (c + 1) // n]
                out.extend([chunk] if len(chunk) >= group_min else [[i] for i in chunk])
        return out

    out = split(1)
    return out if len(out) >= workers else split(workers)


def _run_unit(unit: tuple[Callable, Callable, list[dict[str, Any]]]) -> list[Any]:
    """A group's rows: ``fn(job)`` for a job alone, else ``group_fn(jobs)``, checked."""
    fn, group_fn, jobs = unit
    if len(jobs) == 1:
        return [fn(jobs[0])]
    out = list(group_fn(jobs))
    if len(out) != len(jobs):
        raise RuntimeError(f"group_fn returned {len(out)} rows for a group of {len(jobs)} "
                           "jobs")
    return out


# --------------------------------------------------------------------------- local pool


def _watch_parent(lifeline: Any) -> None:
    """Exit this worker when the run's process is gone: it holds the other end of
    ``lifeline`` and never writes to it, so reading returns only when that process has
    exited (its descriptors close at exit, before it is reaped)."""
    try:
        lifeline.recv()
    except (EOFError, OSError):
        pass
    os._exit(3)


def _worker(conn: Any, lifeline: Any, fn: Callable[[dict[str, Any]], Any]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threading.Thread(target=_watch_parent, args=(lifeline,), daemon=True).start()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        i, job = msg
        try:
            out = (i, True, fn(job))
        except BaseException:  # noqa: BLE001 - reported to the parent, which decides
            out = (i, False, traceback.format_exc())
        try:
            conn.send(out)
        except (BrokenPipeError, OSError):
            return


class _Pool:
    """Worker processes, one job each at a time (see the module docstring)."""

    def __init__(self, n: int, fn: Callable[[dict[str, Any]], Any], retries: int,
                 names: Callable[[int], str] | None = None) -> None:
        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        self.ctx = mp.get_context(method)
        self.n, self.fn, self.retries = n, fn, retries
        self.names = names or (lambda i: f"job {i}")
        self.procs: dict[int, tuple[Any, Any]] = {}  # worker id -> (process, conn)
        self.lifelines: dict[int, Any] = {}  # worker id -> the end it never reads
        self._next = 0

    def _spawn(self) -> int:
        parent, child = self.ctx.Pipe()
        life_r, life_w = self.ctx.Pipe(duplex=False)
        p = self.ctx.Process(target=_worker, args=(child, life_r, self.fn), daemon=True)
        p.start()
        child.close()
        life_r.close()
        wid = self._next
        self._next += 1
        self.procs[wid] = (p, parent)
        self.lifelines[wid] = life_w
        return wid

    def _drop(self, wid: int) -> None:
        p, conn = self.procs.pop(wid)
        p.join(timeout=1.0)
        conn.close()
        self.lifelines.pop(wid).close()

    def run(self, jobs: list[dict[str, Any]], todo: list[int],
            done: Callable[[int, Any], None], rows: list[Any]) -> dict[int, str]:
        queue = list(reversed(todo))
        busy: dict[int, int] = {}  # worker id -> job index
        tries = dict.fromkeys(todo, 0)
        failures: dict[int, str] = {}
        caught: list[int] = []

        def on_signal(signum: int, frame: Any) -> None:
            caught.append(signum)

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for _ in range(self.n):
                self._spawn()
            while queue or busy:
                if caught:
                    raise Interrupted(caught[0], rows)
                for wid, (p, _conn) in list(self.procs.items()):
                    if wid not in busy and not p.is_alive():  # died while idle
                        self._drop(wid)
                        self._spawn()
                for wid, (_p, conn) in list(self.procs.items()):
                    if wid not in busy and queue:
                        i = queue.pop()
                        try:
                            conn.send((i, jobs[i]))
                            busy[wid] = i
                        except (BrokenPipeError, OSError):
                            queue.append(i)
                conns = {self.procs[w][1]: w for w in busy}
                sentinels = {self.procs[w][0].sentinel: w for w in busy}
                ready = wait(list(conns) + list(sentinels), timeout=0.5)
                for obj in ready:
                    wid = conns.get(obj, sentinels.get(obj))
                    if wid is None or wid not in busy:
                        continue
                    p, conn = self.procs[wid]
                    msg = None
                    if conn.poll():
                        try:
                            msg = conn.recv()
                        except (EOFError, OSError):
                            msg = None
                    i = busy.pop(wid)
                    if msg is not None:
                        _, ok, payload = msg
                        if ok:
                            done(i, payload)
                        else:
                            failures[i] = payload
                        continue
                    # the worker died holding job i: replace it, retry the job
                    self._drop(wid)
                    tries[i] += 1
                    if tries[i] > self.retries:
                        failures[i] = (f"worker died (exit code {p.exitcode}) on each of "
                                       f"{tries[i]} attempts")
                    else:
                        print(f"[sweep] worker died (exit code {p.exitcode}) running "
                              f"{self.names(i)}; retry {tries[i]} of {self.retries}",
                              file=sys.stderr, flush=True)
                        queue.append(i)
                    if queue or busy:
                        self._spawn()
            return failures
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.close()

    def close(self) -> None:
        for _p, conn in self.procs.values():
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        deadline = time.monotonic() + 2.0
        for p, conn in self.procs.values():
            p.join(timeout=max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.terminate()
                p.join(timeout=1.0)
            if p.is_alive():
                p.kill()
                p.join(timeout=1.0)
            conn.close()
        for life in self.lifelines.values():
            life.close()
        self.procs.clear()
        self.lifelines.clear()


# --------------------------------------------------------------------------- ray

RAY_CONNECT_TIMEOUT = 10.0
"""Seconds to wait for a Ray head at ``--address host:port`` before giving up."""


def _check_address(address: str | None) -> None:
    """Fail fast when a ``host:port`` Ray address does not accept connections (Ray's
    own connect loop can wait for minutes)."""
    if not address or address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address {address!r}: expected host:port, 'auto' or ray://...")
    try:
        socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT).close()
    except OSError as exc:
        raise ConnectionError(f"no Ray head at {address} ({exc}; waited at most "
                              f"{RAY_CONNECT_TIMEOUT:.0f} s)") from None


def _run_ray(jobs, todo, address, done, fn) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("--backend ray needs Ray: pip install 'alliance_marl[distributed]'"
                          ) from exc
    if not ray.is_initialized():
        _check_address(address)
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False,
                 include_dashboard=False)
    remote = ray.remote(fn)
    index = {}
    for i in todo:
        index[remote.remote(jobs[i])] = i
    pending = list(index)
    while pending:
        ready, pending = ray.wait(pending, num_returns=min(len(pending), 16))
        for ref in ready:
            done(index[ref], ray.get(ref))
