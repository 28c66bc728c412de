"""MAPPO and IPPO on the batched orchard, with decisions on events.

Both train one actor shared by every robot (:mod:`alliance_marl.train.set_nets`: a
permutation-invariant network over the robot's own features and one row per task it
knows). They differ only in the critic:

- **MAPPO**: a centralised critic ``V(state, robot)`` on the env's global
  ``state()`` (true robot poses, loads, targets, every task of the episode, the
  time) and a one-hot of the robot's index, normalised by running statistics.
- **IPPO**: a local critic with the actor's architecture on the robot's own
  features.

The critic is used in training only; execution is decentralised (each robot's
actor reads only its own observation, :mod:`alliance_marl.train.events`).

Decisions (semi-Markov)
    A robot decides on its own events (:class:`~alliance_marl.train.events.RobotEvents`):
    steps with no choice cost no sample. Sample ``k`` of a robot holds its features,
    the chosen target and its log-probability, the team reward summed from the
    decision to the robot's next decision with per-step discount (``gamma`` is per
    second, so a step of ``dt`` is discounted by ``gamma ** dt``), minus
    ``mission_cost`` per second until the episode ends (0.1 by default; 0 trains on
    the env's reward as it is, but then the deterministic actor learns to idle with
    its last load instead of delivering it, see the checkpoints README), and
    ``gamma ** Δt`` over the time Δt to the next decision. Advantages are GAE over
    each robot's decisions with those per-sample discounts; a robot's last decision
    of an episode is terminal (or bootstrapped from the final state when the episode
    was truncated). A decision whose next one falls in the next iteration is kept and
    trained on there (its log-probability is the one it was sampled with).

What comes from TorchRL and what does not
    TorchRL gives the PPO objective (``ClipPPOLoss``: clipped ratio, entropy bonus,
    critic loss, advantage normalisation), the masked categorical policy
    (``ProbabilisticActor`` with ``MaskedCategorical``), the critic wrapper
    (``ValueOperator``), GAE (``generalized_advantage_estimate``, given a per-sample
    discount tensor; tested against a direct computation); the batch is a
    ``TensorDict`` (tensordict), cut into shuffled minibatches by index. Written
    here: the event-driven collector over the vector env, because TorchRL's
    collectors step every agent at every env step; the semi-Markov returns and the
    trajectory layout for GAE; the set network; the running state normaliser; numpy
    inference.

Collection runs the actor in numpy (:class:`~alliance_marl.train.set_nets.SetActorNumpy`
with the current weights), the same code the registry policies run, over
``orchard_v0.vector_env`` (its compiled fast path when the config is in scope).
Validation runs the deterministic actor (masked argmax) on seeds 5000+ every
``eval_every`` iterations; the curve (validation μ(T_task), F_ratio and the training
return against env steps) goes to ``<out>-curve.csv`` and ``.png``. The checkpoint
(``<out>.npz``, :mod:`alliance_marl.train.checkpoint`) holds the actor's weights
and the critic's. With ``select="best"`` (the default) they are those of the
validation with the lowest μ(T_task) among those that completed every task and ended
every episode with every apple delivered (``val_undelivered``: the share of
validation episodes cut at ``max_time`` with apples still on board), falling back to
the fewest such episodes (validation seeds only; the comparison's held-out seeds are
10000+); the metadata records which iteration and env step that was. The learning
rate decays linearly to 0 over ``total_env_steps`` (``lr_schedule="linear"``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from alliance_marl.envs.config import ConfigError
from alliance_marl.train.events import N_BASE_F, N_SELF_F, N_TASK_F, RobotEvents, team_layout
from alliance_marl.train.set_nets import SetActorNumpy

__all__ = ["MappoConfig", "EventCollector", "train_mappo", "evaluate_actor",
           "VALIDATION_SEED", "ALGOS"]

ALGOS = ("mappo", "ippo")
VALIDATION_SEED = 5000


@dataclasses.dataclass(frozen=True)
class MappoConfig:
    """Training settings. Every field is validated on construction; an error names
    the field and what was expected."""

    algo: str = "mappo"
    preset: str = "default"
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    total_env_steps: int = 30_000_000
    num_envs: int = 64
    rollout_steps: int = 1024
    gamma: float = 0.99
    lmbda: float = 0.95
    lr: float = 3e-4
    lr_schedule: str = "linear"
    epochs: int = 5
    minibatch: int = 512
    clip: float = 0.2
    entropy_coef: float = 0.01
    critic_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: int = 64
    critic_hidden: int = 128
    tau: float = 2.0
    idle_period: float = 5.0
    mission_cost: float = 0.1
    eval_every: int = 20
    eval_seeds: int = 16
    select: str = "best"
    references: tuple[str, ...] = ("alliance", "greedy")
    seed: int = 0
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(f"algo = {self.algo!r}: expected one of {ALGOS}")
        if self.lr_schedule not in ("constant", "linear"):
            raise ConfigError(f"lr_schedule = {self.lr_schedule!r}: expected 'constant' or "
                              "'linear' (to 0 at total_env_steps)")
        if self.select not in ("best", "last"):
            raise ConfigError(f"select = {self.select!r}: expected 'best' (the actor of "
                              "the best validation) or 'last'")
        if not (isinstance(self.references, (tuple, list))
                and all(isinstance(r, str) for r in self.references)):
            raise ConfigError(f"references = {self.references!r}: expected registry "
                              "policy names")
        if not isinstance(self.preset, str):
            raise ConfigError(f"preset = {self.preset!r}: expected a preset name")
        if not isinstance(self.overrides, Mapping):
            raise ConfigError(f"overrides = {self.overrides!r}: expected a mapping")
        ints = {"total_env_steps": 1, "num_envs": 1, "rollout_steps": 1, "epochs": 1,
                "minibatch": 1, "hidden": 1, "critic_hidden": 1, "eval_every": 1,
                "eval_seeds": 0, "seed": 0, "torch_threads": 1}
        for name, lo in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ConfigError(f"{name} = {v!r}: expected an integer >= {lo}")
        unit = {"gamma": (0.0, 1.0), "lmbda": (0.0, 1.0), "clip": (0.0, 1.0)}
        for name, (lo, hi) in unit.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo < v <= hi):
                raise ConfigError(f"{name} = {v!r}: expected a number in ({lo}, {hi}]")
        for name in ("lr", "max_grad_norm", "tau", "idle_period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} = {v!r}: expected a finite number > 0")
        for name in ("entropy_coef", "critic_coef", "mission_cost"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} = {v!r}: expected a finite number >= 0")
        if self.overrides.get("action_mode", "task") != "task":
            raise ConfigError("overrides: action_mode must be 'task' (targets are the "
                             "actions)")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["overrides"] = dict(self.overrides)
        d["references"] = list(self.references)
        return d


# ---------------------------------------------------------------------- collection
class EventCollector:
    """Steps ``venv`` with the actor on events and returns finished decision samples
    (module docstring). ``centralised``: critic inputs are ``state()`` rows (MAPPO);
    otherwise the actor's own features (IPPO)."""

    def __init__(self, venv: Any, team: RobotEvents, *, gamma: float, centralised: bool,
                 rng: np.random.Generator, mission_cost: float = 0.0) -> None:
        self.venv, self.team, self.rng = venv, team, rng
        self.centralised = bool(centralised)
        B, R = team.B, team.R
        self.B, self.R = B, R
        dt = float(venv.envs[0].unwrapped.config.dt)
        self.gamma_step = float(gamma) ** dt
        self.step_cost = float(mission_cost) * dt
        self.state_dim = int(venv.envs[0].unwrapped.state_space.shape[0])
        S, T, nb, nt = self.state_dim, team.n_slots, team.n_bases, team.n_targets
        self.p_self = np.zeros((B, R, N_SELF_F), np.float32)
        self.p_tasks = np.zeros((B, R, T, N_TASK_F), np.float32)
        self.p_bases = np.zeros((B, R, nb, N_BASE_F), np.float32)
        self.p_mask = np.zeros((B, R, nt), bool)
        self.p_state = np.zeros((B, R, S), np.float32)
        self.p_action = np.zeros((B, R), np.int64)
        self.p_logp = np.zeros((B, R), np.float32)
        self.p_ret = np.zeros((B, R))
        self.p_disc = np.ones((B, R))
        self.p_open = np.zeros((B, R), bool)
        self.p_seq = np.zeros((B, R), np.int64)
        self.seq = np.zeros((B, R), np.int64)
        self.obs: dict[str, np.ndarray] | None = None
        self.episode_return = np.zeros(B)
        self.env_steps = 0
        self.finished: list[dict[str, Any]] = []  # per episode: return and metrics

    def start(self, seed: int) -> None:
        self.obs, _ = self.venv.reset(seed=seed)
        self.team.reset()

    def _states(self, b: np.ndarray) -> np.ndarray:
        out = np.empty((len(b), self.state_dim), np.float32)
        cache: dict[int, np.ndarray] = {}
        for k, e in enumerate(b.tolist()):
            if e not in cache:
                cache[e] = np.asarray(self.venv.envs[e].state(), np.float32)
            out[k] = cache[e]
        return out

    def _close(self, out: dict[str, list], b: np.ndarray, i: np.ndarray, *,
               terminated: np.ndarray, nxt: Mapping[str, np.ndarray]) -> None:
        """Finish the open samples of robots ``(b, i)``; ``nxt`` holds the critic's
        inputs at the next decision point (rows aligned with ``b``)."""
        keep = self.p_open[b, i]
        if not keep.any():
            return
        b, i, terminated = b[keep], i[keep], terminated[keep]
        nxt = {k: v[keep] for k, v in nxt.items()}
        out["self"].append(self.p_self[b, i])
        out["tasks"].append(self.p_tasks[b, i])
        out["bases"].append(self.p_bases[b, i])
        out["mask"].append(self.p_mask[b, i])
        out["state"].append(self.p_state[b, i])
        out["agent"].append(i.copy())
        out["action"].append(self.p_action[b, i])
        out["logp"].append(self.p_logp[b, i])
        out["reward"].append(self.p_ret[b, i].astype(np.float32))
        out["gamma"].append(self.p_disc[b, i].astype(np.float32))
        out["terminated"].append(terminated.astype(bool))
        out["traj"].append((b * self.R + i).astype(np.int64))
        out["seq"].append(self.p_seq[b, i])
        for k, v in nxt.items():
            out["next_" + k].append(v)
        self.p_open[b, i] = False

    def _critic_inputs(self, b: np.ndarray, i: np.ndarray, feats: Mapping[str, np.ndarray]
                       ) -> dict[str, np.ndarray]:
        st = self._states(b) if self.centralised else np.zeros((len(b), self.state_dim),
                                                                np.float32)
        return {"self": feats["self"], "tasks": feats["tasks"], "bases": feats["bases"],
                "state": st}

    def collect(self, n_steps: int, actor: SetActorNumpy) -> dict[str, np.ndarray]:
        """Advance every env ``n_steps`` steps; the decision samples finished meanwhile."""
        if self.obs is None:
            raise RuntimeError("call start(seed) first")
        out: dict[str, list] = {k: [] for k in (
            "self", "tasks", "bases", "mask", "state", "agent", "action", "logp", "reward",
            "gamma", "terminated", "traj", "seq", "next_self", "next_tasks", "next_bases",
            "next_state")}
        venv, team, obs = self.venv, self.team, self.obs
        for _ in range(n_steps):
            acts, decided = team.decide(obs, actor, venv.episode_start, rng=self.rng)
            if decided is not None:
                b, i, feats, a, logp = decided
                crit = self._critic_inputs(b, i, feats)
                self._close(out, b, i, terminated=np.zeros(len(b), bool), nxt=crit)
                self.p_self[b, i] = feats["self"]
                self.p_tasks[b, i] = feats["tasks"]
                self.p_bases[b, i] = feats["bases"]
                self.p_mask[b, i] = feats["mask"]
                self.p_state[b, i] = crit["state"]
                self.p_action[b, i] = a
                self.p_logp[b, i] = logp
                self.p_ret[b, i] = 0.0
                self.p_disc[b, i] = 1.0
                self.p_open[b, i] = True
                self.p_seq[b, i] = self.seq[b, i]
                self.seq[b, i] += 1
            real = ~venv.awaiting_reset
            obs, rew, term, trunc, infos = venv.step(acts)
            self.env_steps += int(real.sum())
            rew = np.where(real[:, None], rew - self.step_cost, 0.0)
            self.p_ret += np.where(self.p_open, self.p_disc * rew, 0.0)
            self.p_disc = np.where(self.p_open, self.p_disc * self.gamma_step, self.p_disc)
            self.episode_return += rew[:, 0]
            ended = np.flatnonzero(term | trunc)
            if len(ended):
                self._end(out, obs, ended, term, infos)
        self.obs = obs
        return {k: (np.concatenate(v) if v else None) for k, v in out.items()}

    def _end(self, out: dict[str, list], obs: Mapping[str, np.ndarray], ended: np.ndarray,
             term: np.ndarray, infos: Mapping[str, Any]) -> None:
        b = np.repeat(ended, self.R)
        i = np.tile(np.arange(self.R), len(ended))
        feats = self.team.features(obs, b, i)
        crit = self._critic_inputs(b, i, feats)
        self._close(out, b, i, terminated=term[b], nxt=crit)
        metrics = infos.get("metrics", {})
        for e in ended.tolist():
            m = {k: float(v[e]) for k, v in metrics.items()} if metrics else {}
            self.finished.append({"return": float(self.episode_return[e]), **m})
            self.episode_return[e] = 0.0


