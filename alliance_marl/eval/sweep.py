"""Run experiment grids: a local process pool (default) or Ray tasks.

Each job (a plain dict from :meth:`Experiment.jobs`) runs one episode in a worker
through :func:`run_job`; the result rows are returned in job order, so both backends
give identical results for the same seeds. A progress bar (tqdm, when installed)
shows on stderr.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from alliance_marl.eval.runner import run_episode


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of a job dict → its result row (job columns, then metrics; with
    ``job["completion_times"]`` also the tasks' completion times)."""
    metrics = run_episode(job.get("policy_name", job["policy"]), env_id=job["env_id"],
                          preset=job["preset"], seed=job["seed"], overrides=job["overrides"],
                          policy_kwargs=job.get("policy_kwargs"),
                          completion_times=bool(job.get("completion_times")))
    row = {"experiment": job["experiment"], "condition": job["condition"],
           "policy": job["policy"], "seed": job["seed"], **job["columns"]}
    row.update(metrics)
    return row


def _progress(total: int, desc: str):
    try:
        from tqdm import tqdm
    except ImportError:
        return _Ticker(total, desc)
    return tqdm(total=total, desc=desc, file=sys.stderr, leave=False,
                disable=not sys.stderr.isatty())


class _Ticker:
    """Minimal progress report when tqdm is absent."""

    def __init__(self, total: int, desc: str) -> None:
        self.total, self.n, self.desc = total, 0, desc

    def update(self, k: int = 1) -> None:
        self.n += k
        if sys.stderr.isatty():
            print(f"\r{self.desc}: {self.n}/{self.total}", end="", file=sys.stderr)

    def close(self) -> None:
        if sys.stderr.isatty():
            print(file=sys.stderr)


def run_jobs(jobs: Iterable[dict[str, Any]], workers: int | None = None,
             backend: str = "local", address: str | None = None, desc: str = "episodes",
             fn: Callable[[dict[str, Any]], dict[str, Any]] = run_job) -> list[dict[str, Any]]:
    """Run every job; rows come back in job order.

    ``backend="local"``: ``workers`` processes (default: CPU count; 1 = in-process).
    ``backend="ray"``: one Ray task per job on ``ray.init(address=address)`` (Ray core
    only; ``pip install 'alliance_marl[distributed]'``).
    """
    jobs = list(jobs)
    bar = _progress(len(jobs), desc)
    try:
        if backend == "ray":
            return _run_ray(jobs, address, bar, fn)
        if backend != "local":
            raise ValueError(f"backend {backend!r}: expected 'local' or 'ray'")
        workers = workers or os.cpu_count() or 1
        if workers == 1 or len(jobs) <= 1:
            out = []
            for j in jobs:
                out.append(fn(j))
                bar.update(1)
            return out
        with ProcessPoolExecutor(max_workers=workers) as pool:
            out = []
            for row in pool.map(fn, jobs, chunksize=max(1, len(jobs) // (workers * 8))):
                out.append(row)
                bar.update(1)
            return out
    finally:
        bar.close()


def _run_ray(jobs, address, bar, fn) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("--backend ray needs Ray: pip install 'alliance_marl[distributed]'"
                          ) from exc
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False,
                 include_dashboard=False)
    remote = ray.remote(fn)
    refs = [remote.remote(j) for j in jobs]
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=min(len(pending), 16))
        bar.update(len(done))
    return ray.get(refs)
