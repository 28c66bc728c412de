"""Helpers shared by the example scripts: the tiny-budget switch and the metric lines.

Each example prints one line per evaluated policy::

    METRICS <label> episodes=<n> F_ratio=<mean %> T_mission=<mean s> T_task_mean=<mean s>
            tasks=<completed>/<published> invalid_actions=<n> return=<mean team return>

(one line; ``nan`` where a mean has no value, e.g. no task completed).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Iterable, Mapping
from typing import Any

TINY_ENV = "ALLIANCE_MARL_EXAMPLE_TINY"
EVAL_SEED = 10_000
"""First evaluation seed: the package's held-out seeds (training uses seeds below it)."""


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--tiny", action="store_true",
                   help=f"a budget of seconds, for CI (same as {TINY_ENV}=1)")
    return p


def is_tiny(args: argparse.Namespace) -> bool:
    return bool(args.tiny) or os.environ.get(TINY_ENV, "").strip() not in ("", "0")


def _mean(vals: Iterable[float]) -> float:
    v = [float(x) for x in vals if x is not None and not math.isnan(float(x))]
    return sum(v) / len(v) if v else math.nan


def metric_line(label: str, rows: list[Mapping[str, Any]]) -> str:
    """The METRICS line of ``rows`` (one ``env.unwrapped.metrics()`` dict per episode,
    each with a ``return`` entry added)."""
    done = sum(int(r["tasks_completed"]) for r in rows)
    pub = sum(int(r["tasks_published"]) for r in rows)
    return (f"METRICS {label} episodes={len(rows)} "
            f"F_ratio={_mean(r['F_ratio'] for r in rows):.2f} "
            f"T_mission={_mean(r['T_mission'] for r in rows):.1f} "
            f"T_task_mean={_mean(r['T_task_mean'] for r in rows):.1f} "
            f"tasks={done}/{pub} "
            f"invalid_actions={sum(int(r['invalid_actions']) for r in rows)} "
            f"return={_mean(r['return'] for r in rows):.3f}")