def _cat_empty(batch: Mapping[str, Any]) -> bool:
    return batch["action"] is None or len(batch["action"]) == 0


# ---------------------------------------------------------------------- evaluation
def evaluate_actor(actor: SetActorNumpy, *, preset: str = "default",
                   overrides: Mapping[str, Any] | None = None, seeds: list[int],
                   tau: float = 2.0, idle_period: float = 5.0) -> list[dict[str, float]]:
    """Run the deterministic actor (masked argmax) for one episode on each seed in one
    vector env; ``metrics()`` of each episode, in seed order."""
    from alliance_marl.envs import orchard_v0

    venv = orchard_v0.vector_env(num_envs=len(seeds), preset=preset, **dict(overrides or {}))
    team = RobotEvents(team_layout(venv.envs[0]), len(seeds), tau=tau, idle_period=idle_period)
    obs, _ = venv.reset(seed=[int(s) for s in seeds])
    done = np.zeros(len(seeds), bool)
    result: list[dict[str, float] | None] = [None] * len(seeds)
    while not done.all():
        # an env that ended autoresets; what it does then is ignored
        acts, _ = team.decide(obs, actor, venv.episode_start, skip=done)
        obs, _, term, trunc, infos = venv.step(acts)
        for e in np.flatnonzero((term | trunc) & ~done).tolist():
            result[e] = {k: float(v[e]) for k, v in infos["metrics"].items()}
            done[e] = True
    venv.close()
    return [r for r in result if r is not None]


