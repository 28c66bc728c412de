"""Timed tasks: the thesis's experiment scenario (:ref:`model §5 <model-5>`) — work, no navigation.

A task board publishes tasks on a schedule; each task needs ``work_time`` seconds
(thesis: 5 s) of active work by one robot. PettingZoo ``ParallelEnv`` over the core
in :mod:`alliance_marl.envs.core.timed` (numpy state, numba kernels);
:func:`vector_env` steps ``B`` of them per call, in one compiled call when in scope.

Usage::

    from alliance_marl.envs import timed_tasks_v0
    env = timed_tasks_v0.parallel_env(preset="thesis-1", n_robots=5, work_model="thesis")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample(obs[a]["action_mask"]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
    print(env.unwrapped.metrics())

Arguments
    ``preset`` (below); ``config`` a :class:`TimedTasksConfig` instead; any config
    field by name as an override (``n_robots``, ``n_tasks``, ``work_model``,
    ``work_time``, ``schedule``, ``max_time``, ``render_mode``, ``loss_prob``,
    ``latency``, ``comm_range``, ``faults``, ...). Unknown names raise ``ConfigError``.

Presets (:data:`alliance_marl.envs.timed_config.TIMED_PRESETS`; registered as
``alliance_marl/timed-<name>-v0`` by :func:`register_presets`)

    ================ =============================================================
    name             scenario (all ``work_model="plain"`` unless overridden)
    ================ =============================================================
    thesis-1         20 tasks at the start, gaps U(0, 1 s); 3 robots (1..10)
    thesis-2         3 robots, 100 tasks (10..100) in groups of 9, 80 s pauses
    thesis-3-base    3 robots, 20 tasks as thesis-1
    thesis-3-fail    as base; robot 2 fails silently after 10 completed tasks
    thesis-3-join    as base; robot 2 joins after 10 completed tasks
    ================ =============================================================

Agents
    ``robot_0 .. robot_{n-1}``; every robot stays in ``agents`` for the whole episode
    (failed, stalled and not-yet-joined robots too: their ``self[S_STATUS]`` says so,
    their ``action_mask`` allows only idle and their actions are ignored). A robot
    missing from the action dict idles.

Observation (``Dict``; layout in :mod:`alliance_marl.envs.obs_layout`)
    ``self`` ``(N_SELF,)``: ``S_STATUS``, ``S_PHASE`` (``PHASE_WORKING`` while the robot
    has a target, else ``PHASE_INITIAL``), ``S_TARGET_KIND``/``S_TARGET_ID`` (the task
    it works on), ``S_SPEED_LIMIT`` = its work-rate factor (1, less after a ``slow``
    fault); the other columns are 0. ``tasks`` ``(n_task_slots, N_TASK)``: the tasks
    the robot knows (heard announced, not heard FINISHED), oldest id first;
    ``T_AMOUNT`` = 1, ``T_DX = T_DY = T_DIST = 0``, ``T_AGE`` time since first heard
    [s], ``T_PROGRESS`` the robot's own accumulated work on it [s]. ``inbox``
    robot messages delivered this step. ``time`` ``(1,)`` [s]. ``action_mask``
    ``(1 + n_task_slots,)`` int8, the robot's sensory feedback: idle always; a slot
    when it holds a task and the robot is active, except (``work_model="thesis"``)
    on steps whose iteration index for that task has ``c % 50 < 10`` (unless
    ``thesis_feedback_gaps=False``, an ablation). No
    ``proximity`` or ``bases`` keys.

Action
    ``Discrete(1 + n_task_slots)``: 0 idle, ``1 + k`` work on the task in slot ``k``
    of the previous observation. A masked-out choice is treated as idle, marks
    ``infos[agent]["invalid_action"] = True`` and is counted in ``invalid_actions``
    (for robots able to act); the config field ``invalid_action`` (``"ignore"``,
    ``"warn"`` once per episode, ``"raise"`` before the step) is as in
    :mod:`alliance_marl.envs.orchard_v0`. An action outside the space raises
    ``ValueError``, an unknown agent ``KeyError``. While a robot has a target it
    broadcasts ACTIVATED (type TIMED) at its period ρ_i; it broadcasts FINISHED when it
    completes.
    Work semantics (``plain`` / ``thesis``): see :mod:`alliance_marl.envs.core.timed`.
    The thesis iteration counters are not in the observation (``T_PROGRESS`` keeps its
    meaning); ``env.unwrapped.work_state()`` exposes them, and the mask shows the
    feedback windows.

Reward
    Team-shared by default: ``reward.task_completed`` per completed task plus
    ``reward.task_wait`` per task-second of waiting (published, not completed).
    ``info[agent]["reward_terms"]`` holds the raw terms of the step.

Episode end
    Terminated when every scheduled task has been published and completed (or every
    robot has failed); truncated at ``max_time``.

Metrics
    ``env.unwrapped.metrics()``: the keys of :mod:`alliance_marl.envs.core.metrics`
    (``picker_wait_*`` = task waiting; collisions and distances are 0) plus
    ``activations``, ``work_switches`` (a robot takes up another task while its last
    one is still not completed), ``redundant_finishes``, ``work_total``,
    ``work_wasted`` (work by non-completers on completed tasks) [s],
    ``first_work_delay`` [s], ``tasks_per_robot_max``/``_min``.

Other accessors (``env.unwrapped``)
    ``state()`` / ``state_space`` (centralised critics), ``oracle_state()`` (centralised
    baselines), ``task_times()``, ``slot_tasks(agent)``, ``work_state()``, ``world``
    (the core :class:`TimedWorld`, read only), ``config``.

Speed
    The world step and the observation arrays are one numba kernel
    (:mod:`alliance_marl.envs.core.kernels`, ``timed_step``), for every episode: the
    faults fire in Python first (:class:`alliance_marl.envs.core.faults.Faults`), then
    the kernel runs with the robots' status. ``kernels="python"`` runs the same
    functions uncompiled, for debugging, with bit-identical trajectories. With compiled
    kernels (any radio channel, task expiry and faults) the env runs on the vector env's
    compiled batch step with a batch of one (``env.unwrapped.fast_path``,
    :mod:`alliance_marl.envs.core.timed_batched`): the action parse, world step,
    observation and rewards in one call; a step with a fault or team change due runs
    the world's step from Python (the faults fire, then the same kernels). Masked-out actions
    are checked in Python first, so ``invalid_action="raise"`` raises before the step.
    ``allow_fast = False`` on the instance, before ``reset``, calls the world's step
    (``TimedWorld.step``) from Python instead; the tests check the two against each
    other.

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
from alliance_marl.envs.config import resolve_config
from alliance_marl.envs.core import kernels
from alliance_marl.envs.core.timed import TimedWorld
from alliance_marl.envs.spaces import (
    MaskFeedback,
    check_discrete_action,
    observation_space,
    step_dicts,
    time_array,
)
from alliance_marl.envs.timed_config import TIMED_PRESETS, TimedTasksConfig, timed_preset

__all__ = ["TimedTasksEnv", "parallel_env", "vector_env", "raw_env", "env", "make_config",
           "register_presets"]


def make_config(preset: str = "thesis-1", config: TimedTasksConfig | None = None,
                **overrides: Any) -> TimedTasksConfig:
    """A preset (or ``config``) with ``overrides`` applied by field name."""
    return resolve_config(TimedTasksConfig, timed_preset, preset, config, **overrides)


class TimedTasksEnv(ParallelEnv):
    """The timed-task ``ParallelEnv``. Build it with :func:`parallel_env`."""

    metadata = {"name": "timed_tasks_v0", "render_modes": ["rgb_array"], "render_fps": 10,
                "is_parallelizable": True}
    ARRAY_KEYS = ("self", "tasks", "inbox", "action_mask", "time")
    """The observation fields in :meth:`_observe_arrays` order."""

    def __init__(self, config: TimedTasksConfig) -> None:
        self.config = config
        self.render_mode = config.render_mode
        compiled = kernels.use_compiled(config)
        self._k_observe = kernels.kernel("timed_observe", compiled)
        self._feedback = MaskFeedback(config.invalid_action)
        self.world = TimedWorld(config, compiled=compiled)
        n = config.n_robots
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.n_slots = config.task_slots
        self.n_targets = config.n_targets
        obs_space = observation_space(L.N_SELF, 0, self.n_slots, 0, config.radio.inbox_size,
                                      self.n_targets, config.max_time)
        act_space = spaces.Discrete(self.n_targets)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self._obs_space, self._act_space = obs_space, act_space
        self._w_done = float(config.reward.task_completed)
        self._w_wait = float(config.reward.task_wait)
        self._rows = np.arange(n)
        self._rng: np.random.Generator | None = None
        self._solo = None  # this episode's batch of one (fast_path)
        self._solo_fp = None
        ins, ns = config.radio.inbox_size, self.n_slots
        self._solo_shapes = ((1, n, L.N_SELF), (1, n, ns, L.N_TASK), (1, n, ins, L.N_INBOX))
        self._solo_mask = (1, n, self.n_targets)
        self._solo_flags = (np.empty((1, 1), dtype=np.float32), np.zeros(1, dtype=bool),
                            np.zeros(1, dtype=bool), np.zeros((1, n), dtype=bool))

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    @property
    def state_space(self) -> spaces.Box:
        n = self.config.n_robots * 5 + self.config.n_tasks * 4 + 1
        return spaces.Box(-np.inf, np.inf, (n,), dtype=np.float32)

    # ------------------------------------------------------------------ reset / step
    allow_fast = True
    """Whether an episode in the batch step's scope runs the vector env's compiled batch
    step with a batch of one (:attr:`fast_path`). Set it to False on an instance, before
    ``reset``, for the world's step called from Python; the tests do, to check the two
    against each other."""

    @property
    def fast_path(self) -> bool:
        """Whether this episode's steps run the compiled batch step of
        :mod:`alliance_marl.envs.core.timed_batched` as a batch of one (same
        trajectories)."""
        return self._solo is not None

    def reset(self, seed: int | None = None, options: dict | None = None):
        arrays = self._reset_arrays(seed)
        self._solo = None
        if self.allow_fast:
            from alliance_marl.envs.core import timed_batched

            if timed_batched.out_of_scope(self, solo=True) is None:
                if self._solo_fp is None:
                    self._solo_fp = timed_batched.TimedFastPath([self])
                self._solo = self._solo_fp
                self._solo.attach(0)  # the compiled steps write into the env's mask array
                arrays = (*arrays[:3], arrays[3].copy(), arrays[4])
        return self._pack(*arrays), {a: {} for a in self.agents}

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
        return self._observe_arrays()

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            if getattr(self, "_rng", None) is None:
                raise RuntimeError("step() called before reset(); call reset() first")
            raise RuntimeError("step() called after the episode ended; call reset()")
        a_idx = [0] * self.world.n
        index, space, nt = self._index, self._act_space, self.n_targets
        for agent, act in actions.items():
            i = index.get(agent)
            if i is None:
                raise KeyError(f"action for unknown agent {agent!r}; agents are "
                               f"{self.possible_agents}")
            a_idx[i] = check_discrete_action(agent, act, nt, space)
        if self._solo is not None:
            arrays, rew, done, trunc, info, bad = self._step_solo(a_idx)
        else:
            arrays, rew, done, trunc, info, bad = self._advance(a_idx, None)
        obs = self._pack(*arrays)
        rewards, terminations, truncations, infos = step_dicts(
            self.agents, self.possible_agents, rew, self.config.reward.shared, done, trunc,
            info, bad)
        if done or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _check_mask(self, a_idx: list[int]) -> list[tuple[int, int]]:
        """The ``(robot, action)`` pairs outside the mask, after the ``invalid_action``
        feedback (which may raise, before the step)."""
        mask = self._mask
        bad = [(i, a) for i, a in enumerate(a_idx) if a and not mask.item(i, a)]
        if bad:
            self._feedback.check([(self.possible_agents[i], a) for i, a in bad], mask,
                                 self._index, self.world.t)
        return bad

    def _step_solo(self, a_idx: list[int]):
        """:meth:`_advance` by the compiled batch step, the env a batch of one."""
        bad = self._check_mask(a_idx)
        fp, wd = self._solo, self.world
        out = (*(np.empty(shape, dtype=np.float32) for shape in self._solo_shapes),
               np.empty(self._solo_mask, dtype=np.int8))
        o_time, term, trunc, invalid = self._solo_flags
        rewards = np.empty((1, wd.n))
        if fp.step_one(np.array([a_idx], dtype=np.int64), (*out, o_time), rewards, term, trunc,
                       invalid):
            return fp.python_step(0, a_idx)
        wi, wf = wd._wi, wd._wf
        done = wf.item(kernels.WF_COMPLETED)
        terms = wd.step_events = {"task_completed": done, "task_wait": wf.item(kernels.WF_WAIT)}
        n_comp = wi.item(kernels.WI_NCOMPLETERS)
        wd.step_completers = wd._completers[:n_comp].tolist() if n_comp else []
        arrays = (out[0][0], out[1][0], out[2][0], out[3][0], wd.t)
        return (arrays, rewards[0].tolist(), term.item(0), trunc.item(0),
                {"reward_terms": terms}, bad)

    def _advance(self, a_idx: list[int], twist: None = None):
        """One step from checked action indices: ``(observation arrays, rewards (R
        floats), terminated, truncated, info, invalid)``, with ``invalid`` the
        ``(robot, action)`` pairs outside the mask. Shared by :meth:`step` and the
        vector env."""
        wd = self.world
        mask, ids = self._mask, self._slot_ids
        bad = self._check_mask(a_idx)
        if bad:  # masked out: idle, flagged, counted for robots able to act
            wd.invalid_actions += sum(wd.active.item(i) for i, _ in bad)
        tid = [ids.item(i, a) if a and mask.item(i, a) else -1 for i, a in enumerate(a_idx)]
        terms, (s, tasks, inbox, mask, self._slot_ids, dropped) = wd.step(
            np.array(tid, dtype=np.int64), self.n_slots, self.config.radio.inbox_size)
        self._mask = mask
        wd.dropped_inbox += dropped
        arrays = (s, tasks, inbox, mask, wd.t)
        team = terms["task_completed"] * self._w_done + terms["task_wait"] * self._w_wait
        if self.config.reward.shared or not terms["task_completed"]:
            r = team if self.config.reward.shared else terms["task_wait"] * self._w_wait / wd.n
            rewards = [float(r)] * wd.n
        else:
            ind = np.full(wd.n, terms["task_wait"] * self._w_wait / wd.n)
            np.add.at(ind, wd.step_completers, self._w_done)
            rewards = [float(x) for x in ind]
        done = bool(wd.finished)
        trunc = (not done) and wd.t >= self.config.max_time - 1e-9
        info: dict[str, Any] = {"reward_terms": terms}
        if wd.fault_records_step:
            info["faults"] = [rec.as_dict() for rec in wd.fault_records_step]
        return arrays, rewards, done, bool(trunc), info, bad

    # ------------------------------------------------------------------ observe
    def _observe(self) -> dict[str, dict[str, np.ndarray]]:
        return self._pack(*self._observe_arrays())

    def _observe_arrays(self) -> tuple:
        """``(self, tasks, inbox, action_mask, time)`` with a leading robot dimension
        (time a scalar) for the current state."""
        wd, cfg = self.world, self.config
        s, tasks, inbox, mask, self._slot_ids, dropped = self._k_observe(
            wd.faults.status, wd.speed, wd.target, wd.active, wd.known, wd.n_published,
            wd.first_heard, wd.work_units, cfg.dt, wd.t, wd.k + 1, wd.thesis, wd.k0,
            cfg.thesis_first_iteration, cfg.thesis_period, cfg.thesis_b1_start,
            cfg.thesis_feedback_gaps, self.n_slots, wd.inbox_rcv, wd.inbox_msgs,
            cfg.radio.inbox_size)
        self._mask = mask
        wd.dropped_inbox += dropped
        return s, tasks, inbox, mask, wd.t

    def _pack(self, s, tasks, inbox, mask, t: float) -> dict[str, dict[str, np.ndarray]]:
        """Per-agent observation dicts: row ``i`` of each batch array for agent ``i``."""
        tarr = time_array(t)
        return {a: {"self": s[i], "tasks": tasks[i], "inbox": inbox[i], "time": tarr,
                    "action_mask": mask[i]}
                for i, a in enumerate(self.possible_agents)}

    # ------------------------------------------------------------------ extras
    def metrics(self) -> dict[str, float]:
        """Flat dict of the episode's metrics so far (module docstring, core.metrics)."""
        return self.world.metrics()

    def work_state(self) -> dict[str, np.ndarray]:
        """Copies of the work-model state: ``progress (R, N)`` own work [s],
        ``iterations (R, N)`` thesis iteration index of the next step (-1 = never
        activated), ``b1_iterations (R, N)`` active DefaultBehavior1 steps (thesis),
        ``behaviour (R,)`` in control on the last step (0/1/2), ``target (R,)`` task
        ids (-1 idle), ``known (R, N)`` bool."""
        wd = self.world
        return {"progress": wd.work_units * self.config.dt, "iterations": wd.iterations(),
                "b1_iterations": wd.b1_iters.copy(), "behaviour": wd.behaviour(),
                "target": wd.target.copy(), "known": wd.known.copy()}

    def task_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Publication and completion times of the published tasks ``(N,), (N,)`` [s]
        (NaN = not completed), in task-id order (as ``orchard_v0``)."""
        wd = self.world
        n = wd.n_published
        return wd.t_publish[:n].copy(), wd.t_complete[:n].copy()

    def slot_tasks(self, agent: str) -> np.ndarray:
        """Task id held in each of ``agent``'s task slots in its last observation
        (-1 = empty). The same ids appear in the observation's ``T_ID`` column."""
        return self._slot_ids[self._index[agent], 1:].copy()

    def oracle_state(self) -> dict[str, Any]:
        """Structured global state for centralised / oracle baselines (never used by
        decentralised policies), copies: ``time`` [s]; ``robot_status`` (STATUS_*),
        ``robot_target_id`` (-1 idle), ``robot_work_rate`` (slowdown factor);
        ``task_id``, ``task_state`` (1 waiting, 3 done, as the orchard's codes),
        ``task_t_publish`` [s] for the published tasks; ``task_progress (R, N)`` each
        robot's own work on them [s]; ``work_time (R,)`` [s]."""
        wd = self.world
        n = wd.n_published
        return {"time": wd.t, "robot_status": wd.faults.status.copy(),
                "robot_target_id": wd.target.copy(), "robot_work_rate": wd.speed.copy(),
                "task_id": np.arange(n),
                "task_state": np.where(wd.completions[:n] > 0, 3, 1),
                "task_t_publish": wd.t_publish[:n].copy(),
                "task_progress": wd.work_units[:, :n] * self.config.dt,
                "work_time": wd.work_time.copy()}

    def state(self) -> np.ndarray:
        """Global state for centralised critics, float32, fixed size: per robot (status,
        target id, own work on the target [s], work-rate factor, broadcast period [s]),
        per task (state 0 unpublished / 1 outstanding / 2 done, time since publication
        [s], largest robot progress [s], robots working on it), then the time."""
        wd = self.world
        prog = wd.work_units * self.config.dt
        tg = wd.target
        own = np.where(tg >= 0, prog[self._rows, np.maximum(tg, 0)], 0.0)
        rob = np.stack([wd.faults.status, tg, own, wd.speed, wd.period], axis=1)
        pub = ~np.isnan(wd.t_publish)
        st = np.where(wd.completions > 0, 2, pub.astype(np.int64))
        age = np.where(pub, wd.t - wd.t_publish, 0.0)
        busy = np.bincount(tg[tg >= 0], minlength=wd.n_tasks)
        tasks = np.stack([st, age, prog.max(axis=0), busy], axis=1)
        return np.concatenate([rob.ravel(), tasks.ravel(), [wd.t]]).astype(np.float32)

    def render(self):
        if self.render_mode is None:
            return None
        return gantt_image(self.world)

    def close(self) -> None:
        pass

    def __getstate__(self):
        return self.__dict__.copy()

    def __setstate__(self, state):
        self.__dict__.update(state)
        if self._solo_fp is not None:
            self._solo_fp.rebind()


