"""Numpy inference of the SB3 actors stored in checkpoints (no torch needed).

A checkpoint stores the SB3 policy's ``state_dict`` as plain arrays. The actor
(deterministic action) is rebuilt here from the tensor names SB3 uses:

========== ======================================= ============================
algo       hidden layers                           head → action
========== ======================================= ============================
ppo        ``mlp_extractor.policy_net.{0,2,..}``   ``action_net`` → Gaussian
                                                   mean, clipped to [-1, 1]
sac        ``actor.latent_pi.{0,2,..}``            ``actor.mu`` → tanh
maskable   ``mlp_extractor.policy_net.{0,2,..}``   ``action_net`` → logits, masked
_ppo                                               argmax
========== ======================================= ============================

Hidden activations: ``tanh`` (SB3's default for PPO) or ``relu`` (SAC), recorded in
the checkpoint metadata.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import numpy as np

__all__ = ["MlpActor", "ACTOR_PREFIX"]

ACTOR_PREFIX = {
    "ppo": ("mlp_extractor.policy_net", "action_net", "clip"),
    "maskable_ppo": ("mlp_extractor.policy_net", "action_net", "logits"),
    "sac": ("actor.latent_pi", "actor.mu", "tanh"),
}
_ACT = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class MlpActor:
    """Deterministic actor: hidden ``(W, b)`` layers, a head, an output transform."""

    def __init__(self, hidden: list[tuple[np.ndarray, np.ndarray]],
                 head: tuple[np.ndarray, np.ndarray], activation: str, output: str) -> None:
        if activation not in _ACT:
            raise ValueError(f"activation {activation!r}: expected one of {sorted(_ACT)}")
        if output not in ("clip", "tanh", "logits"):
            raise ValueError(f"output {output!r}: expected clip, tanh or logits")
        self.hidden = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in hidden]
        self.head = (np.asarray(head[0], np.float64), np.asarray(head[1], np.float64))
        self.activation = activation
        self._act = _ACT[activation]
        self.output = output
        dims = [w.shape for w, _ in self.hidden] + [self.head[0].shape]
        for (_, i), (o, _) in zip(dims[1:], dims[:-1], strict=True):
            if i != o:
                raise ValueError(f"actor layer shapes {dims} do not chain")
        self.in_dim = int(dims[0][1])
        self.out_dim = int(self.head[0].shape[0])

    @classmethod
    def from_state_dict(cls, arrays: Mapping[str, np.ndarray], algo: str,
                        activation: str) -> MlpActor:
        if algo not in ACTOR_PREFIX:
            raise ValueError(f"algo {algo!r}: expected one of {sorted(ACTOR_PREFIX)}")
        body, head, output = ACTOR_PREFIX[algo]
        pat = re.compile(rf"^{re.escape(body)}\.(\d+)\.weight$")
        idx = sorted(int(m.group(1)) for k in arrays if (m := pat.match(k)))
        hidden = []
        for i in idx:
            hidden.append((arrays[f"{body}.{i}.weight"], arrays[f"{body}.{i}.bias"]))
        try:
            h = (arrays[f"{head}.weight"], arrays[f"{head}.bias"])
        except KeyError:
            raise ValueError(f"state dict has no {head}.weight/.bias (algo {algo!r})") from None
        return cls(hidden, h, activation, output)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Raw head output for ``x`` of shape ``(in_dim,)`` or ``(B, in_dim)``."""
        h = np.asarray(x, dtype=np.float64)
        for w, b in self.hidden:
            h = self._act(h @ w.T + b)
        return h @ self.head[0].T + self.head[1]

    def act(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Deterministic action(s): Box actions in [-1, 1], or Discrete indices
        (``logits``; ``mask`` (B, n) bool restricts the choice)."""
        z = self.forward(x)
        if self.output == "clip":
            return np.clip(z, -1.0, 1.0)
        if self.output == "tanh":
            return np.tanh(z)
        if mask is not None:
            m = np.asarray(mask, dtype=bool).reshape(z.shape)
            z = np.where(m, z, -np.inf)
        return np.argmax(z, axis=-1)


ROW_TENSORS = ("pi_enc.0", "pi_enc.2", "pi_head.0", "pi_head.2")
"""Actor layers of :class:`~alliance_marl.train.row_policy.RowActorCritic`."""


class RowActor:
    """Numpy actor of ``rl-params`` version 2 (the per-row network of
    :mod:`alliance_marl.train.row_policy`): deterministic action = the per-row
    Gaussian mean, clipped to [-1, 1]."""

    def __init__(self, layers: Mapping[str, tuple[np.ndarray, np.ndarray]], n_rows: int,
                 n_cols: int) -> None:
        try:
            (w1, b1), (w2, b2), (w3, b3), (w4, b4) = (
                (np.asarray(layers[k][0], np.float64), np.asarray(layers[k][1], np.float64))
                for k in ROW_TENSORS)
        except KeyError as exc:
            raise ValueError(f"row actor: no layer {exc.args[0]!r}") from None
        h = w1.shape[0]
        shapes = [w1.shape, w2.shape, w3.shape, w4.shape]
        if (w1.shape[1] != n_cols or w2.shape != (h, h) or w3.shape != (h, 2 * h)
                or w4.shape[1] != h or any(b.shape != (w.shape[0],) for w, b in (
                    (w1, b1), (w2, b2), (w3, b3), (w4, b4)))):
            raise ValueError(f"row actor: layer shapes {shapes} do not fit {n_cols} columns")
        self.W = ((w1, b1), (w2, b2), (w3, b3), (w4, b4))
        self.n_rows, self.n_cols, self.hidden = int(n_rows), int(n_cols), int(h)
        self.n_out = int(w4.shape[0])
        self.in_dim = 1 + self.n_rows * self.n_cols
        self.out_dim = self.n_rows * self.n_out

    def with_rows(self, n_rows: int) -> RowActor:
        """The same network for ``n_rows`` rows (its weights do not depend on the row
        count: it runs on envs with more or fewer task slots or bases)."""
        return RowActor(dict(zip(ROW_TENSORS, self.W, strict=True)), n_rows, self.n_cols)

    @classmethod
    def from_state_dict(cls, arrays: Mapping[str, np.ndarray], n_rows: int,
                        n_cols: int) -> RowActor:
        layers = {}
        for k in ROW_TENSORS:
            try:
                layers[k] = (arrays[f"{k}.weight"], arrays[f"{k}.bias"])
            except KeyError:
                raise ValueError(f"state dict has no {k}.weight/.bias (rl-params v2)"
                                 ) from None
        return cls(layers, n_rows, n_cols)

    def act(self, x: np.ndarray) -> np.ndarray:
        """Actions ``(B, n_rows * n_out)`` in [-1, 1] for inputs ``(B, in_dim)``."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.in_dim)
        rows = x[:, 1:].reshape(len(x), self.n_rows, self.n_cols)
        valid = rows[..., -1:]
        (w1, b1), (w2, b2), (w3, b3), (w4, b4) = self.W
        e = np.tanh(np.tanh(rows @ w1.T + b1) @ w2.T + b2)
        ctx = (e * valid).sum(1) / np.maximum(valid.sum(1), 1.0)
        h = np.concatenate([e, np.broadcast_to(ctx[:, None, :], e.shape)], axis=-1)
        out = np.tanh(h @ w3.T + b3) @ w4.T + b4
        return np.clip(out.reshape(len(x), -1), -1.0, 1.0)