# ---------------------------------------------------------------------- training
def _torch_modules(cfg: MappoConfig, layout: Mapping[str, Any], state_dim: int) -> tuple:
    """``(actor net, TorchRL actor, critic net, TorchRL critic)`` for ``cfg.algo``."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MaskedCategorical, ProbabilisticActor, ValueOperator

    from alliance_marl.train.set_nets import make_set_net

    net = make_set_net(N_SELF_F, N_TASK_F, N_BASE_F, cfg.hidden, "policy")
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["self", "tasks", "bases"], out_keys=["logits"]),
        in_keys={"logits": "logits", "mask": "mask"}, out_keys=["action"],
        distribution_class=MaskedCategorical, return_log_prob=True,
        log_prob_key="action_log_prob")
    R = int(layout["n_robots"])
    if cfg.algo == "mappo":
        critic_net = CentralCritic(state_dim, R, cfg.critic_hidden)
        critic = ValueOperator(critic_net, in_keys=["state", "agent"])
    else:
        critic_net = make_set_net(N_SELF_F, N_TASK_F, N_BASE_F, cfg.hidden, "value")
        critic = ValueOperator(critic_net, in_keys=["self", "tasks", "bases"])
    return net, actor, critic_net, critic


def _central_critic_class() -> type:
    import torch
    from torch import nn

    class _CentralCritic(nn.Module):
        """``V(state, robot)``: an MLP on the running-normalised global state and a
        one-hot of the robot index. Reads ``state`` and ``agent`` only."""

        def __init__(self, state_dim: int, n_robots: int, hidden: int) -> None:
            super().__init__()
            self.n_robots = n_robots
            self.register_buffer("mean", torch.zeros(state_dim))
            self.register_buffer("var", torch.ones(state_dim))
            self.register_buffer("count", torch.zeros(()))
            self.mlp = nn.Sequential(nn.Linear(state_dim + n_robots, hidden), nn.Tanh(),
                                     nn.Linear(hidden, hidden), nn.Tanh(),
                                     nn.Linear(hidden, 1))

        @torch.no_grad()
        def update_stats(self, x: torch.Tensor) -> None:
            n = float(x.shape[0])
            if n == 0:
                return
            m, v = x.mean(0), x.var(0, unbiased=False)
            c = float(self.count)
            tot = c + n
            delta = m - self.mean
            self.mean += delta * n / tot
            self.var.copy_((self.var * c + v * n + delta ** 2 * c * n / tot) / tot)
            self.count.fill_(tot)

        def forward(self, state, agent):
            z = ((state - self.mean) / (self.var.sqrt() + 1e-4)).clamp(-10.0, 10.0)
            oh = nn.functional.one_hot(agent.long().squeeze(-1) if agent.dim() > 1 and
                                       agent.shape[-1] == 1 else agent.long(),
                                       self.n_robots).to(z.dtype)
            return self.mlp(torch.cat([z, oh], -1))

    return _CentralCritic


def CentralCritic(state_dim: int, n_robots: int, hidden: int) -> Any:
    """The MAPPO critic module (see ``_central_critic_class``)."""
    return _central_critic_class()(state_dim, n_robots, hidden)


def gae_batch(batch: Mapping[str, np.ndarray], value: np.ndarray, next_value: np.ndarray,
              lmbda: float) -> tuple[np.ndarray, np.ndarray]:
    """Semi-Markov GAE over each robot's decisions: TorchRL's
    ``generalized_advantage_estimate`` on a ``(trajectories, decisions, 1)`` layout
    with a per-sample discount ``gamma ** Δt``. Returns ``(advantage, value_target)``
    aligned with the batch rows."""
    import torch
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    traj, seq = batch["traj"], batch["seq"]
    order = np.lexsort((seq, traj))
    tr = traj[order]
    uniq, start, counts = np.unique(tr, return_index=True, return_counts=True)
    row = np.repeat(np.arange(len(uniq)), counts)
    col = np.arange(len(tr)) - np.repeat(start, counts)
    n, T = len(uniq), int(counts.max())
    sq = seq[order]
    # a decision chains to the next row only if that row is its successor
    succ = np.zeros(len(tr), bool)
    succ[:-1] = (tr[1:] == tr[:-1]) & (sq[1:] == sq[:-1] + 1)
    term = batch["terminated"][order]
    done = term | ~succ

    def pad(x: np.ndarray, fill: float) -> torch.Tensor:
        out = np.full((n, T, 1), fill, np.float32)
        out[row, col, 0] = x
        return torch.from_numpy(out)

    gamma = pad(batch["gamma"][order], 0.0)
    adv, tgt = generalized_advantage_estimate(
        gamma, float(lmbda), pad(value[order], 0.0), pad(next_value[order], 0.0),
        pad(batch["reward"][order], 0.0), pad(done, 1.0).bool(), pad(term, 1.0).bool())
    a = np.empty(len(tr), np.float32)
    g = np.empty(len(tr), np.float32)
    a[order] = adv.numpy()[row, col, 0]
    g[order] = tgt.numpy()[row, col, 0]
    return a, g


def _to_td(batch: Mapping[str, np.ndarray], prefix: str = "") -> Any:
    import torch
    from tensordict import TensorDict

    keys = ("self", "tasks", "bases", "state")
    d = {k: torch.from_numpy(np.ascontiguousarray(batch[prefix + k])) for k in keys}
    n = len(batch["action"])
    if not prefix:
        d["mask"] = torch.from_numpy(batch["mask"])
        d["action"] = torch.from_numpy(batch["action"])
        d["action_log_prob"] = torch.from_numpy(batch["logp"])
    d["agent"] = torch.from_numpy(batch["agent"]).unsqueeze(-1)
    return TensorDict(d, batch_size=[n])


def actor_arrays(net: Any) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in
            net.state_dict().items()}


def train_mappo(cfg: MappoConfig, out: str, *, log: Callable[[str], None] | None = print,
                ) -> dict[str, Any]:
    """Train ``cfg.algo`` and write ``<out>.npz`` and ``<out>-curve.csv`` / ``.png``;
    returns a summary (paths, env steps, samples, wall time, throughput, the last
    validation)."""
    import torch
    from torchrl.objectives import ClipPPOLoss

    from alliance_marl.envs import orchard_v0

    log = log or (lambda s: None)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    rng = np.random.default_rng(cfg.seed)
    venv = orchard_v0.vector_env(num_envs=cfg.num_envs, preset=cfg.preset,
                                 **dict(cfg.overrides))
    layout = team_layout(venv.envs[0])
    team = RobotEvents(layout, cfg.num_envs, tau=cfg.tau, idle_period=cfg.idle_period)
    col = EventCollector(venv, team, gamma=cfg.gamma, centralised=cfg.algo == "mappo",
                         rng=rng, mission_cost=cfg.mission_cost)
    net, actor, critic_net, critic = _torch_modules(cfg, layout, col.state_dim)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy_coef,
                       critic_coeff=cfg.critic_coef, normalize_advantage=True,
                       loss_critic_type="l2")
    loss.set_keys(action="action", sample_log_prob="action_log_prob",
                  value="state_value", advantage="advantage", value_target="value_target")
    opt = torch.optim.Adam(loss.parameters(), lr=cfg.lr)
    col.start(seed=cfg.seed * 1000 + 1)
    val_seeds = [VALIDATION_SEED + k for k in range(cfg.eval_seeds)]
    refs = reference_rows(cfg, val_seeds) if cfg.eval_seeds else {}
    curve: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    it, samples = 0, 0
    t_collect = t_update = 0.0
    last_val: dict[str, float] = {}
    best: tuple[Any, int, int, dict, dict, dict] | None = None
    while col.env_steps < cfg.total_env_steps:
        it += 1
        if cfg.lr_schedule == "linear":
            frac = max(0.0, 1.0 - col.env_steps / cfg.total_env_steps)
            for group in opt.param_groups:
                group["lr"] = cfg.lr * frac
        np_actor = SetActorNumpy(actor_arrays(net))
        tc = time.perf_counter()
        n_before = len(col.finished)
        batch = col.collect(cfg.rollout_steps, np_actor)
        t_collect += time.perf_counter() - tc
        tu = time.perf_counter()
        stats = _update(cfg, batch, critic_net, critic, loss, opt)
        t_update += time.perf_counter() - tu
        n = 0 if _cat_empty(batch) else len(batch["action"])
        samples += n
        eps = col.finished[n_before:]
        row: dict[str, Any] = {
            "iteration": it, "env_steps": col.env_steps, "samples": samples,
            "wall_s": round(time.perf_counter() - t0, 2),
            "train_return": _mean([e["return"] for e in eps]),
            "train_T_task_mean": _mean([e.get("T_task_mean", math.nan) for e in eps]),
            "episodes": len(eps), **stats, **refs}
        done = col.env_steps >= cfg.total_env_steps
        if cfg.eval_seeds and (it % cfg.eval_every == 0 or done or it == 1):
            ms = evaluate_actor(SetActorNumpy(actor_arrays(net)), preset=cfg.preset,
                                overrides=cfg.overrides, seeds=val_seeds, tau=cfg.tau,
                                idle_period=cfg.idle_period)
            last_val = {"val_T_task_mean": _mean([m["T_task_mean"] for m in ms]),
                        "val_F_ratio": _mean([m["F_ratio"] for m in ms]),
                        "val_T_mission": _mean([m["T_mission"] for m in ms]),
                        "val_undelivered": _mean([float(m["apples_on_board"] > 0)
                                                  for m in ms])}
            row.update(last_val)
            # an actor that leaves tasks undone, or apples on board when the episode
            # is cut at max_time, is selected only if no validation did better on that
            key = (last_val["val_F_ratio"] < 100.0 - 1e-9, last_val["val_undelivered"],
                   last_val["val_T_task_mean"])
            if best is None or key < best[0] or cfg.select == "last":
                best = (key, it, col.env_steps, actor_arrays(net), _critic_arrays(critic_net),
                        dict(last_val))
        curve.append(row)
        wall = time.perf_counter() - t0
        log(f"[{cfg.algo}] it {it} env steps {col.env_steps:,} samples {samples:,} "
            f"{col.env_steps / wall:,.0f} steps/s return {row['train_return']:.2f} "
            + (f"val T_task {row['val_T_task_mean']:.1f} s F {row['val_F_ratio']:.2f}"
               if "val_T_task_mean" in row else ""))
    wall = time.perf_counter() - t0
    venv.close()
    if best is None or cfg.select == "last" and best[1] != it:
        best = (None, it, col.env_steps, actor_arrays(net), _critic_arrays(critic_net),
                dict(last_val))
    _, sel_it, sel_steps, actor_w, critic_w, sel_val = best
    training = {"algo": cfg.algo, "env_steps": col.env_steps, "samples": samples,
                "iterations": it, "wall_s": round(wall, 1),
                "selected_iteration": sel_it, "selected_env_steps": sel_steps,
                "collect_s": round(t_collect, 1), "update_s": round(t_update, 1),
                "env_steps_per_s": round(col.env_steps / wall, 1),
                "episodes": len(col.finished), "seed": cfg.seed}
    path = save_set_checkpoint(out + ".npz", cfg, actor_w, critic_w, layout, col.state_dim,
                               training, sel_val)
    csv_path, png_path = write_curve(out, curve, cfg.algo)
    return {"checkpoint": path, "curve_csv": csv_path, "curve_png": png_path,
            **training, **sel_val, "last_validation": last_val}


def _critic_arrays(critic_net: Any) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().astype(np.float32)
            for k, v in critic_net.state_dict().items()}


def reference_rows(cfg: MappoConfig, seeds: list[int]) -> dict[str, float]:
    """μ(T_task) of each ``cfg.references`` policy on the validation seeds, for the
    curve's reference lines (``ref_<name>_T_task_mean``)."""
    from alliance_marl.policies.registry import check_policy_name
    from alliance_marl.policies.rollout import run_episode

    out = {}
    for name in cfg.references:
        check_policy_name(name)
        ms = [run_episode(name, "orchard_v0", cfg.preset, seed=s, overrides=cfg.overrides)
              for s in seeds]
        out[f"ref_{name}_T_task_mean"] = _mean([m["T_task_mean"] for m in ms])
    return out


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if x == x]
    return float(np.mean(xs)) if xs else math.nan


