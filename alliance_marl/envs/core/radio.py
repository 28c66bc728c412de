"""Broadcast radio channel (:ref:`model §1.2 <model-1-2>`): a ring buffer of messages
in flight, sent and delivered by small compiled functions.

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

One implementation
------------------
The messages in flight are the rows of a ring buffer (:class:`Radio`): one row per
broadcast with the robots it reaches (``pq_rx``) and the step it is due (``pq_due``;
with jitter, each (row, robot) pair its own step, ``pq_due_rx``). The functions that
send and deliver are the ``*_py`` functions below: :func:`ring_send_py` (one row:
its sequence number, range and Bernoulli loss), :func:`sent_py` after each send call
(Gilbert–Elliott loss, :func:`ge_loss_py`, then the jitter, :func:`jitter_py`) and
:func:`collect_py`; :func:`deliver_py` is both envs' delivery step, :func:`collect_py`
and what the deliveries make known to each robot (announcements, FINISHED, task
expiry). :meth:`Radio.send` and :meth:`Radio.collect` call them compiled
(or, with ``compiled=False``, the ``kernels="python"`` of the envs, as plain Python);
the orchard's compiled batch step (:mod:`alliance_marl.envs.core.batched`) and the
timed tasks' world kernel (``kernels.timed_advance_py``) inline the same functions on
the same arrays, so a world's messages keep their order whichever
side sends them.

Draws come from the world's ``numpy.random.Generator`` (handed to the compiled code
in a numba typed List), one scalar at a time: the loss draws of a send call in
row-major (message, robot) order, then, with Gilbert–Elliott loss, one draw per chain
used, then the jitter draws. Counters, the ring's head and tail and an error bit live
in the radio's ``wi`` row (the ``RI_*`` positions); the orchard's fast path points it
at the world's row of the batch (:meth:`Radio.bind`), which starts with these fields.
"""

from __future__ import annotations

import math
from typing import Any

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

END_OF_WORK = -1  # task id of the orchard's "every basket collected" announcement

# message field columns
F_SEQ, F_TIME, F_SENDER, F_TASK, F_TYPE, F_KIND = range(6)
N_FIELDS = 6

# the radio's row (Radio.wi): counters, the ring's head and tail, an error bit
(RI_MSG_SENT, RI_MSG_DELIVERED, RI_ANN_SENT, RI_ANN_DELIVERED, RI_HEAD, RI_TAIL, RI_ERROR,
 RI_MSG_LOST, RI_ANN_LOST, RI_MSG_RANGE, RI_ANN_RANGE, RI_MSG_DOWN, RI_ANN_DOWN) = range(13)
N_RI = 13
ERR_RING_FULL = 1  # wi[RI_ERROR]: a compiled send found the ring full
COUNTS = (("messages_sent", RI_MSG_SENT), ("messages_delivered", RI_MSG_DELIVERED),
          ("messages_lost", RI_MSG_LOST), ("messages_out_of_range", RI_MSG_RANGE),
          ("messages_receiver_down", RI_MSG_DOWN), ("announcements_sent", RI_ANN_SENT),
          ("announcements_delivered", RI_ANN_DELIVERED), ("announcements_lost", RI_ANN_LOST),
          ("announcements_out_of_range", RI_ANN_RANGE),
          ("announcements_receiver_down", RI_ANN_DOWN))
"""``Radio.counts`` names and their positions in the radio's row."""


def ring_capacity(span: int, n_sources: int, n_robots: int) -> int:
    """Ring rows for deliveries up to ``span`` steps after sending, with a step's sends
    bounded by one announcement and one FINISHED per source and robot (and beacons)."""
    return (span + 2) * (2 * n_sources + 2 * n_robots + 4)


