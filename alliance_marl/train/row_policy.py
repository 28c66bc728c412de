"""The per-task actor-critic of ``rl-params`` (version 2), an SB3 ``ActorCriticPolicy``.

Input: the row layout of :class:`~alliance_marl.train.task_rl.RowLayout` (a
"decides" flag, then ``R`` rows of ``C`` columns whose last column is the row's valid
flag). Module names (``state_dict`` keys) are fixed, for numpy inference
(:class:`~alliance_marl.train.nets.RowActor`):

Actor (decentralised: one robot's rows only)
    ``pi_enc``: per-row MLP ``C -> H -> H`` (tanh), the same weights for every row.
    Context: the mean of the valid rows' embeddings. ``pi_head``: per-row MLP
    ``[embedding, context] (2H) -> H`` (tanh) ``-> 3``: the Gaussian mean of that
    row's action. One ``log_std`` (3 entries) is shared by every row. Swapping two
    rows swaps their outputs and changes nothing else.
Critic
    ``vf_enc``: its own per-row MLP; the mean and the max of the valid rows'
    embeddings and the flag go through ``vf_head`` (``2H + 1 -> H -> 1``).
Masked likelihood
    The log-probability (and entropy) of an action sums over the valid rows only,
    and is 0 when the flag is off: padded rows and robots that do not decide at a
    step carry no policy gradient (their sampled actions are never applied). Their
    samples still train the critic.

Everything here is written for this package on top of SB3's PPO (rollouts, GAE, the
clipped loss and the optimiser are SB3's).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

__all__ = ["RowActorCritic"]


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.Tanh()]
    return nn.Sequential(*layers)


class RowActorCritic(ActorCriticPolicy):
    """See the module docstring. Extra ``policy_kwargs``: ``n_rows``, ``n_cols``,
    ``n_out`` (3), ``hidden`` (64), ``log_std_init``."""

    def __init__(self, observation_space: Any, action_space: Any, lr_schedule: Any, *,
                 n_rows: int, n_cols: int, n_out: int = 3, hidden: int = 64,
                 log_std_init: float = -0.5, **kw: Any) -> None:
        size = 1 + n_rows * n_cols
        if observation_space.shape != (size,) or action_space.shape != (n_rows * n_out,):
            raise ValueError(f"RowActorCritic: spaces {observation_space.shape} -> "
                             f"{action_space.shape} do not match n_rows={n_rows}, "
                             f"n_cols={n_cols}, n_out={n_out}")
        self._dims = (int(n_rows), int(n_cols), int(n_out), int(hidden), float(log_std_init))
        kw.pop("net_arch", None)
        super().__init__(observation_space, action_space, lr_schedule, net_arch=[], **kw)

    def _build(self, lr_schedule: Any) -> None:
        R, C, O, H, ls = self._dims
        self.pi_enc = _mlp([C, H, H])
        self.pi_head = nn.Sequential(nn.Linear(2 * H, H), nn.Tanh(), nn.Linear(H, O))
        self.vf_enc = _mlp([C, H, H])
        self.vf_head = nn.Sequential(nn.Linear(2 * H + 1, H), nn.Tanh(), nn.Linear(H, 1))
        self.log_std = nn.Parameter(torch.full((O,), ls))
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.orthogonal_(m.weight, gain=math.sqrt(2))
                nn.init.zeros_(m.bias)
        nn.init.orthogonal_(self.pi_head[-1].weight, gain=0.01)
        nn.init.orthogonal_(self.vf_head[-1].weight, gain=1.0)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    # ------------------------------------------------------------------ pieces
    def _split(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        R, C, *_ = self._dims
        obs = obs.float()
        flag = obs[:, :1]
        rows = obs[:, 1:].reshape(-1, R, C)
        return flag, rows, rows[..., -1:]

    def _mean(self, rows: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        e = self.pi_enc(rows)
        ctx = (e * valid).sum(1) / valid.sum(1).clamp(min=1.0)
        h = torch.cat([e, ctx.unsqueeze(1).expand_as(e)], dim=-1)
        return self.pi_head(h).flatten(1)

    def _value(self, flag: torch.Tensor, rows: torch.Tensor,
               valid: torch.Tensor) -> torch.Tensor:
        e = self.vf_enc(rows)
        mean = (e * valid).sum(1) / valid.sum(1).clamp(min=1.0)
        mx = torch.where(valid > 0.5, e, torch.full_like(e, -1.0)).max(1).values
        return self.vf_head(torch.cat([mean, mx, flag], dim=-1))

    def _mask(self, flag: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        O = self._dims[2]
        return (valid.squeeze(-1) * flag).repeat_interleave(O, dim=1)

    def _dist(self, mean: torch.Tensor) -> torch.distributions.Normal:
        std = self.log_std.exp().repeat(mean.shape[1] // self._dims[2])
        return torch.distributions.Normal(mean, std.expand_as(mean))

    # ------------------------------------------------------------------ SB3 API
    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        flag, rows, valid = self._split(obs)
        mean = self._mean(rows, valid)
        dist = self._dist(mean)
        actions = mean if deterministic else dist.sample()
        logp = (dist.log_prob(actions) * self._mask(flag, valid)).sum(1)
        return actions, self._value(flag, rows, valid), logp

    def evaluate_actions(self, obs: torch.Tensor, actions: torch.Tensor):
        flag, rows, valid = self._split(obs)
        dist = self._dist(self._mean(rows, valid))
        mask = self._mask(flag, valid)
        logp = (dist.log_prob(actions) * mask).sum(1)
        ent = (dist.entropy() * mask).sum(1)
        return self._value(flag, rows, valid), logp, ent

    def predict_values(self, obs: torch.Tensor) -> torch.Tensor:
        flag, rows, valid = self._split(obs)
        return self._value(flag, rows, valid)

    def _predict(self, observation: torch.Tensor, deterministic: bool = False):
        return self.forward(observation, deterministic)[0]

    def get_distribution(self, obs: torch.Tensor):  # pragma: no cover - not used by PPO
        raise NotImplementedError("RowActorCritic has a masked per-row Gaussian; use "
                                  "forward / evaluate_actions")
