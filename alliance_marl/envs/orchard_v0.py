"""Orchard: robots collect apple baskets from pickers and deliver them to bases.

PettingZoo ``ParallelEnv`` over the core in :mod:`alliance_marl.envs.core` (numpy
state, numba kernels); :func:`vector_env` steps ``B`` of them per call.

Usage::

    from alliance_marl.envs import orchard_v0
    env = orchard_v0.parallel_env(preset="default", n_robots=5, loss_prob=0.3)
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample(obs[a]["action_mask"]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
    print(env.unwrapped.metrics())

Arguments
    ``preset`` one of ``small``, ``default``, ``large``, ``thesis``
    (:mod:`alliance_marl.envs.presets`); ``config`` an :class:`OrchardConfig` instead;
    any config field by name as an override (``n_robots``, ``n_pickers``,
    ``action_mode``, ``max_time``, ``render_mode``, ``loss_prob``, ``latency``,
    ``comm_range``, ``faults``, ...). Unknown names raise ``ConfigError``.

Agents
    ``robot_0 .. robot_{n-1}``. Every robot stays in ``agents`` for the whole episode,
    including robots that have failed or have not joined yet (the Flatland pattern,
    so SB3/TorchRL/RLlib see a fixed agent set). Such a robot's ``self[S_STATUS]``
    says so, its ``action_mask`` allows only idle, and its actions are ignored.

Observation (``Dict``, local only; layout in :mod:`alliance_marl.envs.obs_layout`)
    ``self`` own GPS pose, speeds, load, capacity, threshold, phase, status, busy time,
    current target, odometry, speed limit, end-of-work flag; ``proximity`` forward
    rays; ``tasks`` known-task slots with stable task ids, relative position, amount
    and age; ``bases`` relative base positions; ``inbox`` messages received this step
    (seq, timestamp, sender, task id, task type, kind); ``time``; ``action_mask``.

Action
    ``task`` mode: ``Discrete(1 + n_task_slots + n_bases)``: 0 idle, ``1 + k`` claim the
    task in slot ``k`` (of the previous observation), ``1 + n_task_slots + b`` return
    to base ``b``. A built-in Bug0 navigator drives. ``velocity`` mode:
    ``{"target": Discrete(...), "twist": Box(-1, 1, (2,))}``: the target declares the
    claim; the twist ``(v/v_max, ω/w_max)`` drives. An action outside the space, or
    for an unknown agent, raises ``ValueError``/``KeyError``. The current target is
    broadcast as ACTIVATED at the robot's rate ρ_i.

Invalid actions
    A target masked out by the ``action_mask`` of the observation it answers is
    treated as idle. That step, ``infos[agent]["invalid_action"]`` is ``True`` (the key
    is absent for valid actions). The config field ``invalid_action`` says what else
    happens: ``"ignore"`` (default) nothing; ``"warn"`` one ``InvalidActionWarning``
    per episode; ``"raise"`` an ``InvalidActionError`` (a ``ValueError``) naming the
    agent, its action and the allowed ones, raised before the world moves.
    ``metrics()["invalid_actions"]`` counts the masked choices of robots that were
    free to act (a busy, failed or absent robot's action is ignored in any case).

Reward
    Team-shared by default: ``reward.task_completed`` per completed task,
    ``reward.apples_delivered`` per apple unloaded, ``reward.picker_wait`` per
    basket-second waiting, ``reward.collision`` per collision. ``info[agent]
    ["reward_terms"]`` holds the named raw terms of the step.

Episode end
    Terminated when every basket has been published and collected and every apple on
    a working robot is delivered (or when every robot has failed); truncated at
    ``max_time``. Terminations and truncations are separate.

Metrics
    ``env.unwrapped.metrics()``: see :mod:`alliance_marl.envs.core.metrics`.

Speed
    The motion step, the rays, the navigator, steps 3 to 6 of the world step and the
    observation arrays are numba kernels (:mod:`alliance_marl.envs.core.kernels`);
    ``kernels="python"`` runs the same functions uncompiled, for debugging, with
    bit-identical trajectories. An episode in the batched core's scope (kinematic
    physics, task mode, no scripted schedule; faults, Bernoulli and Gilbert-Elliott
    loss, range, jitter and sensor noise included) runs the vector env's compiled step
    with a batch of one (:attr:`OrchardEnv.fast_path`,
    :mod:`alliance_marl.envs.core.batched`), with the same trajectories; its steps with
    a rare event (a fault or team change, a basket becomes full, a load or unload ends)
    run the Python step. In its compiled steps the world's
    ``per_robot_events`` are not updated (the rewards and ``step_events`` are).

Version history
    v0: initial release.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs.config import OrchardConfig, resolve_config
from alliance_marl.envs.core import kernels
from alliance_marl.envs.core.batched import WI_HITS, FastPath, out_of_scope
from alliance_marl.envs.core.world import OrchardWorld
from alliance_marl.envs.presets import orchard_preset
from alliance_marl.envs.spaces import (
    MaskFeedback,
    TargetTwistSpace,
    check_discrete_action,
    check_twist_action,
    observation_space,
    step_dicts,
    time_array,
)

__all__ = ["OrchardEnv", "parallel_env", "vector_env", "env", "raw_env"]

def make_config(preset: str = "default", config: OrchardConfig | None = None,
                **overrides: Any) -> OrchardConfig:
    """A preset (or ``config``) with ``overrides`` applied by field name."""
    return resolve_config(OrchardConfig, orchard_preset, preset, config, **overrides)


class OrchardEnv(ParallelEnv):
    """The orchard ``ParallelEnv``. Build it with :func:`parallel_env`."""

    metadata = {"name": "orchard_v0", "render_modes": ["human", "rgb_array"],
                "render_fps": 10, "is_parallelizable": True}
    ARRAY_KEYS = ("self", "proximity", "tasks", "bases", "inbox", "action_mask", "time")
    """The observation fields in :meth:`_observe_arrays` order."""

    def __init__(self, config: OrchardConfig) -> None:
        self.config = config
        self.render_mode = config.render_mode
        self.world = OrchardWorld(config)
        n, cfg = config.n_robots, config
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.n_slots = cfg.n_task_slots
        self.n_targets = 1 + cfg.n_task_slots + cfg.n_bases
        obs_space = observation_space(L.N_SELF, cfg.n_rays, cfg.n_task_slots, cfg.n_bases,
                                      cfg.radio.inbox_size, self.n_targets, cfg.max_time)
        if cfg.action_mode == "task":
            act_space: spaces.Space = spaces.Discrete(self.n_targets)
        else:
            act_space = TargetTwistSpace(self.n_targets)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self._obs_space, self._act_space = obs_space, act_space
        w = cfg.reward
        self._w = np.array([w.task_completed, w.apples_delivered, w.picker_wait, w.collision])
        self._wl = self._w.tolist()
        self._renderer = None
        self._rng: np.random.Generator | None = None
        tmpl = np.zeros((n, L.N_SELF), dtype=np.float32)
        tmpl[:, L.S_CAPACITY] = self.world.capacity
        tmpl[:, L.S_THRESHOLD] = self.world.threshold
        self._self_template = tmpl
        self._k_observe = kernels.kernel("observe", kernels.use_compiled(cfg))
        self._feedback = MaskFeedback(cfg.invalid_action)
        self._solo: FastPath | None = None  # this episode's batch of one (fast_path)
        self._solo_fp: FastPath | None = None
        views, a = [], 0
        for shape in ((1, n, L.N_SELF), (1, n, cfg.n_rays), (1, n, self.n_slots, L.N_TASK),
                      (1, n, cfg.n_bases, L.N_BASE),
                      (1, n, cfg.radio.inbox_size, L.N_INBOX)):
            b = a + int(np.prod(shape))
            views.append((a, b, shape))
            a = b
        self._solo_views, self._solo_size = tuple(views), a
        self._solo_mask = (1, n, self.n_targets)
        self._solo_time = np.empty((1, 1), dtype=np.float32)
        self._solo_trunc = np.zeros(1, dtype=bool)
        self._solo_invalid = np.zeros((1, n), dtype=bool)

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    # ------------------------------------------------------------------ reset
    allow_fast = True
    """Whether an episode whose config is in the batched core's scope runs the compiled
    step (:attr:`fast_path`). Set it to False on an instance, before ``reset``, to run
    the Python step; the tests do, to check the two against each other."""

    @property
    def fast_path(self) -> bool:
        """Whether this episode's steps run the batched core's compiled step with a
        batch of one (:mod:`alliance_marl.envs.core.batched`; same trajectories)."""
        return self._solo is not None

    def reset(self, seed: int | None = None, options: dict | None = None):
        arrays = self._reset_arrays(seed)
        self._solo = None
        if self.allow_fast and out_of_scope(self) is None:
            if self._solo_fp is None:
                self._solo_fp = FastPath([self])
            self._solo = self._solo_fp
            self._solo.attach(0)  # the compiled steps write into the world's mask array
            arrays = (*arrays[:5], arrays[5].copy(), arrays[6])
        obs = self._pack(*arrays)
        infos = {a: {} for a in self.agents}
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _reset_arrays(self, seed: int | None) -> tuple:
        """Start an episode; returns the first observation arrays (see
        :meth:`_observe_arrays`). Shared by :meth:`reset` and the vector env."""
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        else:  # a fresh, reproducible stream per unseeded reset
            self._rng = np.random.default_rng(self._rng.integers(2**63))
        self.world.reset(self._rng)
        self._feedback.reset()
        self.agents = list(self.possible_agents)
        self._truncated = False
        return self._observe_arrays()

    # ------------------------------------------------------------------ step
    def step(self, actions: dict[str, Any]):
        if not self.agents:
            if getattr(self, "_rng", None) is None:
                raise RuntimeError("step() called before reset(); call reset() first")
            raise RuntimeError("step() called after the episode ended; call reset()")
        n = self.world.n
        a_idx = [0] * n
        twist = np.zeros((n, 2)) if self.config.action_mode == "velocity" else None
        index, space, nt = self._index, self._act_space, self.n_targets
        for agent, act in actions.items():
            i = index.get(agent)
            if i is None:
                raise KeyError(f"action for unknown agent {agent!r}; agents are "
                               f"{self.possible_agents}")
            if twist is None:
                a_idx[i] = check_discrete_action(agent, act, nt, space)
            else:
                a_idx[i], twist[i] = check_twist_action(agent, act, nt, space)
        if self._solo is not None:
            arrays, rew, done, trunc, info, bad = self._step_solo(a_idx)
        else:
            arrays, rew, done, trunc, info, bad = self._advance(a_idx, twist)
        obs = self._pack(*arrays)
        rewards, terminations, truncations, infos = step_dicts(
            self.agents, self.possible_agents, rew, self.config.reward.shared, done, trunc,
            info, bad)
        if done or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _step_solo(self, a_idx: list[int]):
        """:meth:`_advance` by the batched core's compiled step, the env a batch of one;
        a step with an event for Python (a basket becomes full, a load or unload ends)
        runs :meth:`_advance` on the same world."""
        fp, wd = self._solo, self.world
        # this step's observation arrays: views of one new float32 buffer, and the mask
        buf = np.empty(self._solo_size, dtype=np.float32)
        out = (*(buf[a:b].reshape(shape) for a, b, shape in self._solo_views),
               np.empty(self._solo_mask, dtype=np.int8), self._solo_time)
        rewards, trunc, invalid = np.empty((1, wd.n)), self._solo_trunc, self._solo_invalid
        invalid[:] = False
        if fp.step_one(np.array([a_idx], dtype=np.int64), out, rewards, trunc, invalid):
            return fp.python_step(0, a_idx)
        fp.to_python(0)
        t = wd.t
        terms = {"task_completed": 0.0, "apples_delivered": 0.0,
                 "picker_wait": (wd.tasks.n - wd.tasks.n_completed) * self.config.dt,
                 "collision": float(fp.wi.item(0, WI_HITS))}
        wd.step_events = terms
        if wd.fault_records:  # faults fire in Python steps only
            wd.fault_records = []
        # a compiled step completes nothing (completions are Python steps), so it
        # cannot end the episode: it was not over after the previous step
        flags = invalid[0].tolist()
        bad = [(i, a_idx[i]) for i, f in enumerate(flags) if f] if True in flags else []
        arrays = (out[0][0], out[1][0], out[2][0], out[3][0], out[4][0], out[5][0], t)
        return (arrays, rewards[0].tolist(), False, trunc.item(0), {"reward_terms": terms},
                bad)

    def _advance(self, a_idx: list[int], twist: np.ndarray | None):
        """One step from checked action indices ``a_idx`` (and ``twist`` ``(R, 2)`` in
        velocity mode): ``(observation arrays, rewards (R floats), terminated,
        truncated, info, invalid)``, with ``invalid`` the ``(robot, action)`` pairs
        outside the mask. Shared by :meth:`step` and the vector env."""
        wd, n = self.world, self.world.n
        # target kind and id per robot; a masked-out choice (or an empty slot) is invalid
        mask, slots, ns = self._mask, self._slots, self.n_slots
        kind, tid, valid = [L.TARGET_NONE] * n, [-1] * n, [True] * n
        bad: list[tuple[int, int]] = []
        for i, a in enumerate(a_idx):
            ok = mask.item(i, a) != 0
            if a == 0:
                pass
            elif a <= ns:
                kind[i] = L.TARGET_TASK
                tid[i] = slots.item(i, a - 1)
                ok = ok and tid[i] >= 0
            else:
                kind[i], tid[i] = L.TARGET_BASE, a - 1 - ns
            if not ok:
                valid[i] = False
                bad.append((i, a))
        if bad:
            self._feedback.check([(self.possible_agents[i], a) for i, a in bad], mask,
                                 self._index, wd.t)
        terms = wd.step(kind, tid, twist, valid, self._pose, self._prox)
        arrays = self._observe_arrays()
        w0, w1, w2, w3 = self._wl  # the weighted sum written out, in term order
        team = float(terms["task_completed"] * w0 + terms["apples_delivered"] * w1
                     + terms["picker_wait"] * w2 + terms["collision"] * w3)
        if self.config.reward.shared:
            rewards = [team] * n
        else:
            pr = wd.per_robot_events
            shared_part = float(terms["picker_wait"] * w2) / n
            ind = pr[0] * self._w[0] + pr[1] * self._w[1] + pr[2] * self._w[3] + shared_part
            rewards = [float(x) for x in ind]
        done = bool(wd.finished)
        trunc = (not done) and wd.t >= self.config.max_time - 1e-9
        info = {"reward_terms": terms}
        if wd.fault_records:
            info = {**info, "faults": [r.as_dict() for r in wd.fault_records]}
        return arrays, rewards, done, bool(trunc), info, bad

    # ------------------------------------------------------------------ observe
    def _observe(self) -> dict[str, dict[str, np.ndarray]]:
        return self._pack(*self._observe_arrays())

    def _observe_arrays(self) -> tuple:
        """``(self, proximity, tasks, bases, inbox, action_mask, time)`` with a leading
        robot dimension (time a scalar) for the current state."""
        wd = self.world
        pose = wd.sensed_pose()
        prox = wd.backend.proximity(wd.present)
        self._pose, self._prox = pose, prox
        t = wd.t
        n_pub = wd.tasks.n
        s, tasks, bases, inbox, mask, self._slots, dropped = self._k_observe(
            pose, self._self_template, wd.v_ach, wd.w_ach, wd.load, wd.phase, wd.faults.status,
            wd.busy_left, wd.target_kind, wd.target_id, wd.odometry,
            wd.v_max0 * wd.faults.speed_factor, wd.work_over, wd.capacity, wd.threshold,
            wd.known, n_pub, wd.tasks.amount, wd.tasks.pickup, wd.first_heard, t,
            wd.layout.base_xy, self.n_slots, self.n_targets, wd.inbox_rcv, wd.inbox_msgs,
            self.config.radio.inbox_size)
        self._mask = mask
        wd.dropped_inbox += dropped
        return s, prox, tasks, bases, inbox, mask, t

    def _pack(self, s, prox, tasks, bases, inbox, mask,
              t: float) -> dict[str, dict[str, np.ndarray]]:
        """Per-agent observation dicts: row ``i`` of each batch array for agent ``i``."""
        tarr = time_array(t)
        prox32 = prox.astype(np.float32)
        return {a: {"self": s[i], "proximity": prox32[i], "tasks": tasks[i],
                    "bases": bases[i], "inbox": inbox[i], "time": tarr,
                    "action_mask": mask[i]}
                for i, a in enumerate(self.possible_agents)}

    # ------------------------------------------------------------------ extras
    def metrics(self) -> dict[str, float]:
        """Flat dict of the episode's metrics so far (see core.metrics)."""
        return self.world.metrics()

    def state(self) -> np.ndarray:
        """Global state for centralised critics: robots (x, y, θ, load, status, target
        kind, target id, busy time) then every task slot of the episode (state, x, y,
        amount, age) then the time; float32, fixed size."""
        wd = self.world
        p = wd.backend.pose
        rob = np.stack([p[:, 0], p[:, 1], p[:, 2], wd.load, wd.faults.status,
                        wd.target_kind, wd.target_id, wd.busy_left], axis=1)
        tk = wd.tasks
        age = np.where(np.isnan(tk.t_publish), 0.0, wd.t - tk.t_publish)
        tasks = np.stack([tk.state, tk.pickup[:, 0], tk.pickup[:, 1], tk.amount, age], axis=1)
        return np.concatenate([rob.ravel(), tasks.ravel(), [wd.t]]).astype(np.float32)

    def oracle_state(self) -> dict[str, np.ndarray | float]:
        """Structured global state for centralised / oracle baselines (never used by
        decentralised policies). Copies of the true world state:

        ``time`` [s]; ``robot_xy (R, 2)``, ``robot_heading (R,)``, ``robot_load``,
        ``robot_capacity``, ``robot_threshold``, ``robot_v_max`` (after slowdowns),
        ``robot_status`` (STATUS_*), ``robot_phase``, ``robot_target_kind``,
        ``robot_target_id``, ``robot_busy_left``; ``task_id (N,)``, ``task_state``
        (0 unpublished, 1 waiting, 2 loading, 3 done), ``task_xy (N, 2)`` pickup points,
        ``task_amount``, ``task_t_publish`` for the N published tasks; ``base_xy (B, 2)``;
        ``work_done`` (every basket published and collected)."""
        wd = self.world
        n = wd.tasks.n
        return {
            "time": wd.t,
            "robot_xy": wd.backend.pose[:, :2].copy(),
            "robot_heading": wd.backend.pose[:, 2].copy(),
            "robot_load": wd.load.copy(),
            "robot_capacity": wd.capacity.copy(),
            "robot_threshold": wd.threshold.copy(),
            "robot_v_max": wd.v_max0 * wd.faults.speed_factor,
            "robot_status": wd.faults.status.copy(),
            "robot_phase": wd.phase.copy(),
            "robot_target_kind": wd.target_kind.copy(),
            "robot_target_id": wd.target_id.copy(),
            "robot_busy_left": wd.busy_left.copy(),
            "task_id": np.arange(n),
            "task_state": wd.tasks.state[:n].copy(),
            "task_xy": wd.tasks.pickup[:n].copy(),
            "task_amount": wd.tasks.amount[:n].copy(),
            "task_t_publish": wd.tasks.t_publish[:n].copy(),
            "base_xy": wd.layout.base_xy.copy(),
            "work_done": bool(wd.work_done),
        }

    def task_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Publication and completion times of the published tasks ``(N,), (N,)`` [s]
        (NaN = not completed), in task-id order."""
        tk = self.world.tasks
        return tk.t_publish[: tk.n].copy(), tk.t_complete[: tk.n].copy()

    def slot_tasks(self, agent: str) -> np.ndarray:
        """Task id held in each of ``agent``'s task slots in its last observation
        (-1 = empty). The same ids appear in the observation's ``T_ID`` column."""
        return self._slots[self._index[agent]].copy()

    @property
    def state_space(self) -> spaces.Box:
        n = self.config.n_robots * 8 + self.world.tasks_capacity * 5 + 1
        return spaces.Box(-np.inf, np.inf, (n,), dtype=np.float32)

    def render(self):
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from alliance_marl.envs.render import Renderer

            self._renderer = Renderer(self.config, self.world.layout)
        view = self.config.render_view
        if view == "map":
            frame = self._renderer.draw(self.world)
        else:  # pybullet camera, same frame size as the map
            frame = self._renderer.compose(self.world.backend.render_rgb(
                self._renderer.w, self._renderer.h, view=view, robot=0), self.world)
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.world.backend.close()

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_renderer"] = None
        return d

    def __setstate__(self, state):
        self.__dict__.update(state)
        if self._solo_fp is not None:
            self._solo_fp.rebind()