class Radio:
    """The lossy broadcast channel of one world. Create one per env in ``reset``.

    ``compiled=False`` runs the send and delivery functions as plain Python (the envs'
    ``kernels="python"``); both give the same messages and draws."""

    def __init__(self, cfg: RadioConfig, n_robots: int, n_sources: int, dt: float,
                 rng: np.random.Generator, compiled: bool = True) -> None:
        self.cfg = cfg
        self.n_robots = n_robots
        self.n_nodes = n_robots + max(1, n_sources)
        self.dt = dt
        self.rng = rng
        self.compiled = compiled
        self.fixed_steps = max(1, math.ceil(cfg.latency / dt - 1e-9))
        """The delivery delay without jitter [env steps]: ``ceil(latency / dt)``, >= 1."""
        self.span = max(1, math.ceil((cfg.latency + cfg.jitter) / dt - 1e-9))
        """The longest delivery delay [env steps]."""
        self.wi = np.zeros(N_RI, dtype=np.int64)
        self.seq = np.zeros(self.n_nodes, dtype=np.int64)
        """Per-node sequence numbers: several messages from one node in one step get
        consecutive ones, in message order."""
        ge = cfg.loss_model == "gilbert_elliott"
        shape = (self.n_nodes, n_robots) if ge and cfg.ge_per_link else (1, 1)
        self.ge_bad = np.zeros(shape, dtype=bool)  # each chain's state
        self.ge_step = np.zeros(shape, dtype=np.int64)  # the step it was last advanced to
        if ge:
            a, b = cfg.ge_p_good_to_bad, cfg.ge_p_bad_to_good
            pi = a / (a + b) if a + b > 0 else 0.0
            self.ge_par = (1.0, float(cfg.ge_per_link), float(pi), float(1.0 - a - b),
                           float(cfg.ge_loss_good), float(cfg.ge_loss_bad))
        else:
            self.ge_par = (0.0,) * 6
        self.chan = (int(self.fixed_steps), float(cfg.comm_range) ** 2,
                     0.0 if ge else float(cfg.loss_prob), float(cfg.latency),
                     float(cfg.jitter), float(dt))
        """``(fixed_steps, comm_range ** 2, Bernoulli loss_prob, latency, jitter, dt)``."""
        self._alloc(ring_capacity(self.span, max(1, n_sources), n_robots))
        self._ones = np.ones(n_robots, dtype=bool)
        self._no_xy = np.zeros((max(n_robots, 1), 2))
        self._rngs: Any = None
        self._limited = self.needs_positions
        self.jittered = cfg.jitter > 0
        """Whether each (message, robot) delivery has its own step (``pq_due_rx``)."""
        self._send, self._collect = _fn("send", compiled), _fn("collect", compiled)

    def _alloc(self, cap: int) -> None:
        r = self.n_robots
        self.pq = np.zeros((cap, N_FIELDS))  # the messages: F_* columns
        self.pq_due = np.zeros(cap, dtype=np.int64)  # each row's (last) delivery step
        self.pq_rx = np.zeros((cap, r), dtype=bool)  # the robots each row reaches
        self.pq_due_rx = np.zeros((cap, r), dtype=np.int64)  # with jitter, per robot
        self.ge_u = np.zeros((cap, r))  # a send call's Gilbert-Elliott loss draws
        self._ring = (self.pq, self.pq_due, self.pq_rx, self.seq, self.pq_due_rx)
        self._ge = (self.ge_bad, self.ge_step, self.ge_u, self.ge_par)

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["_rngs"] = None  # numba's typed List does not pickle; rebuilt on the next call
        del d["_send"], d["_collect"]  # the functions, looked up again
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        self._send, self._collect = _fn("send", self.compiled), _fn("collect", self.compiled)

    # ------------------------------------------------------------------ state
    @property
    def ring(self) -> tuple:
        """``(pq, pq_due, pq_rx, seq, pq_due_rx)``, as the compiled functions take it."""
        return self._ring

    @property
    def ge(self) -> tuple:
        """``(ge_bad, ge_step, ge_u, ge_par)``: the Gilbert-Elliott chains, scratch and
        ``(on, per_link, pi, lam, loss_good, loss_bad)`` (``on`` 0.0: Bernoulli)."""
        return self._ge

    @property
    def capacity(self) -> int:
        return self.pq.shape[0]

    @property
    def counts(self) -> dict[str, int]:
        """The counters (module docstring), by name."""
        wi = self.wi
        return {name: int(wi[i]) for name, i in COUNTS}

    @property
    def needs_positions(self) -> bool:
        """Whether :meth:`send` reads the sender and receiver positions (finite range)."""
        return not math.isinf(self.cfg.comm_range)

    def reserve(self, cap: int) -> bool:
        """At least ``cap`` ring rows (messages in flight keep their order); returns
        whether the arrays were replaced."""
        old = self.capacity
        if cap <= old:
            return False
        head, tail = int(self.wi[RI_HEAD]), int(self.wi[RI_TAIL])
        keep = (self.pq, self.pq_due, self.pq_rx, self.pq_due_rx)
        self._alloc(max(cap, 2 * old))
        at = np.arange(head, tail)
        for new, a in zip((self.pq, self.pq_due, self.pq_rx, self.pq_due_rx), keep,
                          strict=True):
            new[at % self.capacity] = a[at % old]  # the same rows, re-laid in the ring
        return True

    def bind(self, wi: np.ndarray) -> None:
        """Keep the counters, head and tail in ``wi[:N_RI]`` (a row that starts with
        the ``RI_*`` fields: the orchard fast path's batch row), values carried over."""
        wi[:N_RI] = self.wi[:N_RI]
        self.wi = wi

    def rng_list(self):
        """The radio's generator in a numba typed List (what the compiled functions take)."""
        if self._rngs is None:
            from alliance_marl.envs.core.typed_lists import typed_list

            self._rngs = typed_list([self.rng])
        return self._rngs

    # ------------------------------------------------------------------ sending
    def send(self, step: int, t: float, sender, sender_xy: np.ndarray | None, task_id,
             task_type: np.ndarray | int, kind: np.ndarray | int,
             rx_xy: np.ndarray | None) -> None:
        """Broadcast ``M`` messages at env step ``step`` (sim time ``t``).

        ``sender (M,)`` node ids, ``task_id (M,)``, ``task_type`` and ``kind`` (arrays
        or lists; the last two may be one int for all),
        ``sender_xy (M, 2)`` and ``rx_xy (R, >= 2)`` the receiver positions now (both
        only read with a finite ``comm_range``, see :attr:`needs_positions`; pass None
        otherwise). The caller sends only from nodes whose radio works.
        """
        m = len(sender)
        if m == 0:
            return
        wi = self.wi
        if wi.item(RI_TAIL) - wi.item(RI_HEAD) + m > len(self.pq):
            self.reserve(wi.item(RI_TAIL) - wi.item(RI_HEAD) + m)
        if self._limited:
            sxy = np.ascontiguousarray(sender_xy, dtype=np.float64)
            rx = np.ascontiguousarray(rx_xy, dtype=np.float64)
        else:
            sxy = rx = self._no_xy if m <= len(self._no_xy) else np.zeros((m, 2))
        rngs = self._rngs if self._rngs is not None else self.rng_list()
        self._send(self._ring, self.chan, self._ge, wi, rx, rngs, step, float(t),
                   _ints(sender, m), _ints(task_id, m), _ints(task_type, m), _ints(kind, m),
                   sxy)

    # ------------------------------------------------------------------ receiving
    def collect(self, step: int, rx_ok: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Deliveries due at ``step``: ``(receiver (D,), msgs (D, N_FIELDS))``, in send
        order, each message to its receivers in robot order. Call once per step.

        Deliveries to robots whose radio does not work (``rx_ok`` False) are dropped
        and counted in ``*_receiver_down``; ``rx_ok`` None: every radio works.
        """
        if self.nothing_due(step):
            return _EMPTY_R, _EMPTY_M
        ok = self._ones if rx_ok is None else np.asarray(rx_ok, dtype=bool)
        return self._collect(self._ring, self.wi, ok, self.jittered, step)

    def nothing_due(self, step: int) -> bool:
        """Whether no delivery is due at ``step`` (checked without the compiled call)."""
        wi = self.wi
        head = wi.item(RI_HEAD)
        if head == wi.item(RI_TAIL):
            return True
        return not self.jittered and self.pq_due.item(head % len(self.pq)) != step


def _ints(x, m: int) -> np.ndarray:
    """``x`` (array, sequence, or one scalar for all ``m``) as an int64 array."""
    if type(x) is np.ndarray and x.dtype == np.int64 and x.ndim == 1:
        return x
    if isinstance(x, (int, np.integer)):
        return np.full(m, x, dtype=np.int64)
    return np.asarray(x, dtype=np.int64).reshape(m)


# ---------------------------------------------------------------- the functions
def ring_send_py(ring, chan, wi, pose, rngs, b, k, t, sender, task, ttype, kind, sx, sy):
    """One broadcast from ``(sx, sy)``: a ring row, delivered at step ``k +
    fixed_steps`` to the robots of its ``pq_rx`` row. The sender hears its own copy;
    another robot beyond ``comm_range`` (at the robots' ``pose`` now) does not; one in
    range loses it with ``loss_prob``, one draw from world ``b``'s generator per such
    robot, in robot order. ``ring``: :attr:`Radio.ring`; ``chan``:
    :attr:`Radio.chan`, with ``loss_prob`` 0 under Gilbert-Elliott loss, which
    :func:`sent_py` draws after the call's rows (then the jitter)."""
    pq, pq_due, rx, seq, _due_rx = ring
    fixed, range2, loss = chan[0], chan[1], chan[2]
    cap = pq.shape[0]
    tail = wi[RI_TAIL]
    if tail - wi[RI_HEAD] >= cap:
        wi[RI_ERROR] |= ERR_RING_FULL
        return
    row = tail % cap
    q = seq[sender]
    seq[sender] = q + 1
    pq[row, 0], pq[row, 1], pq[row, 2] = q, t, sender
    pq[row, 3], pq[row, 4], pq[row, 5] = task, ttype, kind
    pq_due[row] = k + fixed
    wi[RI_TAIL] = tail + 1
    n = rx.shape[1]
    ann = sender >= n
    if ann:
        wi[RI_ANN_SENT] += 1
    else:
        wi[RI_MSG_SENT] += 1
    limited = range2 < math.inf
    for r in range(n):
        ok = True
        if r != sender:
            if limited:
                dx, dy = sx - pose[r, 0], sy - pose[r, 1]
                if not (dx ** 2 + dy ** 2 <= range2):
                    ok = False
                    wi[RI_ANN_RANGE if ann else RI_MSG_RANGE] += 1
            if ok and loss != 0.0 and uniform_py(rngs, b) < loss:
                ok = False
                wi[RI_ANN_LOST if ann else RI_MSG_LOST] += 1
        rx[row, r] = ok


def sent_py(ring, chan, ge, wi, rngs, b, k, first):
    """The end of one send call (its rows ``first`` .. tail written): Gilbert-Elliott
    loss (:func:`ge_loss_py`), then the jitter (:func:`jitter_py`)."""
    if ge[3][0] != 0.0:
        ge_loss_py(ring, ge, wi, rngs, b, k, first)
    jitter_py(ring, chan, wi, rngs, b, k, first)


def ge_loss_py(ring, ge, wi, rngs, b, k, first):
    """Gilbert-Elliott loss for the rows ``first`` .. tail of one send call: one draw per
    candidate delivery (a robot in range other than the sender, which
    :func:`ring_send_py` left reached), row-major; then each chain those candidates use
    (per (sender, robot) link, or the one global chain), in sorted order, is advanced to
    step ``k`` in closed form, ``p_bad = pi + (1 - pi) lam ** n`` from bad or
    ``pi (1 - lam ** n)`` from good over the ``n`` steps since its last use, with one
    draw per chain (drawn for every chain, used where ``n > 0``); a candidate is then
    lost when its draw is below its chain's loss probability. ``ge``:
    :attr:`Radio.ge`."""
    bad, last, u, par = ge
    per_link, pi, lam, p_good, p_bad = par[1] != 0.0, par[2], par[3], par[4], par[5]
    pq, rx = ring[0], ring[2]
    cap, n = rx.shape
    tail = wi[RI_TAIL]
    used = np.zeros(bad.shape, dtype=np.bool_)
    nc = 0
    for h in range(first, tail):
        row = h % cap
        s = int(pq[row, 2])
        for r in range(n):
            if rx[row, r] and r != s:
                u[row, r] = uniform_py(rngs, b)
                nc += 1
                if per_link:
                    used[s, r] = True
                else:
                    used[0, 0] = True
    if nc == 0:
        return
    for s in range(used.shape[0]):
        for r in range(used.shape[1]):
            if not used[s, r]:
                continue
            m = k - last[s, r]
            lam_n = math.pow(lam, float(m))
            p = pi + (1 - pi) * lam_n if bad[s, r] else pi * (1 - lam_n)
            x = uniform_py(rngs, b)
            if m > 0:
                bad[s, r] = x < p
            last[s, r] = k
    for h in range(first, tail):
        row = h % cap
        s = int(pq[row, 2])
        for r in range(n):
            if rx[row, r] and r != s:
                state = bad[s, r] if per_link else bad[0, 0]
                if u[row, r] < (p_bad if state else p_good):
                    rx[row, r] = False
                    wi[RI_ANN_LOST if s >= n else RI_MSG_LOST] += 1


def jitter_py(ring, chan, wi, rngs, b, k, first):
    """The delays with jitter, for the rows ``first`` .. tail of one send call (after
    its loss draws): each (row, robot) it reaches is delivered ``max(1, ceil((latency +
    U(0, jitter)) / dt))`` steps after ``k``, one draw per pair in row-major order
    (``Generator.uniform``: ``0 + jitter * random()``). The row's ``pq_due`` becomes
    its last delivery step, so the ring frees it after that."""
    _fixed, _range2, _loss, latency, jitter, dt = chan
    if jitter == 0.0:
        return
    _pq, pq_due, rx, _seq, due_rx = ring
    cap = rx.shape[0]
    for h in range(first, wi[RI_TAIL]):
        row = h % cap
        last = k + 1
        for r in range(rx.shape[1]):
            if rx[row, r]:
                delay = latency + (0.0 + jitter * uniform_py(rngs, b))
                steps = max(1, math.ceil(delay / dt - 1e-9))
                due_rx[row, r] = k + steps
                last = max(last, k + steps)
        pq_due[row] = last


def uniform_py(rngs, b):
    """One ``Generator.random()`` draw of world ``b`` (a call, not inlined: the hot
    step stays small)."""
    return rngs[b].random()


def received_py(pq_rx, radio, wi, row, r, down):
    """Whether robot ``r`` receives ring row ``row``: the row reaches it and its radio
    works now; a reached robot whose radio is down counts in ``wi[down]``."""
    if not pq_rx[row, r]:
        return False
    if not radio[r]:
        wi[down] += 1
        return False
    return True


def due_rows_py(pq_due, wi, jittered, k):
    """The ring rows read at step ``k``, ``(head, end)``, and the head moved past the
    rows done: without jitter the rows due now (the first ones); with jitter
    (``jittered``) every row in flight, the head past those whose last delivery is
    done."""
    cap = pq_due.shape[0]
    head, tail = wi[RI_HEAD], wi[RI_TAIL]
    h1 = head
    if jittered:
        while h1 < tail and pq_due[h1 % cap] <= k:
            h1 += 1
        hi = tail
    else:
        while h1 < tail and pq_due[h1 % cap] == k:
            h1 += 1
        hi = h1
    wi[RI_HEAD] = h1
    return head, hi


def due_now_py(pq_due, wi, jittered, k):
    """Whether a delivery may be due at step ``k``: a message in flight and, without
    jitter, the ring's first row due now (:meth:`Radio.nothing_due`'s check)."""
    head = wi[RI_HEAD]
    if head == wi[RI_TAIL]:
        return False
    return jittered or pq_due[head % pq_due.shape[0]] == k


def collect_py(ring, wi, radio, jittered, k):
    """:meth:`Radio.collect`: the (row, robot) deliveries due at step ``k``, in ring
    order (send order), each row's robots in order; ``radio``: whose radio works."""
    pq, pq_due, pq_rx, _seq, due_rx = ring
    n, cap = pq_rx.shape[1], pq.shape[0]
    head, hi = due_rows_py(pq_due, wi, jittered, k)
    rcv = np.empty((hi - head) * n, dtype=np.int64)
    msgs = np.empty(((hi - head) * n, N_FIELDS))
    d = n_ann = 0
    for h in range(head, hi):
        row = h % cap
        ann = pq[row, 2] >= n
        for r in range(n):
            if jittered and due_rx[row, r] != k:
                continue
            if not received_py(pq_rx, radio, wi, row, r, RI_ANN_DOWN if ann else RI_MSG_DOWN):
                continue
            rcv[d] = r
            for f in range(N_FIELDS):
                msgs[d, f] = pq[row, f]
            d += 1
            if ann:
                n_ann += 1
    wi[RI_ANN_DELIVERED] += n_ann
    wi[RI_MSG_DELIVERED] += d - n_ann
    return rcv[:d], msgs[:d]


def deliver_py(ring, wi, news, radio, expiry, every_step, jittered, k, t):
    """Both envs' delivery step at step ``k``: the deliveries due (the ring rows of
    :func:`due_rows_py`, each to the robots :func:`received_py` lets receive it, as
    :func:`collect_py` reads them) and what they make known. Returns the inbox
    deliveries ``(receivers (D,), msgs (D, N_FIELDS))``: the robot messages in send
    order, each to its receivers in robot order (announcements are not put in the
    inbox).

    ``news``: the robots' task knowledge ``(known, heard_done, work_over, first_heard,
    last_heard)``, (R, tasks) arrays but ``work_over`` (R,). First every announcement
    delivered: of :data:`END_OF_WORK`, ``work_over``; of a task not heard finished, it
    becomes known (``last_heard`` now, ``first_heard`` the first time). Then every
    FINISHED of a task (not of a return to base) makes it finished for the receiver:
    not known, ``heard_done`` for good. Then, with a finite ``expiry`` [s], a known task
    not heard of for longer is forgotten: at every step (``every_step``, the timed
    tasks) or only at a step with deliveries (the orchard)."""
    known, heard_done, work_over, first_heard, last_heard = news
    pq, pq_due, pq_rx, _seq, due_rx = ring
    if not (every_step and expiry < math.inf) and not due_now_py(pq_due, wi, jittered, k):
        return np.empty(0, dtype=np.int64), np.empty((0, N_FIELDS))  # (most steps)
    n, cap = pq_rx.shape[1], pq.shape[0]
    head, hi = due_rows_py(pq_due, wi, jittered, k)
    n_ann = 0
    for h in range(head, hi):  # announcements: heard before this step's FINISHED
        row = h % cap
        if pq[row, F_KIND] != ANNOUNCE:
            continue
        j = int(pq[row, F_TASK])
        for r in range(n):
            if jittered and due_rx[row, r] != k:
                continue
            if not received_py(pq_rx, radio, wi, row, r, RI_ANN_DOWN):
                continue
            n_ann += 1
            if j == END_OF_WORK:
                work_over[r] = True
            elif not heard_done[r, j]:
                known[r, j] = True
                last_heard[r, j] = t
                if math.isnan(first_heard[r, j]):
                    first_heard[r, j] = t
    size = (hi - head) * n
    rcv = np.empty(size, dtype=np.int64)
    msgs = np.empty((size, N_FIELDS))
    d = 0
    for h in range(head, hi):  # robot messages, into the inbox
        row = h % cap
        kind = pq[row, F_KIND]
        if kind == ANNOUNCE:
            continue
        fin = kind == FINISHED and pq[row, F_TYPE] != RETURN
        j = int(pq[row, F_TASK])
        for r in range(n):
            if jittered and due_rx[row, r] != k:
                continue
            if not received_py(pq_rx, radio, wi, row, r, RI_MSG_DOWN):
                continue
            if fin:
                known[r, j] = False
                heard_done[r, j] = True
            rcv[d] = r
            for f in range(N_FIELDS):
                msgs[d, f] = pq[row, f]
            d += 1
    wi[RI_ANN_DELIVERED] += n_ann
    wi[RI_MSG_DELIVERED] += d
    if expiry < math.inf and (every_step or n_ann + d > 0):  # stale tasks are forgotten
        for r in range(n):
            for q in range(known.shape[1]):
                if known[r, q] and t - last_heard[r, q] > expiry:
                    known[r, q] = False
    return rcv[:d], msgs[:d]


def send_py(ring, chan, ge, wi, pose, rngs, k, t, sender, task, ttype, kind, sxy):
    """:meth:`Radio.send`: one send call of ``len(sender)`` messages (world 0 of
    ``rngs``)."""
    first = wi[RI_TAIL]
    for i in range(sender.shape[0]):
        ring_send_py(ring, chan, wi, pose, rngs, 0, k, t, sender[i], task[i], ttype[i],
                     kind[i], sxy[i, 0], sxy[i, 1])
    sent_py(ring, chan, ge, wi, rngs, 0, k, first)


_PIECES = ("ring_send_py", "sent_py", "ge_loss_py", "jitter_py", "uniform_py",
           "received_py", "due_rows_py", "due_now_py", "deliver_py")
_CALLED = ("ge_loss_py", "uniform_py")  # rare or drawing: calls, not inlined
_compiled: dict[str, Any] = {}
_python_pieces = {name: globals()[name] for name in _PIECES}  # kernels="python"


def compile_pieces() -> None:
    """Point this module's piece names at their compiled versions (inlined into what
    calls them, but for :data:`_CALLED`); compiled, or loaded from numba's cache, once.
    The orchard's batch step calls them through this module."""
    if _compiled:
        return
    import numba

    g = globals()
    for name in _PIECES:
        if name in _CALLED:
            g[name] = numba.njit(cache=True, fastmath=False, nogil=True)(g[name])
        else:
            g[name] = numba.njit(cache=True, fastmath=False, nogil=True,
                                 inline="always")(g[name])
    _compiled["pieces"] = True


_entries: dict[str, Any] = {}
_python = {"send": send_py, "collect": collect_py}


def _fn(name: str, compiled: bool):
    """:meth:`Radio.send`'s or :meth:`Radio.collect`'s function, compiled or not."""
    if not compiled:
        return _python[name]
    fn = _entries.get(name)
    if fn is None:
        import numba

        compile_pieces()
        fn = _entries[name] = numba.njit(cache=True, fastmath=False, nogil=True)(
            _python[name])
    return fn


_EMPTY_R = np.zeros(0, dtype=np.int64)
_EMPTY_M = np.zeros((0, N_FIELDS), dtype=np.float64)
_EMPTY_R.setflags(write=False)
_EMPTY_M.setflags(write=False)
