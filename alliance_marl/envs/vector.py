"""Vector envs: ``B`` orchards (or timed-task worlds) advanced by one ``step`` call,
with arrays that carry a leading env dimension.

Build one with :func:`alliance_marl.envs.orchard_v0.vector_env` or
:func:`alliance_marl.envs.timed_tasks_v0.vector_env`::

    from alliance_marl.envs import orchard_v0
    venv = orchard_v0.vector_env(num_envs=16, preset="small", loss_prob=0.3)
    obs, infos = venv.reset(seed=0)              # env b is seeded with 0 + b
    actions = venv.sample_masked(obs, rng)       # (B, R) ints inside the masks
    obs, rewards, terminated, truncated, infos = venv.step(actions)

Arrays
    ``obs[key]`` has shape ``(B, R, ...)`` for every per-robot field of the single
    env's observation (``self``, ``tasks``, ``inbox``, ``action_mask`` and, in the
    orchard, ``proximity`` and ``bases``); ``obs["time"]`` is ``(B, 1)``. Row
    ``obs[key][b, i]`` equals ``obs_b[f"robot_{i}"][key]`` of env ``b`` run alone.
    ``rewards`` is ``(B, R)`` float64 (one reward per robot; a team-shared reward is
    repeated). ``terminated`` and ``truncated`` are ``(B,)``: an episode ends for the
    whole team at once. Actions are a ``(B, R)`` integer array in task mode, and a
    dict ``{"target": (B, R) ints, "twist": (B, R, 2) floats}`` in velocity mode.
    Spaces follow Gymnasium: ``single_observation_space`` / ``single_action_space``
    describe one world (a ``Dict`` of ``(R, ...)`` boxes, a ``MultiDiscrete`` of
    ``R`` targets), ``observation_space`` / ``action_space`` the batch.

Autoreset (Gymnasium's ``autoreset_mode``)
    ``"next_step"`` (the default, as in Gymnasium): the step that ends env ``b``
    returns its final observation; the next ``step`` resets it, ignores its action,
    and returns the first observation with reward 0. ``"same_step"``: env ``b`` is
    reset in the step that ends it; ``infos["final_obs"][b]`` (a dict of ``(R,
    ...)`` arrays) and ``infos["final_info"]`` hold what the final step returned.
    ``"disabled"``: stepping an ended env raises; reset it with
    ``reset(options={"reset_mask": mask})``. With ``hold_ended = True`` (``disabled``
    mode only) an ended env is held instead: the steps leave it as it is (its rows
    repeat the last observation, with reward 0 and both flags False) until that reset,
    for loops that run each env's episode once (the experiment runner's batches). After
    every step ``episode_start[b]``
    says whether the observation of env ``b`` is the first of an episode (what a
    policy with per-episode state, such as ALLIANCE, needs to know), and
    ``awaiting_reset[b]`` whether its next action will be ignored by an autoreset.

Infos
    Gymnasium's layout: ``infos[key]`` is an array over envs with a boolean mask
    ``infos["_" + key]``. ``invalid_action`` is ``(B, R)`` bool, always present
    (True where the action was outside the mask; see the single env). ``metrics``
    holds ``env.metrics()`` of every env whose episode ended this step, as Gymnasium
    batches a dict: ``infos["metrics"]["T_task_mean"][b]``, with ``infos["_metrics"]``
    saying which envs ended; in ``same_step`` mode it is inside ``final_info`` too.

Seeds
    ``reset(seed=s)`` seeds env ``b`` with ``s + b``; ``reset(seed=[s0, s1, ...])``
    gives each env its own. Autoresets draw the next episode's stream from the env's
    own generator, so a vector run is deterministic given its seeds, and env ``b`` of
    a batch follows the same trajectory as the single env reset with the same seed
    and stepped with the same actions (tested).

Per-env configs
    ``per_env=[{...}, ...]`` gives each env its own overrides, on top of the shared
    ones: loss, latency, faults, speeds, rewards, ``max_time``, anything that keeps
    the observation and action shapes (robot count, task slots, bases, rays and
    inbox size must agree; a mismatch is a ``ValueError`` naming the env and field).

Implementation
    Each world is the single env's own core (:mod:`alliance_marl.envs.core`), so the
    batch and the single env share one implementation of every mechanism. Outside the
    fast path's scope, ``step`` advances the ``B`` worlds one after the other inside
    one call and writes their arrays into the batch; the per-world cost is that of the
    single env's step minus the per-agent dict handling. Speed figures:
    ``alliance-marl bench --vector``.

Fast path (:mod:`alliance_marl.envs.core.batched`)
    For orchard batches in its scope, ``step`` advances all worlds in one compiled
    call (``fast_path`` is True; ``fast_path_reason`` says why not otherwise). Scope,
    per env: kinematic physics, ``action_mode="task"``, the compiled kernels available
    (numba), any radio (Bernoulli or Gilbert-Elliott loss, ``comm_range``,
    ``latency``, ``jitter`` and ``task_expiry``), no scripted
    ``schedule``, ``invalid_action="ignore"``, load and unload times longer than one
    step, and one ``dt`` for the batch. Faults (scheduled or MTTF/MTTR) and GPS /
    compass noise are in scope, and the envs of a batch may differ in all of these.
    ``orchard_v0.vector_env(..., fast=None)`` (the default) uses it when in scope,
    ``fast=True`` requires it (a ``ValueError`` with the reason otherwise),
    ``fast=False`` turns it off; ``fast_parallel=True`` runs the worlds over numba's
    threads (``prange``).

    The compiled step does, per world, what ``OrchardEnv._advance`` does: the action
    parse and mask check, ``OrchardWorld.step`` (the drive kernel ``world_drive``,
    beacons and the end-of-work announcement, the ACTIVATED broadcasts of robots whose
    radio works, the delivery and the known-task updates) and the observation (sensor
    noise, the ``proximity`` and ``observe`` kernels), the rewards and the truncation.
    The radio's messages in flight are a ring buffer per world (one row per broadcast
    with the robots that range and loss let it reach, delivered ``fixed_steps`` later,
    message-major, to those whose radio works then, as ``Radio.send`` / ``collect``
    order them). Loss and noise are drawn from the world's own generator inside the
    compiled call, in the Python step's order. A world whose step has an event that
    needs the Python step (a fault or team change is due, a basket becomes full, or a
    loading / unloading timer runs out) is left untouched by the compiled call and
    stepped by the single env's own Python code (``OrchardEnv._advance``), whose radio
    sends into the same ring buffer with the same compiled functions
    (:mod:`alliance_marl.envs.core.radio`), so messages keep their order. The clock
    ``t = round(t + dt, 9)`` is precomputed with Python's ``round``. The scalars the
    compiled steps advance (time, step, counters) live in the batch: each world's own
    ``wi`` / ``wf`` rows (``OrchardWorld.t`` and the like read them) are views of its
    batch rows, so ``venv.envs[b]`` and its
    ``metrics()`` are current after every step; the per-step records of a world
    (``step_events``, ``per_robot_events``, ``fault_records``) are only current after its
    Python steps.

    Parity: every float operation in the compiled step is the Python code's, in the
    same order (no ``fastmath``, sums written out; :mod:`alliance_marl.envs.core.kernels`),
    so env ``b`` of a batch gives the same observations, rewards, terminations,
    truncations and ``metrics()`` (every key, radio counters included) as the single
    env with the same seed and actions, bit for bit.
    ``tests/envs/test_vector.py::test_env_b_of_a_batch_is_the_single_env_run_alone``
    checks this on full rollouts across episode ends (small preset, the default preset
    with ``B=8`` serial and parallel, individual rewards with latency, and the fast path
    off), and ``test_fast_path_runs_in_scope_only`` that the compiled step really runs
    (and hands events to Python) in scope and is off outside it.

Timed-task fast path (:mod:`alliance_marl.envs.core.timed_batched`)
    ``timed_tasks_v0.vector_env`` batches in scope advance all worlds in one compiled
    call too, with the same ``fast`` / ``fast_parallel`` options. Scope, per env: the
    compiled kernels, ``invalid_action="ignore"`` and one ``dt`` for the batch (loss,
    range, jitter, task expiry and faults included). Per world the call runs the action
    parse, the world kernel of ``TimedWorld.step`` (``timed_advance``) and the
    observation kernel written into the batch arrays, the rewards, termination and
    truncation; a world with a fault or team change due (``Faults.next_t``,
    ``next_after``) is left to the env's Python step for that step, where the faults
    fire before the same kernels. The world's scalars live in the batch rows (its
    own ``_wi`` / ``_wf`` rows are views of them) and its ``segments`` are read from the
    segment buffer when asked, so ``venv.envs[b].world`` and ``metrics()`` are current
    after every step; ``step_events`` and ``step_completers`` are the last Python
    step's. Parity is tested as for the orchard, against ``TimedWorld.step`` called from
    Python (``allow_fast = False``): plain and thesis work models, shared and individual
    rewards, latency, serial and parallel.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

__all__ = ["MultiAgentVectorEnv", "make_vector_env"]


def _team_space(agent_space: spaces.Dict, n: int) -> spaces.Dict:
    """The per-agent observation space stacked over ``n`` robots (``time`` shared)."""
    out = {}
    for k, sp in agent_space.spaces.items():
        out[k] = sp if k == "time" else batch_space(sp, n)
    return spaces.Dict(out)


def _team_action_space(agent_space: spaces.Space, n: int) -> spaces.Space:
    if isinstance(agent_space, spaces.Discrete):
        return spaces.MultiDiscrete(np.full(n, agent_space.n, dtype=np.int64))
    tgt = agent_space["target"]
    return spaces.Dict({"target": spaces.MultiDiscrete(np.full(n, tgt.n, dtype=np.int64)),
                        "twist": spaces.Box(-1.0, 1.0, (n, 2), dtype=np.float32)})


def _shapes(space: spaces.Dict) -> dict[str, tuple]:
    return {k: (sp.shape, sp.dtype) for k, sp in space.spaces.items()}


class MultiAgentVectorEnv(gym.vector.VectorEnv):
    """``B`` single envs of one kind (orchard or timed tasks) stepped as a batch; see
    the module docstring. Build it with ``orchard_v0.vector_env`` or
    ``timed_tasks_v0.vector_env``."""

    def __init__(self, envs: Sequence[Any],
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 fast: bool | None = None, fast_parallel: bool = False) -> None:
        if not envs:
            raise ValueError("num_envs must be >= 1")
        self.envs = list(envs)
        e0 = self.envs[0]
        self.num_envs = len(self.envs)
        self.possible_agents = list(e0.possible_agents)
        self.n_agents = len(self.possible_agents)
        self.obs_keys = tuple(e0.ARRAY_KEYS)
        agent_obs = e0.observation_space(self.possible_agents[0])
        for b, e in enumerate(self.envs[1:], start=1):
            if type(e) is not type(e0):
                raise ValueError(f"env {b} is a {type(e).__name__}, env 0 a "
                                 f"{type(e0).__name__}: a batch holds one kind of env")
            if len(e.possible_agents) != self.n_agents:
                raise ValueError(f"env {b}: n_robots={len(e.possible_agents)}, env 0 has "
                                 f"{self.n_agents}; per-env configs must keep the shapes")
            mine = _shapes(e.observation_space(e.possible_agents[0]))
            for k, v in _shapes(agent_obs).items():
                if mine.get(k) != v:
                    raise ValueError(
                        f"env {b}: observation field {k!r} has shape/dtype {mine.get(k)}, "
                        f"env 0's is {v}; per-env configs may differ only where the "
                        "shapes stay equal (loss, faults, speeds, rewards, max_time, ...)")
            if e.action_space(e.possible_agents[0]) != e0.action_space(self.possible_agents[0]):
                raise ValueError(f"env {b}: action space differs from env 0's")
        try:
            mode = (autoreset_mode if isinstance(autoreset_mode, AutoresetMode)
                    else AutoresetMode(autoreset_mode))
        except ValueError:
            by_name = {"next_step": AutoresetMode.NEXT_STEP,
                       "same_step": AutoresetMode.SAME_STEP,
                       "disabled": AutoresetMode.DISABLED}
            if autoreset_mode not in by_name:
                raise ValueError(f"autoreset_mode = {autoreset_mode!r}: expected one of "
                                 f"{sorted(by_name)}") from None
            mode = by_name[autoreset_mode]
        self.autoreset_mode = mode
        self.metadata = {**getattr(e0, "metadata", {}), "autoreset_mode": mode}
        self.render_mode = e0.render_mode
        self.single_observation_space = _team_space(agent_obs, self.n_agents)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = _team_action_space(
            e0.action_space(self.possible_agents[0]), self.n_agents)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.velocity = not isinstance(self.single_action_space, spaces.MultiDiscrete)
        self.n_targets = int(e0.n_targets)
        self._buf_spec = {k: (sp.shape, sp.dtype)
                          for k, sp in self.observation_space.spaces.items()}
        self._ended = np.zeros(self.num_envs, dtype=bool)  # needs a reset (next_step)
        self._go_all = np.ones(self.num_envs, dtype=bool)  # the fast path's go: every env
        self._all_true = np.ones(self.num_envs, dtype=bool)  # infos' "_invalid_action"
        self._all_true.setflags(write=False)
        self._hold = False
        self._started = False
        self.episode_start = np.zeros(self.num_envs, dtype=bool)
        """``episode_start[b]``: the last observation of env ``b`` is an episode's first."""
        self._fast = None
        self.fast_path_reason: str | None = None
        """Why the fast path is off (None when it is on); module docstring."""
        if fast is False:
            self.fast_path_reason = "fast=False"
        else:
            if e0.metadata.get("name") == "timed_tasks_v0":
                from alliance_marl.envs.core.timed_batched import TimedFastPath as Fast
                from alliance_marl.envs.core.timed_batched import batch_out_of_scope
            else:
                from alliance_marl.envs.core.batched import FastPath as Fast
                from alliance_marl.envs.core.batched import batch_out_of_scope

            self.fast_path_reason = batch_out_of_scope(self.envs)
            if self.fast_path_reason is None:
                self._fast = Fast(self.envs, parallel=fast_parallel)
            elif fast:
                raise ValueError(f"fast=True but the fast path cannot run this batch: "
                                 f"{self.fast_path_reason}")

    @property
    def fast_path(self) -> bool:
        """Whether ``step`` runs the compiled batch step (module docstring)."""
        return self._fast is not None

    @property
    def hold_ended(self) -> bool:
        """In ``disabled`` mode: hold ended envs instead of raising when stepped
        (module docstring, Autoreset)."""
        return self._hold

    @hold_ended.setter
    def hold_ended(self, value: bool) -> None:
        if value and self.autoreset_mode != AutoresetMode.DISABLED:
            raise ValueError("hold_ended needs autoreset_mode 'disabled'")
        self._hold = bool(value)

    @property
    def awaiting_reset(self) -> np.ndarray:
        """``(B,)`` bool: env ``b`` ended and has not been reset yet: in ``next_step``
        mode its next step resets it, ignoring its action; in ``disabled`` mode it
        must be reset with ``reset_mask`` before the next step (with
        :attr:`hold_ended`, the steps until then leave it as it is)."""
        return self._ended.copy()

    def state(self) -> np.ndarray:
        """``(B, S)`` float32: every env's global ``state()`` (true robot and task
        state, for centralised critics). Raises ``ValueError`` naming the env when the
        envs' state sizes differ (it depends on the task capacity, e.g.
        ``baskets_per_picker``)."""
        if not self._started:
            raise RuntimeError("state() called before reset(); call reset() first")
        rows = [np.asarray(e.state(), dtype=np.float32) for e in self.envs]
        for b, r in enumerate(rows[1:], start=1):
            if r.shape != rows[0].shape:
                raise ValueError(f"env {b}: state() has shape {r.shape}, env 0's "
                                 f"{rows[0].shape}; a batched state needs per-env configs "
                                 "with the same task capacity")
        return np.stack(rows)

    # ------------------------------------------------------------------ helpers
    def _empty(self) -> dict[str, np.ndarray]:
        return {k: np.empty(shape, dtype=dt) for k, (shape, dt) in self._buf_spec.items()}

    def _write(self, out: dict[str, np.ndarray], b: int, arrays: tuple) -> None:
        for k, a in zip(self.obs_keys, arrays, strict=True):
            out[k][b] = a

    def _one(self, arrays: tuple) -> dict[str, np.ndarray]:
        """One env's observation arrays as a dict of ``(R, ...)`` arrays."""
        spec = self.single_observation_space.spaces
        return {k: np.asarray(a, dtype=spec[k].dtype).reshape(spec[k].shape)
                for k, a in zip(self.obs_keys, arrays, strict=True)}

    def _reset_one(self, b: int, seed: int | None) -> tuple:
        arrays = self.envs[b]._reset_arrays(seed)
        if self._fast is not None:
            self._fast.attach(b)
        return arrays

    def _sync(self) -> None:
        """Bring the envs' Python objects up to date with the fast path's scalars."""
        if self._fast is not None:
            for b in range(self.num_envs):
                self._fast.to_python(b)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | Sequence[int] | None = None,
              options: Mapping[str, Any] | None = None):
        """Reset every env (or those of ``options["reset_mask"]``); see the module
        docstring for ``seed``. Returns ``(obs, infos)``."""
        mask = None
        if options is not None:
            if not isinstance(options, Mapping) or set(options) - {"reset_mask"}:
                raise ValueError(f"options = {options!r}: expected None or "
                                 "{'reset_mask': (B,) bool array}")
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] has shape {mask.shape} and dtype "
                                 f"{mask.dtype}: expected ({self.num_envs},) bool")
            if not self._started and not mask.all():
                raise ValueError("the first reset must reset every env (reset_mask all "
                                 "True, or no options)")
        seeds = self._seeds(seed)
        if mask is None or not self._started:
            obs = self._empty()
        else:  # a copy: the arrays returned by the last step stay as they were
            obs = {k: v.copy() for k, v in self._last.items()}
        for b in range(self.num_envs):
            if mask is None or mask[b]:
                self._write(obs, b, self._reset_one(b, seeds[b]))
                self._ended[b] = False
                self.episode_start[b] = True
            else:
                self.episode_start[b] = False
        self._started = True
        self._last = obs
        return {k: v.copy() for k, v in obs.items()}, {}

    def _seeds(self, seed) -> list[int | None]:
        n = self.num_envs
        if seed is None:
            return [None] * n
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + b for b in range(n)]
        seeds = list(seed)
        if len(seeds) != n or not all(
                s is None or (isinstance(s, (int, np.integer)) and not isinstance(s, bool))
                for s in seeds):
            raise ValueError(f"seed = {seed!r}: expected None, an int, or {n} ints")
        return [None if s is None else int(s) for s in seeds]

    def _check_actions(self, actions) -> tuple[np.ndarray, np.ndarray | None]:
        B, R, nt = self.num_envs, self.n_agents, self.n_targets
        twist = None
        if self.velocity:
            if not isinstance(actions, Mapping) or set(actions) != {"target", "twist"}:
                raise ValueError("actions: expected a dict with 'target' (B, R) ints and "
                                 "'twist' (B, R, 2) floats (velocity mode)")
            twist = np.asarray(actions["twist"], dtype=np.float64)
            if twist.shape != (B, R, 2):
                raise ValueError(f"actions['twist'] has shape {twist.shape}: expected "
                                 f"({B}, {R}, 2)")
            bad = ~np.isfinite(twist).all(-1) | (np.abs(twist) > 1.0 + 1e-6).any(-1)
            if bad.any():
                b, i = map(int, np.argwhere(bad)[0])
                raise ValueError(f"actions['twist'][{b}, {i}] (env {b}, "
                                 f"{self.possible_agents[i]}) = {twist[b, i].tolist()}: "
                                 "expected 2 finite numbers in [-1, 1]")
            actions = actions["target"]
        a = np.asarray(actions)
        if a.shape != (B, R):
            raise ValueError(f"actions have shape {a.shape}: expected ({B}, {R}) (envs, "
                             "robots)")
        if a.dtype.kind not in "iu":
            if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
                a = a.astype(np.int64)
            else:
                raise ValueError(f"actions have dtype {a.dtype}: expected integers in "
                                 f"[0, {nt})")
        out = (a < 0) | (a >= nt)
        if out.any():
            b, i = map(int, np.argwhere(out)[0])
            raise ValueError(f"actions[{b}, {i}] (env {b}, {self.possible_agents[i]}) = "
                             f"{int(a[b, i])}: expected an action in [0, {nt})")
        return a.astype(np.int64, copy=False), twist

    def step(self, actions):
        """Advance every env one step; see the module docstring for the arrays."""
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        acts, twist = self._check_actions(actions)
        if self._fast is not None:
            return self._step_fast(acts)
        obs, rewards, term, trunc, invalid = self._new_step_arrays()
        infos: dict[str, Any] = {}
        rows = acts.tolist()
        held = self._held(obs)
        for b, env in enumerate(self.envs):
            if held is not None and held[b]:
                self.episode_start[b] = False
                continue
            if self._ended[b]:
                self._check_autoreset(b)
                self._write(obs, b, self._reset_one(b, None))  # action ignored
                self._ended[b] = False
                self.episode_start[b] = True
                continue
            self.episode_start[b] = False
            arrays, rew, done, tr, _info, bad = env._advance(
                rows[b], None if twist is None else twist[b])
            rewards[b] = rew
            term[b], trunc[b] = done, tr
            for i, _ in bad:
                invalid[b, i] = True
            if done or tr:
                infos, restart = self._end_episode(b, infos,
                                                   lambda a=arrays: self._one(a))
                if restart is not None:
                    arrays = restart
            self._write(obs, b, arrays)
        return self._finish_step(obs, rewards, term, trunc, invalid, infos)

    def _new_step_arrays(self) -> tuple:
        """Fresh ``(obs, rewards, terminated, truncated, invalid)`` arrays for a step."""
        B, R = self.num_envs, self.n_agents
        return (self._empty(), np.zeros((B, R), dtype=np.float64), np.zeros(B, dtype=bool),
                np.zeros(B, dtype=bool), np.zeros((B, R), dtype=bool))

    def _held(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        """With :attr:`hold_ended`: the envs held this step, their rows of ``obs``
        written from the last step's (else None)."""
        if not (self._hold and self._ended.any()):
            return None
        held = self._ended.copy()
        for k, v in obs.items():
            v[held] = self._last[k][held]
        return held

    def _check_autoreset(self, b: int) -> None:
        """Stepping env ``b``, which ended, is an error in ``disabled`` mode."""
        if self.autoreset_mode == AutoresetMode.DISABLED:
            raise RuntimeError(
                f"env {b} ended and autoreset_mode is 'disabled': reset it with "
                "reset(options={'reset_mask': mask}) before stepping")

    def _end_episode(self, b: int, infos: dict[str, Any], final_obs: Callable[[], dict]
                     ) -> tuple[dict[str, Any], tuple | None]:
        """Env ``b``'s episode ended this step: its metrics go into ``infos``; in
        ``same_step`` mode ``final_obs()`` (its final observation) too, and env ``b`` is
        reset (returns its first observation arrays, else None: it waits for its
        autoreset)."""
        env = self.envs[b]
        env.agents = []
        m = env.metrics()
        infos = self._add_info(infos, {"metrics": m}, b)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            infos = self._add_info(infos, {"final_obs": final_obs(),
                                           "final_info": {"metrics": m}}, b)
            self.episode_start[b] = True
            return infos, self._reset_one(b, None)
        self._ended[b] = True
        return infos, None

    def _finish_step(self, obs, rewards, term, trunc, invalid, infos):
        infos["invalid_action"] = invalid
        infos["_invalid_action"] = self._all_true
        self._last = obs
        return obs, rewards, term, trunc, infos

    def _step_fast(self, acts: np.ndarray):
        """:meth:`step` with the compiled batch step (module docstring, Fast path)."""
        fp = self._fast
        obs, rewards, term, trunc, invalid = self._new_step_arrays()
        infos: dict[str, Any] = {}
        if not self._ended.any():  # (most steps) every env steps
            go = self._go_all
            self.episode_start[:] = False
        else:
            held = self._held(obs)
            ended = (np.flatnonzero(self._ended) if held is None
                     else np.zeros(0, dtype=np.int64))
            if len(ended):
                self._check_autoreset(int(ended[0]))
            go = ~self._ended
            for b in ended.tolist():
                self._write(obs, b, self._reset_one(b, None))  # action ignored
            self._ended[ended] = False
            self.episode_start[:] = ~go if held is None else False
        out = tuple(obs[k] for k in self.obs_keys)
        for b in fp.step(go, acts, out, rewards, term, trunc, invalid).tolist():
            arrays, rew, done, tr, _info, bad = fp.python_step(b, acts[b].tolist())
            rewards[b] = rew
            term[b], trunc[b] = done, tr
            for i, _ in bad:
                invalid[b, i] = True
            self._write(obs, b, arrays)
        for b in np.flatnonzero(term | trunc).tolist():
            fp.to_python(b)
            infos, restart = self._end_episode(
                b, infos, lambda b=b: {k: obs[k][b].copy() for k in self.obs_keys})
            if restart is not None:
                self._write(obs, b, restart)
        return self._finish_step(obs, rewards, term, trunc, invalid, infos)

    # ------------------------------------------------------------------ extras
    def sample_masked(self, obs: Mapping[str, np.ndarray],
                      rng: np.random.Generator) -> np.ndarray:
        """Uniformly random targets inside each robot's ``action_mask``: ``(B, R)``."""
        m = obs["action_mask"].astype(bool)
        u = rng.random(m.shape[:2])
        counts = m.sum(-1)
        k = np.minimum((u * counts).astype(np.int64), counts - 1)
        # index of the k-th allowed target per row
        csum = np.cumsum(m, axis=-1)
        return (csum <= k[..., None]).sum(-1).astype(np.int64)

    def metrics(self) -> list[dict[str, float]]:
        """``metrics()`` of every env's current episode."""
        self._sync()
        return [e.metrics() for e in self.envs]

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple:
        """Call method ``name`` (or read attribute ``name``) on every env's
        ``unwrapped`` single env."""
        self._sync()
        out = []
        for e in self.envs:
            f = getattr(e, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def get_attr(self, name: str) -> tuple:
        self._sync()
        return tuple(getattr(e, name) for e in self.envs)

    def render(self):
        """A tuple of every env's frame (``render_mode="rgb_array"``), else None."""
        if self.render_mode is None:
            return None
        self._sync()
        return tuple(e.render() for e in self.envs)

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.__dict__.setdefault("_hold", False)  # pickled before hold_ended existed
        if self._fast is not None:  # the worlds' rows are views of the batch's again
            self._fast.rebind()

    def close_extras(self, **kwargs: Any) -> None:
        for e in self.envs:
            e.close()


def make_vector_env(module: Any, num_envs: int, preset: str, config: Any, per_env,
                    autoreset_mode, overrides: Mapping[str, Any], fast: bool | None = None,
                    fast_parallel: bool = False) -> MultiAgentVectorEnv:
    """``num_envs`` single envs of ``module`` (orchard_v0 or timed_tasks_v0) with the
    shared ``overrides`` and each env's ``per_env[b]`` on top."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
            or num_envs < 1:
        raise ValueError(f"num_envs = {num_envs!r}: expected an integer >= 1")
    if per_env is None:
        per_env = [{}] * int(num_envs)
    per_env = list(per_env)
    if len(per_env) != num_envs:
        raise ValueError(f"per_env has {len(per_env)} entries: expected num_envs="
                         f"{num_envs}")
    envs = []
    for b, extra in enumerate(per_env):
        if not isinstance(extra, Mapping):
            raise ValueError(f"per_env[{b}] = {extra!r}: expected a mapping of config "
                             "overrides")
        try:
            envs.append(module.parallel_env(preset, config, **{**dict(overrides), **extra}))
        except (ValueError, KeyError) as exc:
            raise type(exc)(f"per_env[{b}]: {exc}") from None
    return MultiAgentVectorEnv(envs, autoreset_mode=autoreset_mode, fast=fast,
                               fast_parallel=fast_parallel)
