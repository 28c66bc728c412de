"""Batch observation arrays for all robots (numpy only; the API layer splits them).

Layouts are the ones in :mod:`alliance_marl.envs.core.obs_layout`. Everything here is
what a robot can sense or has received: its own GPS/compass/odometry/load, its
proximity rays, the tasks it has heard announced, the bases (known map), and the
messages delivered to it this step.
"""

from __future__ import annotations

import numpy as np

from alliance_marl.envs.core import obs_layout as L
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
    # each robot keeps its first ``size`` deliveries, in delivery order
    count = [0] * n_robots
    rows, ranks, sel = [], [], []
    for i, r in enumerate(rcv.tolist()):
        k = count[r]
        count[r] = k + 1
        if k < size:
            rows.append(r)
            ranks.append(k)
            sel.append(i)
    box[rows, ranks, L.I_VALID] = 1.0
    box[rows, ranks, L.I_SEQ:] = msgs[sel]
    return box, len(rcv) - len(sel)


# the inbox columns after I_VALID are the radio's message fields, in order
assert (L.I_SEQ, L.I_TIME, L.I_SENDER, L.I_TASK, L.I_TYPE, L.I_KIND) == tuple(
    1 + f for f in (rd.F_SEQ, rd.F_TIME, rd.F_SENDER, rd.F_TASK, rd.F_TYPE, rd.F_KIND))
assert L.N_INBOX == 1 + rd.N_FIELDS
