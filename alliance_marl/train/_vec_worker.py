"""Worker side of :class:`~alliance_marl.train.vec_adapter.PettingZooVecEnv`: one
ParallelEnv copy (:class:`CopyRunner`) and the subprocess loop. Imports neither SB3
nor torch, so worker processes start quickly."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["CopyRunner", "worker"]


class CopyRunner:
    """One ParallelEnv copy: steps it with a slot-ordered action array and resets it
    when its episode ends. Runs in the main process or in a worker."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.agents = list(env.possible_agents)
        if not self.agents:
            raise ValueError("PettingZooVecEnv: the env has no possible_agents")
        a0 = self.agents[0]
        osp = env.observation_space(a0)
        self.masked = isinstance(osp, spaces.Dict) and "observation" in osp.spaces
        self.obs_space = osp["observation"] if self.masked else osp
        self.act_space = env.action_space(a0)
        for a in self.agents[1:]:
            if env.observation_space(a) != osp or env.action_space(a) != self.act_space:
                raise ValueError(f"PettingZooVecEnv: agent {a!r} has other spaces than "
                                 f"{a0!r}; a shared policy needs identical spaces")
        if not isinstance(self.obs_space, spaces.Box):
            raise ValueError(f"PettingZooVecEnv: observation space {self.obs_space!r}: "
                             "expected a Box (or a Dict with a Box 'observation' and an "
                             "'action_mask')")
        self.masks: np.ndarray | None = None

    def spaces(self) -> tuple[spaces.Space, spaces.Space, list[str], bool]:
        return self.obs_space, self.act_space, self.agents, self.masked

    def _split(self, obs: dict[str, Any]) -> np.ndarray:
        if self.masked:
            self.masks = np.stack([np.asarray(obs[a]["action_mask"]).astype(bool)
                                   for a in self.agents])
            return np.stack([np.asarray(obs[a]["observation"]) for a in self.agents])
        return np.stack([np.asarray(obs[a]) for a in self.agents])

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._check_agents("reset")
        return self._split(obs), [dict(infos.get(a, {})) for a in self.agents], self.masks

    def _check_agents(self, when: str) -> None:
        if list(self.env.agents) != self.agents:
            raise RuntimeError(f"PettingZooVecEnv: after {when} the env's agents are "
                               f"{self.env.agents}, expected {self.agents}; agents must stay "
                               "until the episode ends")

    def step(self, actions: np.ndarray):
        act = {a: _to_action(actions[i], self.act_space) for i, a in enumerate(self.agents)}
        obs, rew, term, trunc, info = self.env.step(act)
        rewards = np.array([float(rew.get(a, 0.0)) for a in self.agents], dtype=np.float32)
        flat = self._split(obs)
        infos = [dict(info.get(a, {})) for a in self.agents]
        if self.env.agents:
            self._check_agents("step")
            ended = [a for a in self.agents if term.get(a) or trunc.get(a)]
            if ended:
                raise RuntimeError(f"PettingZooVecEnv: agents {ended} ended while the env "
                                   "goes on; agents must leave together at the episode end")
            return flat, rewards, np.zeros(len(self.agents), dtype=bool), infos, self.masks
        for i, a in enumerate(self.agents):
            t, tr = bool(term.get(a, False)), bool(trunc.get(a, False))
            infos[i]["terminal_observation"] = flat[i]
            infos[i]["TimeLimit.truncated"] = tr and not t
        flat, reset_infos, masks = self.reset()
        for i, ri in enumerate(reset_infos):
            infos[i]["reset_info"] = ri
        return flat, rewards, np.ones(len(self.agents), dtype=bool), infos, masks

    def get_attr(self, name: str) -> Any:
        return getattr(self.env, name)

    def set_attr(self, name: str, value: Any) -> None:
        setattr(self.env, name, value)

    def env_method(self, name: str, args: tuple, kwargs: dict) -> Any:
        return getattr(self.env, name)(*args, **kwargs)

    def has_attr(self, name: str) -> bool:
        return hasattr(self.env, name)

    def close(self) -> None:
        self.env.close()


def _to_action(a: Any, space: spaces.Space) -> Any:
    if isinstance(space, spaces.Discrete):
        return int(np.asarray(a).reshape(()))
    return np.asarray(a, dtype=getattr(space, "dtype", None))


def worker(remote, parent_remote, payload: bytes) -> None:  # pragma: no cover - subprocess
    parent_remote.close()
    runner = None
    try:
        import cloudpickle

        try:
            runner = CopyRunner(cloudpickle.loads(payload)())
        except Exception as exc:  # report on the first command, then stop
            cmd, _ = remote.recv()
            remote.send(None if cmd == "close" else ("error", exc))
            return
        while True:
            cmd, data = remote.recv()
            if cmd == "close":
                runner.close()
                runner = None
                remote.send(None)
                break
            try:
                if cmd == "step":
                    out = runner.step(data)
                elif cmd == "reset":
                    out = runner.reset(*data)
                elif cmd == "spaces":
                    out = runner.spaces()
                elif cmd == "get_attr":
                    out = runner.get_attr(data)
                elif cmd == "set_attr":
                    out = runner.set_attr(*data)
                elif cmd == "env_method":
                    out = runner.env_method(*data)
                elif cmd == "has_attr":
                    out = runner.has_attr(data)
                else:
                    raise NotImplementedError(f"unknown command {cmd!r}")
                remote.send(("ok", out))
            except Exception as exc:  # sent back and raised in the parent
                remote.send(("error", exc))
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass
    finally:
        if runner is not None:
            try:
                runner.close()
            except Exception:
                pass