# ---------------------------------------------------------------------- rendering

_COLOURS = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
                     [148, 103, 189], [140, 86, 75], [227, 119, 194], [127, 127, 127],
                     [188, 189, 34], [23, 190, 207]], dtype=np.uint8)


def gantt_image(world: TimedWorld, width: int = 640, row: int = 4) -> np.ndarray:
    """RGB Gantt chart ``(H, width, 3)`` uint8: one row per task (waiting span light
    grey, each robot's work spans in its colour, completion as a black tick), time
    along x up to the current time. Reads the world only."""
    nt = world.n_tasks
    h = 4 + nt * row + 4
    img = np.full((h, width, 3), 255, dtype=np.uint8)
    horizon = max(world.t, float(world.publish_at[-1]), world.cfg.dt)

    def x(tv: float) -> int:
        return int(min(max(tv / horizon, 0.0), 1.0) * (width - 1))

    t_now = world.t
    for j in range(world.n_published):
        y = 4 + j * row
        t1 = world.t_complete[j] if world.completions[j] else t_now
        img[y:y + row - 1, x(world.t_publish[j]):x(t1) + 1] = 225
    open_segs = [(r, int(world.target[r]), float(world.seg_start[r]), t_now)
                 for r in range(world.n) if world.target[r] >= 0]
    for r, j, t0, t1 in world.segments + open_segs:
        y = 4 + j * row
        img[y:y + row - 1, x(t0):x(t1) + 1] = _COLOURS[r % len(_COLOURS)]
    for j in np.flatnonzero(world.completions > 0):
        y = 4 + j * row
        xc = x(world.t_complete[j])
        img[y:y + row - 1, max(xc - 1, 0):xc + 1] = 0
    img[-2:, :] = 0
    return img


