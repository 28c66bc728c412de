"""Shared-parameter MaskablePPO on the per-robot view, through the package's VecEnv adapter.

:class:`alliance_marl.train.vec_adapter.PettingZooVecEnv` turns ParallelEnv copies into
one SB3 ``VecEnv`` in which every robot of every copy is a vector slot, so a single
SB3 policy acts for each robot from that robot's own observation (decentralised
execution, shared parameters). The ParallelEnv here is
:class:`alliance_marl.train.marl_env.MarlEnv`: the orchard in task mode with flat
per-robot features, ``{"observation", "action_mask"}`` observations and each target
held for ``action_repeat`` env steps; the adapter serves the masks to MaskablePPO.

The script trains, then evaluates on the same held-out seeds (10000, 10001, ...) the
trained policy (deterministic, masked), a random masked policy (both through the
adapter) and the registered ALLIANCE (driven as ``run_episode`` drives it), and
prints a METRICS line for each (``examples/_common.py``).

Run::

    python examples/sb3_robot_view.py           # default orchard, 30k slot-steps
    python examples/sb3_robot_view.py --tiny    # small orchard, 512 slot-steps (CI)
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _common import EVAL_SEED, is_tiny, metric_line, parser

from alliance_marl.envs import orchard_v0
from alliance_marl.policies.registry import make_policy
from alliance_marl.train.marl_env import MarlEnv
from alliance_marl.train.vec_adapter import PettingZooVecEnv


def evaluate(make, model, seeds: list[int], rng: np.random.Generator | None = None) -> list:
    """One episode per seed on a one-copy adapter: every robot's slot acts from its own
    observation (the model, masked and deterministic; or a random allowed target)."""
    rows = []
    vec = PettingZooVecEnv([make])
    for s in seeds:
        vec.seed(s)
        obs = vec.reset()
        ret, done = 0.0, False
        while not done:
            masks = vec.action_masks()
            if model is None:
                act = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
            else:
                act, _ = model.predict(obs, action_masks=masks, deterministic=True)
            obs, rew, dones, infos = vec.step(act)
            ret += float(rew[0])  # team-shared reward: every slot has the same
            done = bool(dones[0])
        rows.append({**infos[0]["metrics"], "return": ret})
    vec.close()
    return rows


def alliance_episode(preset: str, overrides: dict, seed: int) -> dict:
    """The registered ALLIANCE on the plain orchard, driven as ``run_episode`` drives
    it; its metrics and team return."""
    env = orchard_v0.parallel_env(preset, **overrides)
    policy = make_policy("alliance", env)
    policy.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    ret = 0.0
    while env.agents:
        obs, rew, *_ = env.step(policy.act(obs))
        ret += rew["robot_0"]
    return {**env.unwrapped.metrics(), "return": ret}


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--preset", default=None, help="orchard preset (default: default)")
    p.add_argument("--timesteps", type=int, default=None, help="training slot-steps")
    p.add_argument("--copies", type=int, default=None, help="env copies in the VecEnv")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=0, help="training seed (below 10000)")
    args = p.parse_args(argv)
    tiny = is_tiny(args)
    preset = args.preset or ("small" if tiny else "default")
    timesteps = args.timesteps or (512 if tiny else 30_000)
    copies = args.copies or 1
    episodes = args.episodes or (1 if tiny else 3)
    overrides = {"max_time": 150.0} if tiny else {}
    action_repeat = 5

    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(1)

    def make() -> MarlEnv:
        return MarlEnv("orchard_v0", preset, overrides, action_repeat=action_repeat)

    vec = VecMonitor(PettingZooVecEnv([make] * copies))
    vec.reset()
    print(f"robot view of orchard {preset} {overrides}: {copies} copies x "
          f"{vec.venv.n_agents} robots = {vec.num_envs} slots, observation "
          f"{vec.observation_space.shape}, action {vec.action_space}, masks "
          f"{vec.venv.action_masks().shape}")
    # the settings of `alliance-marl train marl` (alliance_marl.train.train.train_marl)
    n_steps, batch = 128, 256
    while (n_steps * vec.num_envs) % batch:
        batch //= 2
    model = MaskablePPO("MlpPolicy", vec, n_steps=n_steps, batch_size=batch,
                        n_epochs=2 if tiny else 10, gamma=0.99, gae_lambda=0.95,
                        ent_coef=0.01, learning_rate=3e-4,
                        policy_kwargs={"net_arch": [64, 64]}, seed=args.seed, device="cpu",
                        verbose=0)
    vec.seed(args.seed)
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    print(f"trained shared MaskablePPO for {model.num_timesteps} slot-steps "
          f"({vec.venv.copies[0].runner.env.total_env_steps} env steps in copy 0) in "
          f"{time.perf_counter() - t0:.1f}s")
    vec.close()

    seeds = [EVAL_SEED + i for i in range(episodes)]
    print(metric_line("maskable-ppo-robot", evaluate(make, model, seeds)))
    print(metric_line("random-masked", evaluate(make, None, seeds, np.random.default_rng(0))))
    print(metric_line("alliance", [alliance_episode(preset, overrides, s) for s in seeds]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