def _update(cfg: MappoConfig, batch: Mapping[str, np.ndarray], critic_net: Any, critic: Any,
            loss: Any, opt: Any) -> dict[str, float]:
    import torch

    if _cat_empty(batch):
        return {}
    td = _to_td(batch)
    nxt = _to_td(batch, prefix="next_")
    if cfg.algo == "mappo":
        critic_net.update_stats(td["state"])
    with torch.no_grad():
        v = critic(td.select(*critic.in_keys))["state_value"].squeeze(-1).numpy()
        nv = critic(nxt.select(*critic.in_keys))["state_value"].squeeze(-1).numpy()
    adv, tgt = gae_batch(batch, v, nv, cfg.lmbda)
    td["advantage"] = torch.from_numpy(adv).unsqueeze(-1)
    td["value_target"] = torch.from_numpy(tgt).unsqueeze(-1)
    n = td.batch_size[0]
    mb = min(cfg.minibatch, n)
    sums = {"loss_objective": 0.0, "loss_critic": 0.0, "entropy": 0.0}
    steps = 0
    g = torch.Generator().manual_seed(int(cfg.seed) * 7919 + n)
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=g)
        for s in range(0, n - mb + 1, mb):
            sub = td[perm[s:s + mb]]
            ld = loss(sub)
            total = ld["loss_objective"] + ld["loss_critic"] + ld["loss_entropy"]
            opt.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.max_grad_norm)
            opt.step()
            sums["loss_objective"] += float(ld["loss_objective"].detach())
            sums["loss_critic"] += float(ld["loss_critic"].detach())
            sums["entropy"] += float(ld["entropy"].detach())
            steps += 1
    return {k: v / max(steps, 1) for k, v in sums.items()}


