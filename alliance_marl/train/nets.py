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