# ---------------------------------------------------------------------- module API


def parallel_env(preset: str = "thesis-1", config: TimedTasksConfig | None = None,
                 **overrides: Any) -> TimedTasksEnv:
    """The timed-task scenario as a PettingZoo ``ParallelEnv``."""
    return TimedTasksEnv(make_config(preset, config, **overrides))



def vector_env(num_envs: int = 1, preset: str = "thesis-1", config: TimedTasksConfig | None = None,
               per_env: Sequence[Mapping[str, Any]] | None = None,
               autoreset_mode: str = "next_step", fast: bool | None = None,
               fast_parallel: bool = False, **overrides: Any):
    """``num_envs`` worlds stepped as a batch, with arrays that have a leading env
    dimension (:class:`alliance_marl.envs.vector.MultiAgentVectorEnv`). ``overrides``
    apply to every env, ``per_env[b]`` to env ``b`` on top of them. ``fast``,
    ``fast_parallel``: the compiled batch step (:mod:`alliance_marl.envs.core.timed_batched`)
    as in :func:`alliance_marl.envs.orchard_v0.vector_env`; its scope is compiled kernels
    and ``invalid_action="ignore"`` (any radio channel, task expiry and faults: a step
    with a fault or team change due runs that world's step from Python)."""
    from alliance_marl.envs.vector import make_vector_env

    return make_vector_env(sys.modules[__name__], num_envs, preset, config, per_env,
                           autoreset_mode, overrides, fast=fast, fast_parallel=fast_parallel)

def raw_env(preset: str = "thesis-1", config: TimedTasksConfig | None = None,
            **overrides: Any):
    """The timed-task scenario as an AEC env (``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(preset, config, **overrides))


env = raw_env


def register_presets() -> list[str]:
    """Register every preset as ``alliance_marl/timed-<name>-v0`` (parallel and AEC)."""
    from alliance_marl.envs.registration import register_presets as register

    return register("timed", "alliance_marl.envs.timed_tasks_v0", TIMED_PRESETS)