def parallel_env(preset: str = "default", config: OrchardConfig | None = None,
                 **overrides: Any) -> OrchardEnv:
    """The orchard as a PettingZoo ``ParallelEnv``."""
    return OrchardEnv(make_config(preset, config, **overrides))



def vector_env(num_envs: int = 1, preset: str = "default", config: OrchardConfig | None = None,
               per_env: Sequence[Mapping[str, Any]] | None = None,
               autoreset_mode: str = "next_step", fast: bool | None = None,
               fast_parallel: bool = False, **overrides: Any):
    """``num_envs`` worlds stepped as a batch, with arrays that have a leading env
    dimension (:class:`alliance_marl.envs.vector.MultiAgentVectorEnv`). ``overrides``
    apply to every env, ``per_env[b]`` to env ``b`` on top of them. ``fast``: the
    compiled batch step (:mod:`alliance_marl.envs.vector`, Fast path): None (default)
    when the configs are in its scope, True to require it, False for the per-world
    step; ``fast_parallel`` runs it over numba's threads."""
    from alliance_marl.envs.vector import make_vector_env

    return make_vector_env(sys.modules[__name__], num_envs, preset, config, per_env,
                           autoreset_mode, overrides, fast=fast, fast_parallel=fast_parallel)

def raw_env(preset: str = "default", config: OrchardConfig | None = None, **overrides: Any):
    """The orchard as an AEC env (``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(preset, config, **overrides))


env = raw_env
