"""Metric tables: aggregate result rows over seeds (mean ± 95 % CI) and write Markdown,
CSV and LaTeX.

- :func:`markdown_compact` is the table to read first: F_ratio, T_mission, μ(T_task),
  p95 and, when the reference policy ran, the paired Δ μ(T_task) against it; for the
  thesis experiments also the thesis's figures and the ratios ours / thesis.
- :func:`markdown` is the full table: F_ratio, T_mission, μ(T_task), σ(T_task), p95,
  then the env's own metrics (:data:`ORCHARD_COLUMNS` or :data:`TIMED_COLUMNS`).
- :func:`paired` gives per-seed differences against a reference policy (``alliance``)
  on the same seeds; :func:`markdown_paired` prints them.

The CSV keeps every metric of every episode. The full table leaves out
``picker_wait_mean``: it equals μ(T_task) whenever every task completes, and differs
only when F_ratio < 100 % (it also counts the waiting of tasks still open). The paired
table keeps ``picker_wait_total``, the same waiting summed over tasks, because a policy
that leaves tasks open is charged for them there and not in μ(T_task)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from typing import Any

from alliance_marl.eval.experiments import thesis_reference
from alliance_marl.eval.stats import mean_ci
from alliance_marl.util.files import atomic_write

METRIC_COLUMNS = ["F_ratio", "T_mission", "T_task_mean", "T_task_std", "T_task_p95"]
COMPACT_COLUMNS = ["F_ratio", "T_mission", "T_task_mean", "T_task_p95"]
ORCHARD_COLUMNS = ["apples_delivered", "apples_stranded", "collisions", "distance_mean",
                   "idle_share", "messages_sent", "messages_lost", "messages_receiver_down",
                   "tasks_completed_twice", "recovery_time_mean"]
TIMED_COLUMNS = ["activations", "work_switches", "redundant_finishes", "work_wasted",
                 "first_work_delay", "messages_sent", "messages_lost",
                 "messages_receiver_down", "tasks_completed_twice", "recovery_time_mean"]
HEADERS = {"F_ratio": "F_ratio %", "T_mission": "T_mission s", "T_task_mean": "μ(T_task) s",
           "T_task_std": "σ(T_task) s", "T_task_p95": "p95 s",
           "messages_lost": "messages lost (radio)",
           "messages_receiver_down": "messages to down receivers"}
# (our metric, its position in the thesis reference tuple, header stem)
THESIS_COLUMNS = (("T_mission", 0, "T_mission"), ("T_task_mean", 1, "μ(T_task)"),
                  ("T_task_std", 2, "σ(T_task)"))
KEY_COLUMNS = ["experiment", "condition", "policy", "seed"]
NON_VARS = set(KEY_COLUMNS)


def swept_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Row columns between ``seed`` and the metrics (the swept variables)."""
    if not rows:
        return []
    keys = list(rows[0])
    start = keys.index("seed") + 1
    end = keys.index("F_ratio") if "F_ratio" in keys else len(keys)
    return keys[start:end]


def write_csv(rows: Sequence[dict[str, Any]], path: str) -> None:
    """Rows to CSV (the union of their keys, first-seen order), atomically: a
    temporary file, then a rename."""
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, restval="")
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, buf.getvalue())


def aggregate(rows: Sequence[dict[str, Any]], metrics: Iterable[str] | None = None
              ) -> list[dict[str, Any]]:
    """One record per (experiment, condition, policy, swept values): for each metric
    ``(mean, ci, n)``, plus ``reference`` (thesis figures) when published."""
    swept = swept_columns(rows)
    if metrics is None:
        extra = ORCHARD_COLUMNS if rows and "apples_published" in rows[0] else TIMED_COLUMNS
        metrics = METRIC_COLUMNS + [c for c in extra if rows and c in rows[0]]
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        key = (r["experiment"], r["condition"], r["policy"]) + tuple(r.get(c) for c in swept)
        groups.setdefault(key, []).append(r)
    out = []
    for key, rs in groups.items():
        cols = dict(zip(swept, key[3:], strict=True))
        rec = {"experiment": key[0], "condition": key[1], "policy": key[2], **cols,
               "seeds": len(rs)}
        for m in metrics:
            rec[m] = mean_ci([r.get(m, math.nan) for r in rs])
        rec["reference"] = thesis_reference(key[0], key[1], cols)
        out.append(rec)
    return out


