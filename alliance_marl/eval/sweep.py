"""Run experiment grids: a local pool of worker processes (default) or Ray tasks.

Each job (a plain dict from :meth:`Experiment.jobs`) runs one episode through
:func:`run_job`; the result rows are returned in job order, so every backend and
worker count gives identical results for the same seeds. With ``batch`` (the
default of :func:`alliance_marl.eval.report.run_experiments`, not of :func:`run_jobs`
here) the jobs of one env config go to a worker together and run as one vector env
where its compiled batch step can (:func:`alliance_marl.policies.rollout.run_job_group`):
the same rows, but for ``wall_time``. The pool, its handling of dead workers,
interrupts, ``on_row`` and ``skip`` are
:func:`alliance_marl.util.jobs.run_jobs` (its docstring); :func:`run_job` is
:func:`alliance_marl.policies.rollout.run_job`. Both are re-exported here.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from alliance_marl.policies.rollout import grouping, run_job
from alliance_marl.util import jobs as _jobs
from alliance_marl.util.jobs import (  # noqa: F401 - re-exported
    PROGRESS_EVERY,
    RAY_CONNECT_TIMEOUT,
    RETRIES,
    Interrupted,
    JobsFailed,
    _check_address,
)

__all__ = ["run_job", "run_jobs", "job_key", "JobsFailed", "Interrupted", "RETRIES"]


def run_jobs(jobs: Iterable[dict[str, Any]], workers: int | None = None,
             backend: str = "local", address: str | None = None, desc: str = "episodes",
             fn: Callable[[dict[str, Any]], dict[str, Any]] = run_job, *,
             on_row: Callable[[int, dict[str, Any]], None] | None = None,
             skip: Mapping[int, dict[str, Any]] | None = None,
             retries: int = RETRIES, batch: bool = False) -> list[dict[str, Any]]:
    """Run every job (by default one episode each, :func:`run_job`); rows come back in
    job order (see :func:`alliance_marl.util.jobs.run_jobs`). ``batch``: the episode
    jobs of one env config together (module docstring; ``fn`` must be
    :func:`run_job`)."""
    if batch and fn is not run_job:
        raise ValueError("run_jobs: batch runs episode jobs (fn=run_job) only")
    return _jobs.run_jobs(jobs, fn, workers, backend, address, desc, on_row=on_row,
                          skip=skip, retries=retries, **grouping(batch))


def job_key(job: Mapping[str, Any]) -> str:
    """A stable key of a job: readable fields, then a hash of the whole job dict."""
    text = json.dumps(job, sort_keys=True, default=repr)
    h = hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]
    return "/".join(str(job.get(k, "")) for k in ("experiment", "condition", "policy",
                                                  "seed")) + "/" + h