# ---------------------------------------------------------------------- artefacts
def save_set_checkpoint(path: str, cfg: MappoConfig, actor: Mapping[str, np.ndarray],
                        critic: Mapping[str, np.ndarray], layout: Mapping[str, Any],
                        state_dim: int, training: Mapping[str, Any],
                        evaluation: Mapping[str, Any]) -> str:
    """Write the actor (``actor/<name>``) and critic (``critic/<name>``) weights with
    the metadata the registry policies check (:mod:`alliance_marl.train.checkpoint`)."""
    from alliance_marl.train.checkpoint import save_arrays

    arrays = {**{"actor/" + k: v for k, v in actor.items()},
              **{"critic/" + k: v for k, v in critic.items()}}
    net_arch = {"hidden": cfg.hidden, "critic_hidden": cfg.critic_hidden,
                "n_self": N_SELF_F, "n_task": N_TASK_F, "n_base": N_BASE_F,
                "state_dim": int(state_dim), "n_robots": int(layout["n_robots"])}
    config = {"env_id": "orchard_v0", "preset": cfg.preset, "overrides": dict(cfg.overrides),
              "mappo": cfg.to_dict(), "n_slots": int(layout["n_slots"]),
              "n_bases": int(layout["n_bases"])}
    return save_arrays(path, arrays, kind=cfg.algo, algo="set_ppo", activation="tanh",
                       net_arch=net_arch, config=config, training=training,
                       evaluation=evaluation, n_targets=int(layout["n_targets"]))


