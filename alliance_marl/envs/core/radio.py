"""Broadcast radio channel (:ref:`model §1.2 <model-1-2>`). Numpy only.

Every broadcast goes to every robot (including the sender, which hears its own
messages). Each (message, receiver) delivery is independently subject to:

1. range: the sender–receiver distance at send time must be ``<= comm_range``
   (the sender's own copy is always in range);
2. loss: Bernoulli with ``loss_prob``, or Gilbert–Elliott (a two-state Markov chain
   per link or one global chain, advanced once per env step and evaluated lazily in
   closed form); a sender never loses its own copy;
3. delay: ``latency + U(0, jitter)``, quantised up to whole env steps, at least one
   (a message sent during step k is in the inbox of step k+1 at the earliest);
4. the receiver's radio must work at delivery time: a delivery to a failed robot, a
   robot with a radio fault or one not deployed (yet, or any more) is dropped and
   counted in ``*_receiver_down``, apart from radio loss (``*_lost``).

Nodes: robots are ``0 .. n_robots-1``; announcement sources (pickers, scripted task
drops) are ``n_robots + source``. Counters are per delivery link, except ``sent``
which counts broadcasts. Robot messages and task announcements are counted apart:

- ``lost``: dropped by the channel (Bernoulli or Gilbert–Elliott loss);
- ``out_of_range``: the receiver was beyond ``comm_range`` at send time;
- ``receiver_down``: the receiver's radio did not work at delivery time;
- ``delivered``: put in the receiver's inbox (the sender's own copies included).
"""

from __future__ import annotations

import math

import numpy as np

from alliance_marl.envs.config import RadioConfig

# message kinds
ACTIVATED = 0
FINISHED = 1
ANNOUNCE = 2

# task types
COLLECTION = 0
RETURN = 1
TIMED = 2

# message field columns
F_SEQ, F_TIME, F_SENDER, F_TASK, F_TYPE, F_KIND = range(6)
N_FIELDS = 6


