"""The permutation-invariant actor (and IPPO critic) of :mod:`alliance_marl.train.mappo`,
in torch for training and in numpy for inference.

The network reads one robot's features (:mod:`alliance_marl.train.events`): its
``self`` row, one row per task slot and one per base.

- ``h = tanh(W_self · self)``.
- ``e_k = tanh(W_t2 · tanh(W_t1 · task_k))`` for every slot, with one set of weights
  shared by all slots.
- ``c = tanh(W_ctx · [h, mean_k e_k])``, the mean taken over valid slots (0 if none).
- Logits: idle ``w_idle · c``; task ``k``: ``w_t · tanh(W_th · [c, e_k])``; base
  ``j``: ``w_b · tanh(W_bh · [c, base_j])``. The critic variant outputs ``w_v · c``.

Permuting the task slots permutes the task logits the same way and leaves idle, the
bases and the value unchanged (tested). The sizes are independent of the number of
slots and bases, so a network runs on orchards with other slot counts.

:class:`SetActorNumpy` is the same forward pass in numpy (float32), used to collect
training data and by the registry policies; its parity with the torch module is
tested. Weights are a flat ``{name: array}`` dict (:data:`PARAM_SHAPES`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["PARAM_SHAPES", "SetActorNumpy", "make_set_net", "masked_logits"]


def PARAM_SHAPES(n_self: int, n_task: int, n_base: int, hidden: int, head: str
                 ) -> dict[str, tuple[int, ...]]:
    """``name -> shape`` of every weight (``head`` is ``"policy"`` or ``"value"``)."""
    H = hidden
    shapes = {"self.weight": (H, n_self), "self.bias": (H,),
              "task1.weight": (H, n_task), "task1.bias": (H,),
              "task2.weight": (H, H), "task2.bias": (H,),
              "ctx.weight": (H, 2 * H), "ctx.bias": (H,)}
    if head == "policy":
        shapes.update({"idle.weight": (1, H), "idle.bias": (1,),
                       "task_head.weight": (H, 2 * H), "task_head.bias": (H,),
                       "task_out.weight": (1, H), "task_out.bias": (1,),
                       "base_head.weight": (H, H + n_base), "base_head.bias": (H,),
                       "base_out.weight": (1, H), "base_out.bias": (1,)})
    elif head == "value":
        shapes.update({"value.weight": (1, H), "value.bias": (1,)})
    else:
        raise ValueError(f"head = {head!r}: expected 'policy' or 'value'")
    return shapes


def masked_logits(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.where(mask, logits, -np.inf)


class SetActorNumpy:
    """Numpy forward pass of the policy network (module docstring)."""

    def __init__(self, params: Mapping[str, np.ndarray]) -> None:
        p = {k: np.asarray(v, np.float32) for k, v in params.items()}
        H, n_self = p["self.weight"].shape
        n_task = p["task1.weight"].shape[1]
        n_base = p["base_head.weight"].shape[1] - H
        want = PARAM_SHAPES(n_self, n_task, n_base, H, "policy")
        if set(p) != set(want):
            raise ValueError(f"policy weights {sorted(set(p) ^ set(want))} missing or "
                             "unexpected")
        for k, s in want.items():
            if p[k].shape != s:
                raise ValueError(f"weight {k!r} has shape {p[k].shape}, expected {s}")
        self.p, self.hidden = p, H
        self.n_self, self.n_task, self.n_base = n_self, n_task, n_base

    def _lin(self, name: str, x: np.ndarray) -> np.ndarray:
        return x @ self.p[name + ".weight"].T + self.p[name + ".bias"]

    def logits(self, self_f: np.ndarray, tasks: np.ndarray, bases: np.ndarray
               ) -> np.ndarray:
        """``(N, 1 + slots + bases)`` unmasked logits."""
        h = np.tanh(self._lin("self", self_f))
        e = np.tanh(self._lin("task2", np.tanh(self._lin("task1", tasks))))
        valid = tasks[..., :1]
        n = np.maximum(valid.sum(-2), 1.0)
        pooled = (e * valid).sum(-2) / n
        c = np.tanh(self._lin("ctx", np.concatenate([h, pooled], -1)))
        S, nb = tasks.shape[-2], bases.shape[-2]
        ce = np.broadcast_to(c[:, None, :], (c.shape[0], S, c.shape[1]))
        lt = self._lin("task_out", np.tanh(self._lin("task_head",
                                                     np.concatenate([ce, e], -1))))[..., 0]
        cb = np.broadcast_to(c[:, None, :], (c.shape[0], nb, c.shape[1]))
        lb = self._lin("base_out", np.tanh(self._lin("base_head",
                                                     np.concatenate([cb, bases], -1))))[..., 0]
        li = self._lin("idle", c)
        return np.concatenate([li, lt, lb], -1).astype(np.float32)

    def act(self, feats: Mapping[str, np.ndarray], rng: np.random.Generator | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """``(actions, log_probs)``: masked argmax without ``rng``, a sample with it."""
        lg = masked_logits(self.logits(feats["self"], feats["tasks"], feats["bases"]),
                           feats["mask"]).astype(np.float64)
        m = lg.max(-1, keepdims=True)
        z = np.exp(lg - m)
        logp_all = lg - m - np.log(z.sum(-1, keepdims=True))
        if rng is None:
            a = lg.argmax(-1)
        else:
            u = rng.random(len(lg))
            cdf = np.cumsum(np.exp(logp_all), -1)
            a = np.minimum((cdf < u[:, None] * cdf[:, -1:]).sum(-1), lg.shape[-1] - 1)
            a = np.where(feats["mask"][np.arange(len(a)), a], a, lg.argmax(-1))
        return a.astype(np.int64), logp_all[np.arange(len(a)), a].astype(np.float32)


def make_set_net(n_self: int, n_task: int, n_base: int, hidden: int, head: str) -> Any:
    """The torch module (``forward(self, tasks, bases) -> logits`` for ``"policy"``,
    ``-> value (N, 1)`` for ``"value"``); its ``state_dict`` names are
    :data:`PARAM_SHAPES`'s."""
    import torch
    from torch import nn

    PARAM_SHAPES(n_self, n_task, n_base, hidden, head)  # validates head

    class SetNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            H = hidden
            self.head = head
            self.self = nn.Linear(n_self, H)
            self.task1 = nn.Linear(n_task, H)
            self.task2 = nn.Linear(H, H)
            self.ctx = nn.Linear(2 * H, H)
            if head == "policy":
                self.idle = nn.Linear(H, 1)
                self.task_head = nn.Linear(2 * H, H)
                self.task_out = nn.Linear(H, 1)
                self.base_head = nn.Linear(H + n_base, H)
                self.base_out = nn.Linear(H, 1)
                for out in (self.idle, self.task_out, self.base_out):
                    nn.init.orthogonal_(out.weight, gain=0.01)
                    nn.init.zeros_(out.bias)
            else:
                self.value = nn.Linear(H, 1)

        def forward(self, self_f, tasks, bases):
            h = torch.tanh(self.self(self_f))
            e = torch.tanh(self.task2(torch.tanh(self.task1(tasks))))
            valid = tasks[..., :1]
            pooled = (e * valid).sum(-2) / valid.sum(-2).clamp_min(1.0)
            c = torch.tanh(self.ctx(torch.cat([h, pooled], -1)))
            if self.head == "value":
                return self.value(c)
            ce = c.unsqueeze(-2).expand(*e.shape[:-1], c.shape[-1])
            lt = self.task_out(torch.tanh(self.task_head(torch.cat([ce, e], -1))))[..., 0]
            cb = c.unsqueeze(-2).expand(*bases.shape[:-1], c.shape[-1])
            lb = self.base_out(torch.tanh(self.base_head(torch.cat([cb, bases], -1))))[..., 0]
            return torch.cat([self.idle(c), lt, lb], -1)

    return SetNet()
