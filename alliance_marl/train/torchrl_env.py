"""A TorchRL ``EnvBase`` on the batched orchard (or timed tasks): ``B`` worlds of a
:class:`~alliance_marl.envs.vector.MultiAgentVectorEnv` as one env with
``batch_size=(B,)``, laid out as TorchRL's multi-agent tooling expects it
(``MultiAgentMLP``, ``ProbabilisticActor`` with ``MaskedCategorical``, ``GAE``,
``ClipPPOLoss``, collectors), following the conventions of TorchRL's VMAS wrapper.

Build it with :func:`make_torchrl_env` (orchard) or wrap a vector env built with
``autoreset_mode="disabled"`` in :class:`OrchardTorchRLEnv`. Task mode only: a
velocity-mode vector env is a ``ValueError``.

Keys (``B`` envs, ``R`` robots, ``n`` targets; shapes include the batch)
    ===================================  ===========  =======  =============================
    key                                  shape        dtype    what
    ===================================  ===========  =======  =============================
    ``("agents", "observation")``        (B, R, D)    float32  robot ``i``'s own observation,
                                                               flattened (layout below)
    ``("agents", "action_mask")``        (B, R, n)    bool     targets robot ``i`` may choose
    ``("agents", "action")``             (B, R)       int64    a target (``Categorical`` spec
                                                               carrying the current mask);
                                                               (B, R, n) one-hot with
                                                               ``categorical_actions=False``
    ``("agents", "reward")``             (B, R, 1)    float32  the env's per-robot reward
                                                               (team-shared: repeated)
    ``("agents", "done")``               (B, R, 1)    bool     the episode's end, per robot
                                                               (the whole team ends at
                                                               once); also ``"terminated"``
                                                               and ``"truncated"``
    ``("agents", "info", X)``            (B, R, 1)    bool     ``X = "invalid_action"``: the
                                                               last action was outside the
                                                               robot's mask (the env
                                                               treated it as idle)
    ``"done"``                           (B, 1)       bool     the same, per env; also
                                                               ``"terminated"`` and
                                                               ``"truncated"``
    ``"state"``                          (B, S)       float32  each world's global state,
                                                               ``env.state()`` (centralised
                                                               critics); ``with_state=False``
                                                               leaves it out
    ``("metrics", name)``                (B, 1)       float32  at the step that ends env
                                                               ``b``: its episode's
                                                               ``metrics()[name]``; 0 at
                                                               every other step
    ===================================  ===========  =======  =============================

    The actor side (``"agents"``) holds only what each robot observes itself; the
    global ``"state"`` and the episode ``"metrics"`` sit at the root, where a
    ``MultiAgentMLP`` reading ``("agents", "observation")`` never sees them.

Observation layout
    One flat float32 vector per robot, because ``MultiAgentMLP`` (and TorchRL's MAPPO /
    IPPO examples) consume exactly one ``(..., R, D)`` tensor per agent group; a nested
    tensordict of fields would need a ``CatTensors`` transform before every network.
    The blocks, in this order, are the vector env's per-robot fields flattened
    row-major: ``self`` (16), ``proximity`` (rays), ``tasks`` (slots × 8), ``bases``
    (bases × 3), ``inbox`` (inbox size × 7), then ``time`` (1, the same for every
    robot); the timed-task env has no ``proximity`` or ``bases``. ``action_mask`` is not
    repeated inside it. ``env.observation_layout`` maps each field to its ``(slice,
    shape)``, and :meth:`OrchardTorchRLEnv.unflatten_observation` turns a tensordict
    back into the vector env's ``(B, R, ...)`` arrays exactly (float32 throughout), which
    is how :class:`TeamPolicyActor` runs the package's team policies (ALLIANCE) through
    TorchRL. The values are the env's raw units (metres, seconds, counts); add
    ``ObservationNorm`` or similar before learning.

Resets
    TorchRL's partial-reset convention: the vector env runs with
    ``autoreset_mode="disabled"``; ``_reset`` reads ``"_reset"`` (``(B, 1)``, or
    ``("agents", "_reset")`` reduced over robots) and resets only those envs with
    ``venv.reset(options={"reset_mask": mask})``; the rows of the other envs are left
    as they were. ``rollout(..., break_when_any_done=False)`` and the collectors do
    this on their own; stepping an env that ended without resetting it raises. Each
    reset draws its episode from that env's own generator, so env ``b`` plays the same
    sequence of episodes as the single env (and as the vector env in any autoreset
    mode). The mask of ``("agents", "action")``'s spec is updated at every reset and
    step, so ``env.rand_action`` (and ``rollout`` without a policy) samples inside the
    masks; a learned policy should read ``("agents", "action_mask")`` instead (copies
    of the spec do not follow: a ``TransformedEnv``'s cached ``full_action_spec`` keeps
    an old mask, although its ``rand_action`` uses the current one, and under
    ``ParallelEnv`` or a multi-process collector the parent's spec never sees the
    workers' masks, so ``rand_action`` there ignores them; :func:`masked_random_policy`
    reads the key and stays inside). An action outside
    the mask is not prevented: the env treats it as idle and reports it in
    ``("agents", "info", "invalid_action")``.

Seeds
    ``env.set_seed(s)`` (or ``seed=s`` at construction) makes the next reset seed env
    ``b`` with ``s + b`` (only the envs that reset, if that reset is partial); later
    resets continue each env's own stream, so a run is deterministic given ``s`` and
    the policy's own randomness (``torch.manual_seed`` for ``rand_action``). Without a
    seed the first reset draws fresh entropy.

Example: MAPPO's pieces with TorchRL's single-process collector (``Collector`` in
TorchRL 0.15, which replaced ``SyncDataCollector``; older versions: ``from
torchrl.collectors import SyncDataCollector as Collector``), a decentralised actor on
each robot's observation and a centralised critic on the global state::

    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.modules import MLP, MaskedCategorical, MultiAgentMLP, ProbabilisticActor
    from torchrl.objectives import ClipPPOLoss
    from alliance_marl.train.torchrl_env import make_torchrl_env

    env = make_torchrl_env(64, preset="small", seed=0)
    R, D, S = env.n_agents, env.obs_dim, env.state_dim
    net = MultiAgentMLP(n_agent_inputs=D, n_agent_outputs=env.n_targets, n_agents=R,
                        centralised=False, share_params=True)
    actor = ProbabilisticActor(
        TensorDictModule(net, [("agents", "observation")], [("agents", "logits")]),
        in_keys={"logits": ("agents", "logits"), "mask": ("agents", "action_mask")},
        out_keys=[("agents", "action")], distribution_class=MaskedCategorical,
        return_log_prob=True)
    critic = TensorDictSequential(   # one value per env, repeated for every robot
        TensorDictModule(MLP(in_features=S, out_features=1), ["state"], ["state_value"]),
        TensorDictModule(lambda v: v.unsqueeze(-2).expand(*v.shape[:-1], R, 1),
                         ["state_value"], [("agents", "state_value")]))
    loss = ClipPPOLoss(actor, critic)
    loss.set_keys(reward=("agents", "reward"), action=("agents", "action"),
                  sample_log_prob=("agents", "action_log_prob"),
                  value=("agents", "state_value"), done=("agents", "done"),
                  terminated=("agents", "terminated"))
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)
    collector = Collector(env, actor, frames_per_batch=64 * 100,
                                  total_frames=64 * 100 * 10)
    for batch in collector:   # (B, 100): ("next", "agents", "reward"), ...
        loss.value_estimator(batch, params=loss.critic_network_params,
                             target_params=loss.target_critic_network_params)
        sum(v for k, v in loss(batch).items() if k.startswith("loss_")).backward()
        ...                   # optimiser step, collector.update_policy_weights_()

(``tests/train/test_torchrl_env.py`` runs this on a few frames.) The collector counts
``B`` frames per step call, one per env.

Speed: ``python -m alliance_marl.train.torchrl_env --bench`` prints env-steps/s of
``rollout`` beside the raw vector env in the same run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from alliance_marl.envs.vector import MultiAgentVectorEnv

__all__ = ["DEFAULT_METRICS", "OrchardTorchRLEnv", "TeamPolicyActor", "bench",
           "make_torchrl_env", "masked_random_policy"]

GROUP = "agents"
_CPU = torch.device("cpu")
DEFAULT_METRICS = ("F_ratio", "T_mission", "T_task_mean", "tasks_completed",
                   "tasks_published", "invalid_actions", "sim_time")
"""The episode metrics copied into ``("metrics", name)`` by default (both envs have
them)."""


class OrchardTorchRLEnv(EnvBase):
    """TorchRL env over a task-mode :class:`MultiAgentVectorEnv` built with
    ``autoreset_mode="disabled"``; see the module docstring for the keys and the
    reset and seed conventions.

    Args:
        venv: the vector env (its ``B`` envs become ``batch_size=(B,)``).
        device: where the tensors go (the worlds run on the CPU).
        categorical_actions: integer actions ``(B, R)`` (default) or one-hot
            ``(B, R, n)``.
        with_state: add the root ``"state"`` (each world's ``state()``).
        episode_metrics: the names of ``metrics()`` copied to ``("metrics", name)``
            at episode ends (``()`` for none).
        seed: seed of the first reset (as :meth:`set_seed`).
    """

    def __init__(self, venv: MultiAgentVectorEnv, *, device: Any = "cpu",
                 categorical_actions: bool = True, with_state: bool = True,
                 episode_metrics: Sequence[str] = DEFAULT_METRICS,
                 seed: int | None = None) -> None:
        if not isinstance(venv, MultiAgentVectorEnv):
            raise TypeError(f"venv is a {type(venv).__name__}: expected a "
                            "MultiAgentVectorEnv (orchard_v0.vector_env / "
                            "timed_tasks_v0.vector_env)")
        if venv.velocity:
            raise ValueError("action_mode='velocity' is not supported by "
                             "OrchardTorchRLEnv yet: build the vector env with "
                             "action_mode='task'")
        if venv.autoreset_mode != AutoresetMode.DISABLED:
            raise ValueError(f"the vector env's autoreset_mode is "
                             f"{venv.autoreset_mode.value!r}: OrchardTorchRLEnv needs "
                             "autoreset_mode='disabled' (TorchRL resets ended envs "
                             "itself through '_reset')")
        self.venv = venv
        self.num_envs = venv.num_envs
        self.n_agents = venv.n_agents
        self.n_targets = venv.n_targets
        self.agent_names = list(venv.possible_agents)
        self.categorical_actions = bool(categorical_actions)
        self.with_state = bool(with_state)
        self.episode_metrics = tuple(episode_metrics)
        self._metrics_checked = False
        self._fields, self.observation_layout, self.obs_dim = self._layout(venv)
        self.state_dim = 0
        if self.with_state:
            dims = [int(np.prod(e.state_space.shape)) for e in venv.envs]
            if len(set(dims)) != 1:
                b = next(i for i, d in enumerate(dims) if d != dims[0])
                raise ValueError(f"env {b}: state() has {dims[b]} entries, env 0's has "
                                 f"{dims[0]}; per-env configs must keep the state size "
                                 "(e.g. the orchard's task capacity), or pass "
                                 "with_state=False")
            self.state_dim = dims[0]
        super().__init__(device=device, batch_size=torch.Size([self.num_envs]))
        self._next_seed: int | None = None
        self._started = False
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # ------------------------------------------------------------------ layout
    @staticmethod
    def _layout(venv: MultiAgentVectorEnv):
        sp = venv.single_observation_space.spaces
        fields = [k for k in venv.obs_keys if k not in ("action_mask", "time")]
        layout: dict[str, tuple[slice, tuple[int, ...]]] = {}
        start = 0
        for k in fields:
            if sp[k].dtype != np.float32:
                raise ValueError(f"observation field {k!r} has dtype {sp[k].dtype}: "
                                 "expected float32")
            shape = tuple(sp[k].shape[1:])
            size = int(np.prod(shape))
            layout[k] = (slice(start, start + size), shape)
            start += size
        layout["time"] = (slice(start, start + 1), (1,))
        return fields, layout, start + 1

    def _flat_obs(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        B, R = self.num_envs, self.n_agents
        parts = [obs[k].reshape(B, R, -1) for k in self._fields]
        parts.append(np.broadcast_to(obs["time"].reshape(B, 1, 1), (B, R, 1)))
        return np.concatenate(parts, axis=-1).astype(np.float32, copy=False)

    def unflatten_observation(self, td: TensorDictBase) -> dict[str, np.ndarray]:
        """The vector env's observation arrays (``(B, R, ...)``, ``time`` ``(B, 1)``,
        ``action_mask`` int8) from a tensordict of this env (its root, or ``"next"``)."""
        flat = td.get((GROUP, "observation")).detach().cpu().numpy()
        B, R = flat.shape[:2]
        out = {}
        for k in self._fields:
            sl, shape = self.observation_layout[k]
            out[k] = flat[:, :, sl].reshape(B, R, *shape)
        out["time"] = flat[:, 0, self.observation_layout["time"][0]].copy()
        out["action_mask"] = td.get((GROUP, "action_mask")).cpu().numpy().astype(np.int8)
        return out

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        B, R, n, dev = self.num_envs, self.n_agents, self.n_targets, self.device
        bool1 = {"n": 2, "dtype": torch.bool, "device": dev}
        if self.categorical_actions:
            action = Categorical(n, shape=(B, R), dtype=torch.int64, device=dev)
        else:
            action = OneHot(n, shape=(B, R, n), dtype=torch.int64, device=dev)
        self.full_action_spec = Composite(
            {GROUP: Composite({"action": action}, shape=(B, R), device=dev)},
            shape=(B,), device=dev)
        agents_obs = Composite(
            {"observation": Unbounded((B, R, self.obs_dim), dtype=torch.float32,
                                      device=dev),
             "action_mask": Categorical(shape=(B, R, n), **bool1),
             "info": Composite({"invalid_action": Categorical(shape=(B, R, 1), **bool1)},
                               shape=(B, R), device=dev)},
            shape=(B, R), device=dev)
        obs = {GROUP: agents_obs}
        if self.with_state:
            obs["state"] = Unbounded((B, self.state_dim), dtype=torch.float32, device=dev)
        if self.episode_metrics:
            obs["metrics"] = Composite(
                {k: Unbounded((B, 1), dtype=torch.float32, device=dev)
                 for k in self.episode_metrics}, shape=(B,), device=dev)
        self.full_observation_spec = Composite(obs, shape=(B,), device=dev)
        self.full_reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded((B, R, 1), dtype=torch.float32,
                                                   device=dev)},
                              shape=(B, R), device=dev)},
            shape=(B,), device=dev)
        done_keys = ("done", "terminated", "truncated")
        self.full_done_spec = Composite(
            {**{k: Categorical(shape=(B, 1), **bool1) for k in done_keys},
             GROUP: Composite({k: Categorical(shape=(B, R, 1), **bool1)
                               for k in done_keys}, shape=(B, R), device=dev)},
            shape=(B,), device=dev)

    def _update_action_mask(self, mask: torch.Tensor) -> None:
        spec = self.input_spec["full_action_spec", GROUP, "action"]
        spec.update_mask(mask.to(self.device, copy=True))

    # ------------------------------------------------------------------ data
    def _states(self, rows: np.ndarray | None = None) -> np.ndarray:
        out = np.zeros((self.num_envs, self.state_dim), dtype=np.float32)
        for b in (range(self.num_envs) if rows is None else np.flatnonzero(rows)):
            out[b] = self.venv.envs[b].state()
        return out

    def _pack(self, obs: Mapping[str, np.ndarray], state: np.ndarray | None,
              reward: np.ndarray | None, term: np.ndarray, trunc: np.ndarray,
              invalid: np.ndarray, metrics: np.ndarray | None) -> TensorDict:
        """One tensordict of fresh tensors (nothing shares memory with the vector
        env's arrays, which a partial reset overwrites in place). Built on the CPU
        with ``TensorDict._new_unsafe``, as TorchRL's own Gym wrapper does (the
        shapes are ours), then moved to ``device``."""
        B, R, cpu = self.num_envs, self.n_agents, _CPU
        flags = np.stack([term | trunc, term, trunc]).astype(bool)  # (3, B)
        root = torch.from_numpy(flags).reshape(3, B, 1)
        per_agent = torch.from_numpy(np.repeat(flags[:, :, None], R, axis=2)).reshape(
            3, B, R, 1)
        mask = torch.from_numpy(obs["action_mask"].astype(bool))
        self._update_action_mask(mask)
        agents: dict[str, Any] = {
            "observation": torch.from_numpy(self._flat_obs(obs)),
            "action_mask": mask,
            "info": {"invalid_action": torch.from_numpy(
                np.array(invalid, dtype=bool).reshape(B, R, 1))},
            "done": per_agent[0], "terminated": per_agent[1], "truncated": per_agent[2],
        }
        if reward is not None:
            agents["reward"] = torch.from_numpy(
                np.asarray(reward, dtype=np.float32).reshape(B, R, 1))
        src: dict[str, Any] = {
            GROUP: TensorDict._new_unsafe(agents, batch_size=torch.Size([B, R]),
                                          device=cpu),
            "done": root[0], "terminated": root[1], "truncated": root[2],
        }
        if state is not None:
            src["state"] = torch.from_numpy(state)
        if self.episode_metrics:
            n = len(self.episode_metrics)
            m = torch.zeros(n, B, 1) if metrics is None else torch.from_numpy(
                metrics).reshape(n, B, 1)
            src["metrics"] = dict(zip(self.episode_metrics, m.unbind(0), strict=True))
        td = TensorDict._new_unsafe(src, batch_size=self.batch_size, device=cpu)
        return td if self.device == cpu else td.to(self.device)

    # ------------------------------------------------------------------ EnvBase
    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = None if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.num_envs
        mask = None
        if tensordict is not None:
            r = tensordict.get("_reset", None)
            if r is None:
                r = tensordict.get((GROUP, "_reset"), None)
                if r is not None:
                    r = r.reshape(B, -1).any(-1)
            if r is not None:
                mask = r.reshape(B).cpu().numpy().astype(bool)
        seed, self._next_seed = self._next_seed, None
        if mask is None or mask.all() or not self._started:
            obs, _ = self.venv.reset(seed=seed)
            rows = None
            self._started = True
        else:
            obs, _ = self.venv.reset(seed=seed, options={"reset_mask": mask})
            rows = mask
        if not self._metrics_checked and self.episode_metrics:
            known = self.venv.envs[0].metrics()
            missing = [k for k in self.episode_metrics if k not in known]
            if missing:
                raise ValueError(f"episode_metrics {missing} are not among the env's "
                                 f"metrics: {sorted(known)}")
            self._metrics_checked = True
        false = np.zeros(B, dtype=bool)
        state = self._states(rows) if self.with_state else None
        return self._pack(obs, state, None, false, false,
                          np.zeros((B, self.n_agents), dtype=bool), None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        ended = np.flatnonzero(self.venv.awaiting_reset)
        if ended.size:
            raise RuntimeError(
                f"env {int(ended[0])} of the batch ended and was not reset: reset it "
                "with env.reset(td) where td['_reset'] is True for it (rollout(..., "
                "break_when_any_done=False) and the collectors do this)")
        action = tensordict.get((GROUP, "action"))
        if not self.categorical_actions:
            action = action.argmax(-1)
        obs, rew, term, trunc, infos = self.venv.step(action.cpu().numpy())
        metrics = None
        if self.episode_metrics and "_metrics" in infos:
            ended = np.asarray(infos["_metrics"], dtype=bool)
            metrics = np.zeros((len(self.episode_metrics), self.num_envs), dtype=np.float32)
            for j, k in enumerate(self.episode_metrics):
                metrics[j, ended] = np.asarray(infos["metrics"][k], dtype=np.float64)[ended]
        state = self._states() if self.with_state else None
        return self._pack(obs, state, rew, term, trunc, infos["invalid_action"], metrics)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.venv.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(num_envs={self.num_envs}, n_agents={self.n_agents}, "
                f"n_targets={self.n_targets}, obs_dim={self.obs_dim}, "
                f"state_dim={self.state_dim}, device={self.device})")


def make_torchrl_env(num_envs: int, preset: str = "default", device: Any = "cpu", *,
                     per_env: Sequence[Mapping[str, Any]] | None = None,
                     categorical_actions: bool = True, with_state: bool = True,
                     episode_metrics: Sequence[str] = DEFAULT_METRICS,
                     seed: int | None = None, **overrides: Any) -> OrchardTorchRLEnv:
    """``num_envs`` orchards of ``preset`` (with the config ``overrides`` for all of
    them and ``per_env[b]`` on top for env ``b``) as an :class:`OrchardTorchRLEnv`."""
    from alliance_marl.envs import orchard_v0

    venv = orchard_v0.vector_env(num_envs, preset, per_env=per_env,
                                 autoreset_mode="disabled", **overrides)
    return OrchardTorchRLEnv(venv, device=device, categorical_actions=categorical_actions,
                             with_state=with_state, episode_metrics=episode_metrics,
                             seed=seed)


# ---------------------------------------------------------------------- policies
def masked_random_policy(td: TensorDictBase) -> TensorDictBase:
    """A TorchRL policy: each robot's target uniform among those its
    ``("agents", "action_mask")`` allows (``torch``'s global generator)."""
    mask = td.get((GROUP, "action_mask"))
    flat = mask.reshape(-1, mask.shape[-1]).float()
    act = torch.multinomial(flat, 1).reshape(mask.shape[:-1])
    td.set((GROUP, "action"), act)
    return td


class TeamPolicyActor:
    """A :class:`~alliance_marl.policies.batched.BatchedTeamPolicy` (ALLIANCE, greedy,
    ...) as a TorchRL policy on ``env``: the tensordict's observation goes back to the
    vector env's arrays (:meth:`OrchardTorchRLEnv.unflatten_observation`, exact), each
    robot's controller sees its own row, and the policy of every env that starts an
    episode (the vector env's ``episode_start``) is reset, as on the vector env."""

    def __init__(self, policy: Any, env: OrchardTorchRLEnv) -> None:
        self.policy, self.env = policy, env

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        venv = self.env.venv
        acts = self.policy.act(self.env.unflatten_observation(td), venv.episode_start,
                               venv.awaiting_reset)
        td.set((GROUP, "action"),
               torch.as_tensor(np.asarray(acts, dtype=np.int64), device=td.device))
        return td


# ---------------------------------------------------------------------- bench
def bench(num_envs: Sequence[int] = (16, 256), preset: str = "default", steps: int = 4096,
          seed: int = 0, repeat: int = 3) -> list[dict[str, float]]:
    """Env-steps/s of ``rollout`` (random masked policy, ``break_when_any_done=False``,
    so ended envs are reset through ``"_reset"``; with and without the root
    ``"state"``) beside the raw vector env stepped with ``sample_masked`` (next-step
    autoreset) in the same run, at each ``B``. ``steps`` env-steps per measurement (at
    least 20 step calls), resets before a measurement not timed; the three are
    measured in turn ``repeat`` times and the fastest of each is printed (the
    machine's noise only ever slows a run down). Prints a table, returns its rows."""
    from alliance_marl.envs import orchard_v0

    print(f"orchard_v0 preset={preset}, random masked actions, {steps} env-steps per "
          f"measurement (>= 20 step calls), best of {repeat}, torch threads="
          f"{torch.get_num_threads()}")
    print(f"{'B':>5} {'TorchRL rollout':>16} {'ratio':>6} {'without state':>14} "
          f"{'ratio':>6} {'vector env':>11}   (env-steps/s)")
    rows = []
    for b in num_envs:
        calls = max(20, steps // b)
        venv = orchard_v0.vector_env(b, preset)
        rng = np.random.default_rng(seed)
        envs = {st: make_torchrl_env(b, preset, with_state=st, seed=seed)
                for st in (True, False)}
        torch.manual_seed(seed)
        for env in envs.values():  # warm-up
            env.rollout(5, masked_random_policy, break_when_any_done=False)
        best = {"vector": 0.0, True: 0.0, False: 0.0}
        for _ in range(repeat):
            obs, _ = venv.reset(seed=seed)
            t0 = time.perf_counter()
            for _ in range(calls):
                obs, *_ = venv.step(venv.sample_masked(obs, rng))
            best["vector"] = max(best["vector"], calls * b / (time.perf_counter() - t0))
            for st, env in envs.items():
                env.set_seed(seed)
                td = env.reset()
                t0 = time.perf_counter()
                env.rollout(calls, masked_random_policy, break_when_any_done=False,
                            auto_reset=False, tensordict=td)
                best[st] = max(best[st], calls * b / (time.perf_counter() - t0))
        venv.close()
        for env in envs.values():
            env.close()
        raw, trl, trl_ns = best["vector"], best[True], best[False]
        rows.append({"B": b, "torchrl": trl, "torchrl_no_state": trl_ns, "vector": raw})
        print(f"{b:>5} {trl:>16,.0f} {trl / raw:>6.2f} {trl_ns:>14,.0f} "
              f"{trl_ns / raw:>6.2f} {raw:>11,.0f}")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m alliance_marl.train.torchrl_env",
                                description=__doc__.split("\n")[0])
    p.add_argument("--bench", action="store_true",
                   help="env-steps/s of rollout beside the raw vector env")
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 256])
    p.add_argument("--preset", default="default")
    p.add_argument("--steps", type=int, default=4096)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not args.bench:
        p.print_help()
        return 0
    bench(args.num_envs, args.preset, args.steps, args.seed, args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