def write_curve(out: str, rows: list[Mapping[str, Any]], algo: str) -> tuple[str, str | None]:
    """``<out>-curve.csv`` (every row) and, with matplotlib, ``<out>-curve.png``."""
    import csv

    csv_path = out + "-curve.csv"
    os.makedirs(os.path.dirname(os.path.abspath(csv_path)), exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return csv_path, None
    steps = [r["env_steps"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    vs = [(r["env_steps"], r["val_T_task_mean"]) for r in rows
          if "val_T_task_mean" in r and math.isfinite(r["val_T_task_mean"])]
    if vs:
        ax[0].plot([v[0] for v in vs], [v[1] for v in vs], marker="o", label=algo)
        later = [v[1] for v in vs[1:]] or [vs[0][1]]
        refs = {k[4:-12]: v for k, v in rows[0].items()
                if k.startswith("ref_") and k.endswith("_T_task_mean") and math.isfinite(v)}
        for (name, v), style in zip(refs.items(), ("--", ":", "-."), strict=False):
            ax[0].axhline(v, color="gray", linestyle=style, label=f"{name} (same seeds)")
        lo = min(later + list(refs.values()))
        hi = max(later + list(refs.values()))
        ax[0].set_ylim(lo - 0.1 * (hi - lo) - 1, hi + 0.1 * (hi - lo) + 1)
        ax[0].legend(fontsize=8)
    ax[0].set_xlabel("env steps")
    ax[0].set_ylabel("validation μ(T_task) [s]")
    ax[1].plot(steps, [r["train_return"] for r in rows])
    ax[1].set_xlabel("env steps")
    ax[1].set_ylabel("training episode return")
    fig.suptitle(f"{algo} on the orchard")
    fig.tight_layout()
    png_path = out + "-curve.png"
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return csv_path, png_path