PAIRED_METRICS = ("T_task_mean", "T_mission", "picker_wait_total")


def paired(rows: Sequence[dict[str, Any]], reference: str = "alliance",
           metrics: Sequence[str] = PAIRED_METRICS) -> list[dict[str, Any]]:
    """Per (condition, swept values, policy ≠ ``reference``): the mean ± 95 % CI of the
    per-seed difference ``policy − reference`` on the same seeds, per metric, and
    ``wins``, the seeds where the policy is lower on the first metric. Empty when the
    reference policy did not run."""
    swept = swept_columns(rows)
    metrics = [m for m in metrics if rows and m in rows[0]]
    ref: dict[tuple, dict[str, Any]] = {}
    for r in rows:
        if r["policy"] == reference:
            ref[(r["condition"], *[r.get(c) for c in swept], r["seed"])] = r
    groups: dict[tuple, list[tuple[dict, dict]]] = {}
    for r in rows:
        base = ref.get((r["condition"], *[r.get(c) for c in swept], r["seed"]))
        if r["policy"] == reference or base is None:
            continue
        key = (r["condition"], r["policy"], *[r.get(c) for c in swept])
        groups.setdefault(key, []).append((r, base))
    out = []
    for key, pairs in groups.items():
        rec = {"condition": key[0], "policy": key[1],
               **dict(zip(swept, key[2:], strict=True)), "seeds": len(pairs)}
        for m in metrics:
            rec[m] = mean_ci([float(a[m]) - float(b[m]) for a, b in pairs])
        rec["wins"] = sum(float(a[metrics[0]]) < float(b[metrics[0]]) for a, b in pairs)
        out.append(rec)
    return out


def markdown_paired(records: Sequence[dict[str, Any]], reference: str = "alliance",
                    title: str | None = None) -> str:
    """A Markdown table of :func:`paired` records (negative = lower than the reference)."""
    if not records:
        return ""
    swept = _swept(records, ("condition", "policy", "seeds", "wins"))
    metrics = [k for k in records[0] if isinstance(records[0][k], tuple)]
    head = (["condition", "policy", *swept, "seeds"]
            + [f"Δ {HEADERS.get(m, m)}" for m in metrics]
            + [f"seeds lower on {HEADERS.get(metrics[0], metrics[0]).removesuffix(' s')}"])
    body = []
    for r in records:
        cells = [str(r["condition"]), str(r["policy"])] + [str(r[c]) for c in swept]
        cells += [str(r["seeds"])] + [_fmt(r[m][0], r[m][1]) for m in metrics]
        body.append(cells + [f"{r['wins']}/{r['seeds']}"])
    return _table(head, body, title, f"Paired per-seed differences against `{reference}` "
                  "(mean ± 95 % CI; negative = lower).")


def _fmt(mean: float, ci: float, digits: int = 2) -> str:
    if math.isnan(mean):
        return "–"
    if math.isnan(ci):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {ci:.{digits}f}"


def _swept(records: Sequence[dict[str, Any]], fixed: Iterable[str]) -> list[str]:
    fixed = set(fixed)
    return [k for k in records[0] if k not in fixed and not isinstance(records[0][k], tuple)]


def _thesis_cells(r: dict[str, Any], stems: Sequence[tuple[str, int, str]]) -> list[str]:
    """``thesis figure, ours / thesis`` per metric of ``stems`` ("" when unpublished)."""
    ref = r["reference"]
    cells = []
    for m, i, _ in stems:
        ours = r[m][0]
        if ref and not math.isnan(ours):
            cells += [f"{ref[i]:.3f}", f"{ours / ref[i]:.2f}"]
        else:
            cells += ["", ""]
    return cells


