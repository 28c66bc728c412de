"""Batch observation arrays for all robots (numpy only; the API layer splits them).

Layouts are the ones in :mod:`alliance_marl.envs.obs_layout`. Everything here is
what a robot can sense or has received: its own GPS/compass/odometry/load, its
proximity rays, the tasks it has heard announced, the bases (known map), and the
messages delivered to it this step.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs.core import radio as rd


def known_slots(known: np.ndarray, n: int, k: int) -> np.ndarray:
    """Task ids in each robot's slots, oldest first: ``(R, k)``, -1 for empty slots.

    ``known (R, capacity)`` bool; only the first ``n`` columns (published) are used.
    """
    r = known.shape[0]
    out = np.full((r, k), -1, dtype=np.int64)
    if n == 0:
        return out
    kn = known[:, :n]
    counts = kn.sum(axis=1)
    if not counts.any():
        return out
    # stable argsort of "not known" puts known ids first, in id order
    order = np.argsort(~kn, axis=1, kind="stable")[:, :k]
    m = min(k, n)
    fill = np.arange(m)[None, :] < counts[:, None]
    out[:, :m] = np.where(fill, order[:, :m], -1)
    return out


def fill_inbox(rcv: np.ndarray, msgs: np.ndarray, n_robots: int,
               size: int) -> tuple[np.ndarray, int]:
    """Inbox arrays ``(R, size, N_INBOX)`` from deliveries; returns (inbox, dropped)."""
    box = np.zeros((n_robots, size, L.N_INBOX), dtype=np.float32)
    if len(rcv) == 0:
        return box, 0
    order = np.argsort(rcv, kind="stable")
    rs = rcv[order]
    first = np.searchsorted(rs, rs)
    rank = np.arange(len(rs)) - first
    keep = rank < size
    sel = order[keep]
    rr, kk = rs[keep], rank[keep]
    box[rr, kk, L.I_VALID] = 1.0
    box[rr, kk, L.I_SEQ] = msgs[sel, rd.F_SEQ]
    box[rr, kk, L.I_TIME] = msgs[sel, rd.F_TIME]
    box[rr, kk, L.I_SENDER] = msgs[sel, rd.F_SENDER]
    box[rr, kk, L.I_TASK] = msgs[sel, rd.F_TASK]
    box[rr, kk, L.I_TYPE] = msgs[sel, rd.F_TYPE]
    box[rr, kk, L.I_KIND] = msgs[sel, rd.F_KIND]
    return box, int((~keep).sum())
