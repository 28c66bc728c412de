"""PNG plots of experiment results (matplotlib, from the ``eval`` extra).

- :func:`plot_sweep`: a metric against a swept variable, one line per series (condition,
  policy and the other swept variables), 95 % CI error bars, and the thesis's
  published points when there are some (figures 7.2–7.5 of the thesis).
- :func:`plot_timeline`: cumulative completed tasks over time, one line per scenario
  (figure 7.6).
- :func:`plot_bars`: a metric per condition, one bar per policy, 95 % CI error bars
  (experiments without a swept variable, e.g. ``compare``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from alliance_marl.eval.tables import HEADERS


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on extras
        raise ImportError("plots need matplotlib: pip install 'alliance_marl[eval]'") from exc
    return plt


def plot_sweep(records: Sequence[dict[str, Any]], x: str, metric: str, path: str,
               title: str = "") -> str:
    """Write ``path`` (PNG) and return it."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    swept = [k for k in records[0] if k not in ("experiment", "condition", "policy", "seeds",
                                                  "reference", x)
             and not isinstance(records[0][k], tuple)]
    series: dict[tuple, list[dict[str, Any]]] = {}
    for r in records:
        series.setdefault((r["condition"], r["policy"], *[r[k] for k in swept]), []).append(r)
    for key, rs in series.items():
        rs = sorted(rs, key=lambda r: r[x])
        xs = [r[x] for r in rs]
        ys = [r[metric][0] for r in rs]
        es = [0.0 if math.isnan(r[metric][1]) else r[metric][1] for r in rs]
        label = " / ".join(str(k) for k in key if k not in ("base",))
        ax.errorbar(xs, ys, yerr=es, marker="o", ms=3, capsize=2, label=label)
    ref_idx = {"T_mission": 0, "T_task_mean": 1, "T_task_std": 2}.get(metric)
    if ref_idx is not None:
        pts = sorted({(r[x], r["reference"][ref_idx]) for r in records if r["reference"]})
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "k--s", ms=4,
                    label="thesis (published)")
    ax.set_xlabel(x)
    ax.set_ylabel(HEADERS.get(metric, metric))
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_timeline(timelines: dict[str, Sequence[float]], path: str, title: str = "") -> str:
    """``timelines`` maps a scenario to its task completion times [s]."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for name, times in timelines.items():
        ts = sorted(t for t in times if not math.isnan(t))
        ax.step([0.0, *ts], list(range(len(ts) + 1)), where="post", label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("completed tasks")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_bars(records: Sequence[dict[str, Any]], metric: str, path: str,
              title: str = "") -> str:
    """Grouped bars: conditions on the x axis, one bar per policy (in record order)."""
    plt = _plt()
    conds = list(dict.fromkeys(r["condition"] for r in records))
    pols = list(dict.fromkeys(r["policy"] for r in records))
    cell = {(r["condition"], r["policy"]): r[metric] for r in records}
    width = 0.8 / max(len(pols), 1)
    fig, ax = plt.subplots(figsize=(max(6.4, 1.1 * len(conds) * len(pols) * 0.35), 4.2),
                           dpi=110)
    for k, pol in enumerate(pols):
        xs = [i + (k - (len(pols) - 1) / 2) * width for i in range(len(conds))]
        vals = [cell.get((c, pol), (math.nan, math.nan, 0)) for c in conds]
        ys = [v[0] for v in vals]
        es = [0.0 if math.isnan(v[1]) else v[1] for v in vals]
        ax.bar(xs, ys, width=width, yerr=es, capsize=2, label=pol)
    ax.set_xticks(range(len(conds)), conds)
    ax.set_ylabel(HEADERS.get(metric, metric))
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=min(len(pols), 3))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
