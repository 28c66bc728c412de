"""A small SB3 ``VecEnv`` over PettingZoo ``ParallelEnv`` copies: every agent of
every copy is one vector slot, so one SB3 policy acts for all agents (parameter
sharing).

Why not SuperSuit: its PettingZoo → SB3 path (3.11) mishandles truncation, seeding
and ``has_attr``, and upstream is retiring it; a small adapter owned and tested here
is the safer path. This adapter:

- **Slot order**: copy-major, then ``possible_agents`` order: slot
  ``c * n_agents + i`` is agent ``possible_agents[i]`` of copy ``c``
  (:meth:`PettingZooVecEnv.slot`).
- **Observations**: each agent's observation must be a numpy array in the copy's
  ``observation_space(agent)`` (a ``Box``, the same for every agent), or a dict
  ``{"observation": array, "action_mask": array}`` (PettingZoo's convention for
  masked envs), in which case the ``observation`` part is the SB3 observation and
  the masks are served by :meth:`action_masks`.
- **Episode end**: agents must stay until their copy's episode ends, then leave
  together (the Flatland pattern the orchard uses); anything else raises. At the end
  every slot of the copy is ``done``; its info carries ``terminal_observation`` and
  ``TimeLimit.truncated`` = truncated and not terminated (SB3 then bootstraps the
  value of truncated episodes only); the copy is reset and the returned observation
  is the first of the next episode.
- **Seeding**: :meth:`seed` (or ``reset`` after ``seed``) gives copy ``c`` the seed
  ``seed + c`` at its next reset; later automatic resets are unseeded, which the
  envs here make reproducible (their streams derive from the first seed).
- **Attributes**: ``get_attr``/``set_attr``/``env_method``/``has_attr`` reach the
  copies (attributes are per copy: a slot sees its copy's value; setting one slot's
  value sets it for its copy). A method result that is a dict keyed by agent is
  split per slot. ``env_method("action_masks")`` and ``has_attr("action_masks")``
  are answered by the adapter itself, so sb3-contrib's ``MaskablePPO`` gets one
  mask per slot.
- **Subprocesses**: ``mode="subproc"`` runs each copy in its own worker process
  (``start_method`` as for ``multiprocessing``; default ``forkserver`` where
  available, else ``spawn``); ``mode="dummy"`` runs them in this process. Both give
  identical results.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from alliance_marl.train._vec_worker import CopyRunner, worker

try:  # SB3 is an extra: the module imports without it, the class needs it
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError:  # pragma: no cover - depends on extras
    VecEnv = None  # type: ignore[assignment,misc]

__all__ = ["PettingZooVecEnv", "CopyRunner"]

MASK_METHOD = "action_masks"


def _require_sb3() -> None:
    if VecEnv is None:
        raise ImportError("PettingZooVecEnv needs stable-baselines3: "
                          "pip install 'alliance_marl[train]'")


class _Remote:
    """A copy in a worker process, with CopyRunner's interface."""

    def __init__(self, ctx, fn: Callable[[], Any]) -> None:
        self.remote, work = ctx.Pipe()
        import cloudpickle

        self.proc = ctx.Process(target=worker, args=(work, self.remote, cloudpickle.dumps(fn)),
                                daemon=True)
        self.proc.start()
        work.close()
        self.closed = False

    def call(self, cmd: str, data: Any = None) -> Any:
        self.send(cmd, data)
        return self.recv()

    def send(self, cmd: str, data: Any = None) -> None:
        self.remote.send((cmd, data))

    def recv(self) -> Any:
        try:
            status, out = self.remote.recv()
        except (EOFError, ConnectionResetError):
            raise RuntimeError(f"PettingZooVecEnv: worker process {self.proc.pid} died "
                               f"(exit code {self.proc.exitcode})") from None
        if status == "error":
            raise out
        return out

    def close(self) -> None:
        if self.closed:
            return
        try:
            self.remote.send(("close", None))
            self.remote.recv()
        except (BrokenPipeError, EOFError, OSError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
        self.closed = True


class _Local:
    def __init__(self, fn: Callable[[], Any]) -> None:
        self.runner = CopyRunner(fn())
        self._pending: Any = None

    def call(self, cmd: str, data: Any = None) -> Any:
        r = self.runner
        if cmd == "step":
            return r.step(data)
        if cmd == "reset":
            return r.reset(*data)
        if cmd == "spaces":
            return r.spaces()
        if cmd == "get_attr":
            return r.get_attr(data)
        if cmd == "set_attr":
            return r.set_attr(*data)
        if cmd == "env_method":
            return r.env_method(*data)
        if cmd == "has_attr":
            return r.has_attr(data)
        raise NotImplementedError(cmd)

    def send(self, cmd: str, data: Any = None) -> None:
        self._pending = self.call(cmd, data)

    def recv(self) -> Any:
        out, self._pending = self._pending, None
        return out

    def close(self) -> None:
        self.runner.close()


class PettingZooVecEnv(VecEnv or object):  # type: ignore[misc]
    """SB3 ``VecEnv`` over ``len(env_fns)`` ParallelEnv copies (see the module
    docstring). ``env_fns``: callables that build one copy each (picklable with
    cloudpickle for ``mode="subproc"``)."""

    def __init__(self, env_fns: Sequence[Callable[[], Any]], mode: str = "dummy",
                 start_method: str | None = None) -> None:
        _require_sb3()
        if not env_fns:
            raise ValueError("PettingZooVecEnv: env_fns is empty")
        if mode == "dummy":
            self.copies: list[Any] = [_Local(fn) for fn in env_fns]
        elif mode == "subproc":
            if start_method is None:
                start_method = ("forkserver" if "forkserver" in mp.get_all_start_methods()
                                else "spawn")
            ctx = mp.get_context(start_method)
            self.copies = [_Remote(ctx, fn) for fn in env_fns]
        else:
            raise ValueError(f"PettingZooVecEnv: mode = {mode!r}: expected 'dummy' or 'subproc'")
        self.mode = mode
        first = self.copies[0].call("spaces")
        obs_space, act_space, agents, masked = first
        for c in self.copies[1:]:
            o, a, ag, m = c.call("spaces")
            if o != obs_space or a != act_space or ag != agents or m != masked:
                raise ValueError("PettingZooVecEnv: every copy must have the same agents and "
                                 "spaces")
        self.possible_agents = list(agents)
        self.n_agents = len(agents)
        self.n_copies = len(self.copies)
        self.masked = masked
        self._copy_seeds: list[int | None] = [None] * self.n_copies
        self._masks: list[np.ndarray | None] = [None] * self.n_copies
        self._actions: np.ndarray | None = None
        self.closed = False
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)

    # ------------------------------------------------------------------ slots
    def slot(self, copy: int, agent: str) -> int:
        """Vector index of ``agent`` in copy ``copy``."""
        return copy * self.n_agents + self.possible_agents.index(agent)

    def slot_owner(self, index: int) -> tuple[int, str]:
        """``(copy, agent)`` of vector index ``index``."""
        c, i = divmod(int(index), self.n_agents)
        return c, self.possible_agents[i]

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._copy_seeds = [seed + c for c in range(self.n_copies)]
        return [self._copy_seeds[c] for c in range(self.n_copies) for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray:
        for c, cp in enumerate(self.copies):
            opts = self._options[c * self.n_agents] or None
            cp.send("reset", (self._copy_seeds[c], opts))
        out = []
        for c, cp in enumerate(self.copies):
            obs, infos, masks = cp.recv()
            out.append(obs)
            self._masks[c] = masks
            for i, inf in enumerate(infos):
                self.reset_infos[c * self.n_agents + i] = inf
        self._copy_seeds = [None] * self.n_copies
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(out).astype(self.observation_space.dtype, copy=False)

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions)
        if len(a) != self.num_envs:
            raise ValueError(f"PettingZooVecEnv.step: {len(a)} actions for {self.num_envs} "
                             "slots")
        n = self.n_agents
        for c, cp in enumerate(self.copies):
            cp.send("step", a[c * n:(c + 1) * n])

    def step_wait(self):
        obs, rews, dones, infos = [], [], [], []
        for c, cp in enumerate(self.copies):
            o, r, d, inf, masks = cp.recv()
            obs.append(o)
            rews.append(r)
            dones.append(d)
            infos.extend(inf)
            self._masks[c] = masks
        return (np.concatenate(obs).astype(self.observation_space.dtype, copy=False),
                np.concatenate(rews), np.concatenate(dones), infos)

    def close(self) -> None:
        if self.closed:
            return
        for cp in self.copies:
            cp.close()
        self.closed = True

    def action_masks(self) -> np.ndarray:
        """``(num_envs, n_actions)`` bool masks of the current observations."""
        if not self.masked:
            raise AttributeError("PettingZooVecEnv: the env's observations carry no "
                                 "action_mask")
        if any(m is None for m in self._masks):
            raise RuntimeError("PettingZooVecEnv.action_masks() before reset()")
        return np.concatenate(self._masks)  # type: ignore[arg-type]

    def _copies_of(self, indices: Any) -> tuple[list[int], dict[int, list[int]]]:
        idx = self._get_indices(indices)
        by_copy: dict[int, list[int]] = {}
        for i in idx:
            by_copy.setdefault(i // self.n_agents, []).append(i)
        return list(idx), by_copy

    def _get_indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        idx, by_copy = self._copies_of(indices)
        vals = {c: self.copies[c].call("get_attr", attr_name) for c in by_copy}
        return [self._per_slot(vals[i // self.n_agents], i) for i in idx]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        _, by_copy = self._copies_of(indices)
        for c in by_copy:
            self.copies[c].call("set_attr", (attr_name, value))

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        idx, by_copy = self._copies_of(indices)
        if method_name == MASK_METHOD:
            masks = self.action_masks()
            return [masks[i] for i in idx]
        vals = {c: self.copies[c].call("env_method", (method_name, method_args, method_kwargs))
                for c in by_copy}
        return [self._per_slot(vals[i // self.n_agents], i) for i in idx]

    def has_attr(self, attr_name: str) -> bool:
        if attr_name == MASK_METHOD:
            return self.masked
        return bool(self.copies[0].call("has_attr", attr_name))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def _per_slot(self, value: Any, index: int) -> Any:
        if isinstance(value, dict):
            agent = self.possible_agents[index % self.n_agents]
            if agent in value:
                return value[agent]
        return value

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            if not self.closed:
                self.close()
        except Exception:
            pass


def iter_slots(n_copies: int, agents: Iterable[str]) -> list[tuple[int, str]]:
    """``[(copy, agent)]`` in slot order (documentation helper and tests)."""
    agents = list(agents)
    return [(c, a) for c in range(n_copies) for a in agents]