def _thesis_head(stems: Sequence[tuple[str, int, str]]) -> list[str]:
    return [h for _, _, s in stems for h in (f"thesis {s} s", f"{s} ours / thesis")]


def _table(head: Sequence[str], body: Iterable[Sequence[str]], title: str | None,
           intro: str | None = None) -> str:
    lines = [f"### {title}", ""] if title else []
    if intro:
        lines += [intro, ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def markdown_compact(records: Sequence[dict[str, Any]],
                     paired_records: Sequence[dict[str, Any]] = (),
                     reference: str = "alliance", title: str | None = None) -> str:
    """The short table: F_ratio, T_mission, μ(T_task), p95 (means ± 95 % CI), then the
    paired Δ μ(T_task) against ``reference`` from ``paired_records`` (:func:`paired`)
    when there are any, then the thesis's T_mission and μ(T_task) with the ratios
    ours / thesis when the experiment has published figures."""
    if not records:
        return ""
    swept = _swept(records, ("experiment", "condition", "policy", "seeds", "reference"))
    metrics = [m for m in COMPACT_COLUMNS if m in records[0]]
    stems = THESIS_COLUMNS[:2] if any(r["reference"] for r in records) else ()
    delta = {(p["condition"], p["policy"], *[p.get(c) for c in swept]): p
             for p in paired_records if "T_task_mean" in p}
    head = ["condition", "policy", *swept, "seeds"] + [HEADERS.get(m, m) for m in metrics]
    if delta:
        head.append(f"Δ μ(T_task) s vs {reference}")
    head += _thesis_head(stems)
    body = []
    for r in records:
        cells = [str(r["condition"]), str(r["policy"])] + [str(r[c]) for c in swept]
        cells += [str(r["seeds"])] + [_fmt(r[m][0], r[m][1]) for m in metrics]
        if delta:
            d = delta.get((r["condition"], r["policy"], *[r.get(c) for c in swept]))
            cells.append(_fmt(*d["T_task_mean"][:2]) if d else
                         ("(reference)" if r["policy"] == reference else ""))
        body.append(cells + _thesis_cells(r, stems))
    return _table(head, body, title)


def markdown(records: Sequence[dict[str, Any]], title: str | None = None) -> str:
    """The full table (means ± 95 % CI half-widths): every aggregated metric, then the
    thesis's T_mission, μ(T_task) and σ(T_task) with the ratios ours / thesis when the
    experiment has published figures."""
    if not records:
        return ""
    swept = _swept(records, ("experiment", "condition", "policy", "seeds", "reference"))
    metrics = [k for k in records[0] if isinstance(records[0][k], tuple) and k != "reference"]
    stems = THESIS_COLUMNS if any(r["reference"] for r in records) else ()
    head = (["condition", "policy", *swept, "seeds"] + [HEADERS.get(m, m) for m in metrics]
            + _thesis_head(stems))
    body = []
    for r in records:
        cells = [str(r["condition"]), str(r["policy"])] + [str(r[c]) for c in swept]
        cells += [str(r["seeds"])] + [_fmt(r[m][0], r[m][1]) for m in metrics]
        body.append(cells + _thesis_cells(r, stems))
    return _table(head, body, title)


def latex(records: Sequence[dict[str, Any]]) -> str:
    """A LaTeX ``tabular`` of the same table (booktabs)."""
    md = markdown(records).strip().splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    body = [[c.strip() for c in ln.strip("|").split("|")] for ln in md[2:]]
    esc = str.maketrans({"%": r"\%", "_": r"\_", "±": r"$\pm$", "μ": r"$\mu$", "σ": r"$\sigma$"})
    buf = io.StringIO()
    buf.write("\\begin{tabular}{" + "l" * len(head) + "}\n\\toprule\n")
    buf.write(" & ".join(h.translate(esc) for h in head) + " \\\\\n\\midrule\n")
    for row in body:
        buf.write(" & ".join(c.translate(esc) for c in row) + " \\\\\n")
    buf.write("\\bottomrule\n\\end{tabular}\n")
    return buf.getvalue()
