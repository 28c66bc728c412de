"""Collection tasks and the pickers that publish them (:ref:`model §1 <model-1>`,
:ref:`§1.1 <model-1-1>`). Numpy only.

A :class:`TaskTable` holds every task of the episode as struct-of-arrays, allocated
up front (the number of tasks is known from the config). Task states:
``UNPUBLISHED → WAITING → LOADING → DONE``; a task whose loader fails while loading
goes back to ``WAITING`` (the basket was not taken). A task completes once.
"""

from __future__ import annotations

import numpy as np

UNPUBLISHED, WAITING, LOADING, DONE = 0, 1, 2, 3
_NONE = np.zeros(0, dtype=np.int64)


class TaskTable:
    """All tasks of one episode. Arrays have shape ``(capacity,)`` unless noted."""

    def __init__(self, capacity: int) -> None:
        n = max(1, capacity)
        self.capacity = n
        self.n = 0  # published so far
        self.pickup = np.zeros((n, 2))  # pickup point [m]
        self.amount = np.zeros(n, dtype=np.int64)  # [apples]
        self.state = np.zeros(n, dtype=np.int8)
        self.source = np.full(n, -1, dtype=np.int64)  # picker index (-1 scripted)
        self.t_publish = np.full(n, np.nan)  # [s]
        self.t_load_start = np.full(n, np.nan)  # [s]
        self.t_complete = np.full(n, np.nan)  # [s]
        self.loader = np.full(n, -1, dtype=np.int64)  # robot loading / that loaded it
        self.n_completed = 0
        self.completions = np.zeros(n, dtype=np.int64)  # completion count (must be <= 1)

    def publish(self, t: float, pickup: np.ndarray, amount: np.ndarray,
                source: np.ndarray) -> np.ndarray:
        """Publish ``k`` tasks; returns their ids ``(k,)``."""
        k = len(amount)
        if self.n + k > self.capacity:
            raise RuntimeError(f"task table full ({self.capacity}); config allows fewer tasks")
        ids = np.arange(self.n, self.n + k)
        self.pickup[ids] = pickup
        self.amount[ids] = amount
        self.source[ids] = source
        self.state[ids] = WAITING
        self.t_publish[ids] = t
        self.n += k
        return ids

    def reopen(self, task: int) -> None:
        """The loader failed mid-load: the basket stays with the picker."""
        self.state[task] = WAITING
        self.loader[task] = -1
        self.t_load_start[task] = np.nan

    def complete(self, task: int, t: float) -> None:
        self.state[task] = DONE
        self.t_complete[task] = t
        self.completions[task] += 1
        self.n_completed += 1

    def outstanding(self) -> np.ndarray:
        """Ids of published, not yet completed tasks (``WAITING`` or ``LOADING``)."""
        st = self.state[: self.n]
        return np.flatnonzero((st == WAITING) | (st == LOADING))

    def apples_waiting(self) -> int:
        st = self.state[: self.n]
        return int(self.amount[: self.n][(st == WAITING) | (st == LOADING)].sum())


class Pickers:
    """Pickers standing beside trees, filling baskets (:ref:`model §1 <model-1>`).

    Each picker fills ``baskets_per_picker`` baskets. Fill times are gamma (or
    truncated normal) with the configured mean and std. A full basket becomes a
    task; the picker waits, unproductive, until it has been collected, then moves
    ``picker_advance`` trees along its row (turning at the row ends) and starts the
    next basket.
    """

    def __init__(self, cfg, layout, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.layout = layout
        self.rng = rng
        p = cfg.n_pickers if not cfg.schedule else 0
        self.n = p
        n_alleys = cfg.n_rows + 1
        cells = rng.choice(n_alleys * cfg.trees_per_row, size=p, replace=False)
        self.alley = cells // cfg.trees_per_row
        self.col = cells % cfg.trees_per_row
        # side: -1 = stands just above the row below the alley, +1 = below the row above
        side = np.where(rng.random(p) < 0.5, -1, 1)
        side[self.alley == 0] = 1
        side[self.alley == cfg.n_rows] = -1
        self.side = side
        self.direction = np.where(rng.random(p) < 0.5, -1, 1)
        self.baskets_left = np.full(p, cfg.baskets_per_picker, dtype=np.int64)
        self.t = 0.0
        self.fill_end = self._draw_fill(p)  # [s] sim time the current basket fills
        self.next_full = float(self.fill_end.min()) if p else np.inf
        self.waiting_task = np.full(p, -1, dtype=np.int64)
        self.xy = np.zeros((p, 2))
        self.pickup_xy = np.zeros((p, 2))
        self._place(np.arange(p))

    def _draw_fill(self, k: int) -> np.ndarray:
        m, s = self.cfg.fill_time_mean, self.cfg.fill_time_std
        if k == 0:
            return np.zeros(0)
        if s == 0:
            return np.full(k, m)
        if self.cfg.fill_time_dist == "gamma":
            shape = (m / s) ** 2
            return self.rng.gamma(shape, m / shape, size=k)
        return np.maximum(self.rng.normal(m, s, size=k), 0.1 * m)

    def _place(self, idx: np.ndarray) -> None:
        lay, cfg = self.layout, self.cfg
        off = cfg.tree_radius + cfg.picker_radius + 0.05
        x = lay.x0 + self.col[idx] * cfg.tree_spacing
        ya = lay.alley_y(self.alley[idx])
        self.xy[idx, 0] = x
        # side +1: the row above the alley is at ya + row_spacing/2; stand below it
        self.xy[idx, 1] = ya + self.side[idx] * (cfg.row_spacing / 2 - off)
        self.pickup_xy[idx, 0] = x
        self.pickup_xy[idx, 1] = ya

    def step(self, t: float) -> np.ndarray:
        """Pickers whose basket is full at sim time ``t`` (event-driven: O(1) between
        events)."""
        self.t = t
        if t + 1e-9 < self.next_full:
            return _NONE
        return np.flatnonzero(self.fill_end <= t + 1e-9)

    def basket_published(self, picker: np.ndarray, task_ids: np.ndarray) -> None:
        self.waiting_task[picker] = task_ids
        self.baskets_left[picker] -= 1
        self.fill_end[picker] = np.inf
        self.next_full = float(self.fill_end.min())

    def basket_collected(self, picker: int) -> None:
        """The picker's basket was taken: move along the row and start the next one."""
        self.waiting_task[picker] = -1
        if self.baskets_left[picker] <= 0:
            return
        adv = self.cfg.picker_advance
        if adv:
            c = self.col[picker] + self.direction[picker] * adv
            if c < 0 or c >= self.cfg.trees_per_row:
                self.direction[picker] *= -1
                c = self.col[picker] + self.direction[picker] * adv
            self.col[picker] = int(np.clip(c, 0, self.cfg.trees_per_row - 1))
            self._place(np.array([picker]))
        self.fill_end[picker] = self.t + self._draw_fill(1)[0]
        self.next_full = float(self.fill_end.min())

    def draw_amounts(self, k: int) -> np.ndarray:
        return self.rng.integers(self.cfg.amount_min, self.cfg.amount_max + 1, size=k)

    @property
    def finished(self) -> bool:
        """Every basket has been published."""
        return bool(self.n == 0 or (self.baskets_left <= 0).all())
