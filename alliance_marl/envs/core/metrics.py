"""Episode metrics (:ref:`model §4 <model-4>`), computed from the simulation state, never from logs.

Keys of :func:`episode_metrics` (all floats or ints):

- ``F_ratio`` completed / published tasks × 100 [%] (100 when nothing was published).
- ``T_mission`` first publication → last completion [s] (NaN before any completion).
- ``T_task_mean``, ``T_task_std`` (sample std, ddof=1), ``T_task_p95`` over completed
  tasks, publication → completion [s].
- ``tasks_published``, ``tasks_completed``, ``tasks_outstanding`` (published, not done),
  ``tasks_completed_twice`` (must be 0).
- ``apples_published``, ``apples_waiting`` (in baskets not yet collected, including
  baskets being loaded), ``apples_on_board`` (on working robots),
  ``apples_delivered``, ``apples_stranded`` (on failed robots). Conservation:
  waiting + on_board + delivered + stranded == published.
- ``picker_wait_total``, ``picker_wait_mean`` time baskets waited for collection
  (until collected, or until now) [s].
- ``collisions`` (events: a robot's move blocked by an obstacle it was not already
  touching), ``collisions_tree``, ``collisions_robot``, ``collisions_picker``.
- ``distance_total``, ``distance_mean`` travelled per robot [m]; ``idle_share``
  fraction of deployed robot-time without a target.
- ``messages_sent`` (robot broadcasts) and, per receiver link,
  ``messages_delivered``, ``messages_lost`` (dropped by the lossy channel only),
  ``messages_out_of_range`` (receiver beyond ``comm_range`` at send time) and
  ``messages_receiver_down`` (the receiver's radio was off at delivery time: failed,
  radio fault, or not deployed); ``messages_dropped_inbox`` (inbox overflow); and the
  same ``announcements_*`` for pickers' task announcements.
- ``invalid_actions`` (masked-out targets, treated as idle), ``faults`` (the number of
  fault events), ``recovery_time_mean`` (fault → an orphaned task taken up by another
  robot [s], NaN if none), ``sim_time`` [s].
"""

from __future__ import annotations

import math

import numpy as np


def task_time_stats(t_publish: np.ndarray, t_complete: np.ndarray) -> dict[str, float]:
    """``T_mission`` and T_task statistics from per-task times ``(N,)`` [s] (NaN = not
    completed)."""
    done = ~np.isnan(t_complete)
    out = {"T_mission": math.nan, "T_task_mean": math.nan, "T_task_std": math.nan,
           "T_task_p95": math.nan}
    if done.any():
        tt = t_complete[done] - t_publish[done]
        out["T_mission"] = float(t_complete[done].max() - np.nanmin(t_publish))
        out["T_task_mean"] = float(tt.mean())
        out["T_task_std"] = float(tt.std(ddof=1)) if len(tt) > 1 else 0.0
        out["T_task_p95"] = float(np.percentile(tt, 95))
    return out


def episode_metrics(*, t_now: float, t_publish: np.ndarray, t_complete: np.ndarray,
                    completions: np.ndarray, radio_counts: dict[str, int],
                    extra: dict[str, float]) -> dict[str, float]:
    """The metrics shared by every env; ``extra`` adds env-specific keys."""
    n_pub = len(t_publish)
    n_done = int((~np.isnan(t_complete)).sum())
    out: dict[str, float] = {
        "F_ratio": 100.0 * n_done / n_pub if n_pub else 100.0,
        **task_time_stats(t_publish, t_complete),
        "tasks_published": n_pub,
        "tasks_completed": n_done,
        "tasks_outstanding": n_pub - n_done,
        "tasks_completed_twice": int((completions > 1).sum()),
    }
    waited = np.where(np.isnan(t_complete), t_now, t_complete) - t_publish
    out["picker_wait_total"] = float(waited.sum()) if n_pub else 0.0
    out["picker_wait_mean"] = float(waited.mean()) if n_pub else 0.0
    out.update(radio_counts)
    out.update(extra)
    out["sim_time"] = float(t_now)
    return out


def recovery_times(fault_times: dict[int, tuple[float, list[int]]],
                   taken: dict[int, float]) -> list[float]:
    """Recovery time per orphaned task: fault time → another robot took it up.

    ``fault_times`` maps robot -> (fault time, task ids it held); ``taken`` maps task id
    -> the time another robot started working on it.
    """
    out = []
    for t_fault, held in fault_times.values():
        for j in held:
            if j in taken and taken[j] >= t_fault:
                out.append(taken[j] - t_fault)
    return out