class Radio:
    """The lossy broadcast channel. Create one per env in ``reset``."""

    def __init__(self, cfg: RadioConfig, n_robots: int, n_sources: int, dt: float,
                 rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.n_robots = n_robots
        self.n_nodes = n_robots + max(1, n_sources)
        self.dt = dt
        self.rng = rng
        self.seq = np.zeros(self.n_nodes, dtype=np.int64)
        self.pending: dict[int, list[tuple[np.ndarray, np.ndarray, int]]] = {}
        """step -> batches of (receivers, messages, announcement deliveries among them)."""
        self.counts = {k: 0 for k in (
            "messages_sent", "messages_delivered", "messages_lost", "messages_out_of_range",
            "messages_receiver_down", "announcements_sent", "announcements_delivered",
            "announcements_lost", "announcements_out_of_range",
            "announcements_receiver_down")}
        self._ge = cfg.loss_model == "gilbert_elliott"
        if self._ge:
            shape = (self.n_nodes, n_robots) if cfg.ge_per_link else (1, 1)
            self._ge_bad = np.zeros(shape, dtype=bool)
            self._ge_step = np.zeros(shape, dtype=np.int64)
            a, b = cfg.ge_p_good_to_bad, cfg.ge_p_bad_to_good
            self._ge_pi = a / (a + b) if a + b > 0 else 0.0
            self._ge_lam = 1.0 - a - b
        self._fixed_steps = max(1, math.ceil(cfg.latency / dt - 1e-9))
        self._rx = np.arange(n_robots)
        self._unlimited = math.isinf(cfg.comm_range)
        self._lossless = not self._ge and cfg.loss_prob == 0.0
        self._in_range_cache: dict[int, np.ndarray] = {}
        self._pairs_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _all_in_range(self, m: int) -> np.ndarray:
        out = self._in_range_cache.get(m)
        if out is None:
            out = self._in_range_cache[m] = np.ones((m, self.n_robots), dtype=bool)
            out.setflags(write=False)
        return out

    # ------------------------------------------------------------------ sending
    def send(self, step: int, t: float, sender, sender_xy: np.ndarray | None, task_id,
             task_type: np.ndarray | int, kind: np.ndarray | int,
             rx_xy: np.ndarray | None) -> None:
        """Broadcast ``M`` messages at env step ``step`` (sim time ``t``).

        ``sender (M,)`` node ids, ``task_id (M,)``, ``task_type`` and ``kind`` (arrays
        or lists; the last two may be one int for all),
        ``sender_xy (M, 2)`` and ``rx_xy (R, 2)`` the receiver positions now (both
        only read with a finite ``comm_range``, see :attr:`needs_positions`; pass None
        otherwise). The caller sends only from nodes whose radio works.
        """
        m = len(sender)
        if m == 0:
            return
        r = self.n_robots
        # per-node sequence numbers; several messages from one node in one step get
        # consecutive ones, in message order
        counter, n_ann = self.seq, 0
        snd, tid = as_list(sender, m), as_list(task_id, m)
        typ, knd = as_list(task_type, m), as_list(kind, m)
        rows = []
        for i, s in enumerate(snd):
            q = counter.item(s)
            counter[s] = q + 1
            n_ann += s >= r
            rows.append((q, t, s, tid[i], typ[i], knd[i]))
        msgs = np.array(rows, dtype=np.float64)
        self.counts["announcements_sent"] += n_ann
        self.counts["messages_sent"] += m - n_ann

        if self._unlimited and self._lossless:  # everyone hears everything
            mi, ri = self._all_pairs(m)
            ann = None  # announcement deliveries: n_ann per receiver
        else:
            sender = np.asarray(snd, dtype=np.int64)
            ann = sender >= r
            mi, ri = self.links(step, sender, sender_xy, rx_xy, ann)
        if len(mi) == 0:
            return
        if self.cfg.jitter > 0:
            delay = self.cfg.latency + self.rng.uniform(0.0, self.cfg.jitter, len(mi))
            steps = np.maximum(1, np.ceil(delay / self.dt - 1e-9)).astype(np.int64)
            is_ann = np.repeat(np.array(snd) >= r, r) if ann is None else ann[mi]
            for k in np.unique(steps):
                sel = steps == k
                self.pending.setdefault(step + int(k), []).append(
                    (ri[sel], msgs[mi[sel]], int(np.count_nonzero(is_ann[sel]))))
        else:
            n_del = n_ann * r if ann is None else int(np.count_nonzero(ann[mi]))
            self.pending.setdefault(step + self._fixed_steps, []).append((ri, msgs[mi], n_del))

    @property
    def ideal(self) -> bool:
        """No loss, unlimited range, no jitter: every message reaches every robot
        exactly :attr:`fixed_steps` steps after it was sent."""
        return self._unlimited and self._lossless and self.cfg.jitter == 0

    @property
    def fixed_steps(self) -> int:
        """The delivery delay without jitter [env steps]: ``ceil(latency / dt)``, >= 1."""
        return self._fixed_steps

    @property
    def needs_positions(self) -> bool:
        """Whether :meth:`send` reads the sender and receiver positions (finite range)."""
        return not self._unlimited

    def _all_pairs(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """(message, receiver) index pairs of every message to every robot, row-major."""
        out = self._pairs_cache.get(m)
        if out is None:
            mi = np.repeat(np.arange(m), self.n_robots)
            ri = np.tile(self._rx, m)
            mi.setflags(write=False)
            ri.setflags(write=False)
            out = self._pairs_cache[m] = (mi, ri)
        return out

    def links(self, step: int, sender: np.ndarray, sender_xy: np.ndarray | None,
              rx_xy: np.ndarray | None, is_ann: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (message, receiver) pairs of a broadcast that get through range and loss,
        row-major, as :meth:`send` computes them: ``sender (M,)`` node ids, their
        positions ``sender_xy (M, 2)`` and the robots' ``rx_xy (R, 2)`` (read with a
        finite ``comm_range`` only), ``is_ann (M,)`` which are announcements. Draws the
        loss from the radio's generator and updates the out-of-range and lost
        counters; schedules nothing (the fast path's ring buffer keeps the messages in
        flight itself)."""
        m = len(sender)
        own = sender[:, None] == self._rx[None, :]  # (M, R)
        ok = own.copy()
        if self._unlimited:
            in_range = self._all_in_range(m)
        else:
            d2 = ((sender_xy[:, None, :] - rx_xy[None, :, :]) ** 2).sum(-1)
            in_range = own | (d2 <= self.cfg.comm_range ** 2)
        cand = in_range & ~own
        lost = np.zeros_like(ok)
        if cand.any():
            lost[cand] = self._draw_loss(step, sender, cand)
            ok |= cand & ~lost
        if not self._unlimited:
            self._count(is_ann, ~in_range, "out_of_range")
        if not self._lossless:
            self._count(is_ann, lost, "lost")
        return np.nonzero(ok)

    def _count(self, is_ann: np.ndarray, mask: np.ndarray, what: str) -> None:
        per_msg = mask.sum(axis=1)
        n_ann = int(per_msg[is_ann].sum())
        self.counts[f"announcements_{what}"] += n_ann
        self.counts[f"messages_{what}"] += int(per_msg.sum()) - n_ann

    def _draw_loss(self, step: int, sender: np.ndarray, cand: np.ndarray) -> np.ndarray:
        """Loss draws for the candidate deliveries ``cand (M, R)`` (row-major order)."""
        mi, ri = np.nonzero(cand)
        if self._lossless:
            return np.zeros(len(mi), dtype=bool)
        u = self.rng.random(len(mi))
        if not self._ge:
            return u < self.cfg.loss_prob
        if self.cfg.ge_per_link:
            si, rj = sender[mi], ri
        else:
            si = np.zeros(len(mi), dtype=np.int64)
            rj = si
        # advance each touched chain lazily to `step` (closed form for a 2-state chain)
        keys = np.unique(np.stack([si, rj], axis=1), axis=0)
        ks, kr = keys[:, 0], keys[:, 1]
        n = step - self._ge_step[ks, kr]
        # libm's pow, one chain at a time (NumPy's array power may use SIMD code with
        # other roundings; the compiled step computes the same math.pow)
        lam_n = np.array([math.pow(self._ge_lam, m) for m in n.tolist()])
        p_bad = np.where(self._ge_bad[ks, kr], self._ge_pi + (1 - self._ge_pi) * lam_n,
                         self._ge_pi * (1 - lam_n))
        adv = n > 0
        new_bad = np.where(adv, self.rng.random(len(ks)) < p_bad, self._ge_bad[ks, kr])
        self._ge_bad[ks, kr] = new_bad
        self._ge_step[ks, kr] = step
        bad = self._ge_bad[si, rj]
        p = np.where(bad, self.cfg.ge_loss_bad, self.cfg.ge_loss_good)
        return u < p

    # ------------------------------------------------------------------ receiving
    def collect(self, step: int, rx_ok: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Deliveries due at ``step``: ``(receiver (D,), msgs (D, N_FIELDS))``.

        Deliveries to robots whose radio does not work (``rx_ok`` False) are dropped
        and counted in ``*_receiver_down``; ``rx_ok`` None: every radio works.
        """
        batches = self.pending.pop(step, None)
        if not batches:
            return _EMPTY_R, _EMPTY_M
        if len(batches) == 1:
            rcv, msgs, n_ann = batches[0]
        else:
            rcv = np.concatenate([b[0] for b in batches])
            msgs = np.concatenate([b[1] for b in batches])
            n_ann = sum(b[2] for b in batches)
        alive = rx_ok[rcv] if rx_ok is not None else None
        if alive is not None and not alive.all():
            dead = ~alive
            lost_ann = int(np.count_nonzero(msgs[dead, F_SENDER] >= self.n_robots))
            self.counts["announcements_receiver_down"] += lost_ann
            self.counts["messages_receiver_down"] += int(np.count_nonzero(dead)) - lost_ann
            n_ann -= lost_ann
            rcv, msgs = rcv[alive], msgs[alive]
        self.counts["announcements_delivered"] += n_ann
        self.counts["messages_delivered"] += len(rcv) - n_ann
        return rcv, msgs


def as_list(x, m: int) -> list:
    """``x`` (array, sequence, or one scalar for all ``m``) as a list."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (list, tuple)):
        return list(x)
    return [x] * m


_EMPTY_R = np.zeros(0, dtype=np.int64)
_EMPTY_M = np.zeros((0, N_FIELDS), dtype=np.float64)
_EMPTY_R.setflags(write=False)
_EMPTY_M.setflags(write=False)
