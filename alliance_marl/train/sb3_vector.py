"""An SB3 ``VecEnv`` over a vector env: every robot of every world is one slot.

``VectorSlotsVecEnv(orchard_v0.vector_env(16, "default"))`` gives SB3 ``16 * R``
slots that one policy drives (parameter sharing), all advanced by one call of the
vector env per SB3 step::

    from sb3_contrib import MaskablePPO
    from alliance_marl.envs import orchard_v0
    from alliance_marl.train.sb3_vector import VectorSlotsVecEnv

    venv = VectorSlotsVecEnv(orchard_v0.vector_env(16, "small"))
    model = MaskablePPO("MultiInputPolicy", venv, n_steps=128).learn(10_000)

- **Slots**: env-major, then robot: slot ``b * R + i`` is robot ``i`` of world ``b``.
- **Observations**: SB3's ``Dict`` layout: ``obs[field]`` is ``(B * R, ...)`` for each
  per-robot field of the orchard's observation (``fields``; default every field but
  ``action_mask``, which :meth:`action_masks` serves, so sb3-contrib's
  ``MaskablePPO`` masks each slot's targets); ``time`` is repeated per robot. Each
  slot sees only its robot's own observation.
- **Rewards** are the vector env's ``(B, R)`` per-robot rewards, flattened.
- **Episode end**: a world's episode ends for all its robots at once. SB3 resets in
  the same step, so the wrapped vector env must use ``autoreset_mode="same_step"``
  (:func:`make_slots_vec_env` builds it so); every slot of the world is ``done``, its
  info holds ``terminal_observation`` (its own robot's fields), ``TimeLimit.truncated``
  (truncated and not terminated, so SB3 bootstraps only truncated episodes) and the
  world's ``episode_metrics``.
- **Seeding**: :meth:`seed` (SB3's) seeds world ``b`` with ``seed + b`` at the next
  :meth:`reset`; the slots of one world share its seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

try:  # SB3 is an extra: the module imports without it, the class needs it
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError:  # pragma: no cover - depends on extras
    VecEnv = None  # type: ignore[assignment,misc]

__all__ = ["VectorSlotsVecEnv", "make_slots_vec_env"]


class VectorSlotsVecEnv(VecEnv or object):  # type: ignore[misc]
    """SB3 ``VecEnv`` with one slot per robot per world of ``venv`` (see the module
    docstring)."""

    def __init__(self, venv: Any, fields: Sequence[str] | None = None) -> None:
        if VecEnv is None:
            raise ImportError("VectorSlotsVecEnv needs stable-baselines3: "
                              "pip install 'alliance_marl[train]'")
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"VectorSlotsVecEnv: the vector env's autoreset_mode is "
                             f"{venv.autoreset_mode.value}; SB3 needs 'same_step' (build it "
                             "with make_slots_vec_env, or vector_env(..., "
                             "autoreset_mode='same_step'))")
        if venv.velocity:
            raise ValueError("VectorSlotsVecEnv: task mode only (action_mode='task'); a "
                             "velocity-mode robot has a Dict action SB3 cannot share")
        self.venv = venv
        self.B, self.R = venv.num_envs, venv.n_agents
        single = venv.single_observation_space.spaces
        known = [k for k in single if k != "action_mask"]
        fields = list(known if fields is None else fields)
        bad = [f for f in fields if f not in known]
        if bad or not fields:
            raise ValueError(f"fields = {fields!r}: expected a non-empty subset of {known}")
        self.fields = fields
        obs_space = spaces.Dict({
            k: (single[k] if k == "time" else spaces.Box(
                single[k].low[0], single[k].high[0], single[k].shape[1:], single[k].dtype))
            for k in fields})
        self._masks = np.ones((self.B * self.R, venv.n_targets), dtype=bool)
        self._actions: np.ndarray | None = None
        super().__init__(self.B * self.R, obs_space, spaces.Discrete(venv.n_targets))

    # ------------------------------------------------------------------ layout
    def _slots(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for k in self.fields:
            v = obs[k]
            if k == "time":
                out[k] = np.repeat(v, self.R, axis=0)
            else:
                out[k] = v.reshape((self.B * self.R,) + v.shape[2:])
        self._masks = obs["action_mask"].reshape(self.B * self.R, -1).astype(bool)
        return out

    def _robot(self, one: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
        return {k: (one[k] if k == "time" else one[k][i]) for k in self.fields}

    # ------------------------------------------------------------------ VecEnv API
    def reset(self):
        seeds = self._seeds[::self.R]
        obs, _ = self.venv.reset(seed=None if all(s is None for s in seeds) else
                                 [None if s is None else int(s) for s in seeds])
        self._reset_seeds()
        self._reset_options()
        return self._slots(obs)

    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seeds = [seed + b for b in range(self.B) for _ in range(self.R)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions)
        if a.shape != (self.B * self.R,):
            raise ValueError(f"actions have shape {a.shape}: expected ({self.B * self.R},)")
        self._actions = a.reshape(self.B, self.R)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, rew, term, trunc, infos = self.venv.step(self._actions)
        self._actions = None
        done = np.repeat(term | trunc, self.R)
        slot_infos: list[dict[str, Any]] = [{} for _ in range(self.B * self.R)]
        inv = infos["invalid_action"].reshape(-1)
        for j in np.flatnonzero(inv):
            slot_infos[j]["invalid_action"] = True
        if done.any():
            final = infos["final_obs"]
            metrics = infos["final_info"]["metrics"]
            for b in np.flatnonzero(term | trunc):
                m = {k: v[b] for k, v in metrics.items() if not k.startswith("_")}
                for i in range(self.R):
                    d = slot_infos[b * self.R + i]
                    d["terminal_observation"] = self._robot(final[b], i)
                    d["TimeLimit.truncated"] = bool(trunc[b] and not term[b])
                    d["episode_metrics"] = m
        return self._slots(obs), rew.reshape(-1).astype(np.float32), done, slot_infos

    def action_masks(self) -> np.ndarray:
        """``(B * R, n_targets)`` bool: each slot's mask from its last observation."""
        return self._masks.copy()

    def close(self) -> None:
        self.venv.close()

    def _world(self, indices) -> list[int]:
        return [i // self.R for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "action_masks":
            return [self.action_masks] * len(list(self._get_indices(indices)))
        return [getattr(self.venv.envs[b], attr_name) for b in self._world(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for b in set(self._world(indices)):
            setattr(self.venv.envs[b], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None,
                   **method_kwargs) -> list[Any]:
        idx = list(self._get_indices(indices))
        if method_name == "action_masks":
            m = self.action_masks()
            return [m[i] for i in idx]
        return [getattr(self.venv.envs[i // self.R], method_name)(*method_args, **method_kwargs)
                for i in idx]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


def make_slots_vec_env(num_envs: int, preset: str = "default", env: str = "orchard_v0",
                       fields: Sequence[str] | None = None,
                       **overrides: Any) -> VectorSlotsVecEnv:
    """``VectorSlotsVecEnv`` over ``num_envs`` worlds of ``env`` (``orchard_v0`` or
    ``timed_tasks_v0``) with ``same_step`` autoreset."""
    from alliance_marl.envs import orchard_v0, timed_tasks_v0

    mods = {"orchard_v0": orchard_v0, "timed_tasks_v0": timed_tasks_v0}
    if env not in mods:
        raise ValueError(f"env = {env!r}: expected one of {sorted(mods)}")
    venv = mods[env].vector_env(num_envs, preset, autoreset_mode="same_step", **overrides)
    return VectorSlotsVecEnv(venv, fields)
