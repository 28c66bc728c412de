"""sb3-contrib MaskablePPO on the centralised team view of the orchard.

:class:`alliance_marl.envs.team_view.CentralisedTeamEnv` (Gymnasium id
``alliance_marl/OrchardTeam-v0``) makes the orchard one single-agent env: one policy
sees every robot's observation and picks every robot's target (``MultiDiscrete``).
It is a *centralised* controller, not a decentralised team. Its ``action_masks()``
gives MaskablePPO the robots' masks; ``VecNormalize`` scales the raw observations
(metres, seconds, ids) for the MLP.

The script trains, then evaluates the trained policy (deterministic, masked) and a
random masked policy on the same held-out seeds (10000, 10001, ...) and prints a
METRICS line for each (``examples/_common.py``).

Run::

    python examples/sb3_team_view.py            # small orchard, 100k steps (a few minutes)
    python examples/sb3_team_view.py --tiny     # 512 steps, one short episode (CI)
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _common import EVAL_SEED, is_tiny, metric_line, parser

from alliance_marl.envs.team_view import CentralisedTeamEnv


def evaluate(vec, model, seeds: list[int], rng: np.random.Generator | None = None) -> list:
    """One episode per seed on the (single-copy) VecEnv ``vec``: the model's masked
    deterministic actions, or random allowed targets when ``model`` is None."""
    from sb3_contrib.common.maskable.utils import get_action_masks

    rows = []
    for s in seeds:
        vec.seed(s)
        obs = vec.reset()
        ret, done = 0.0, False
        while not done:
            masks = get_action_masks(vec)
            if model is None:
                n = masks.shape[1] // vec.action_space.nvec.size
                act = np.array([[rng.choice(np.flatnonzero(m)) for m in row.reshape(-1, n)]
                                for row in masks])
            else:
                act, _ = model.predict(obs, action_masks=masks, deterministic=True)
            obs, rew, dones, infos = vec.step(act)
            ret += float(rew[0])  # norm_reward=False: the env's team reward
            done = bool(dones[0])
        rows.append({**infos[0]["metrics"], "return": ret})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--preset", default="small", help="orchard preset (default: small)")
    p.add_argument("--timesteps", type=int, default=None, help="training steps")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=0, help="training seed (below 10000)")
    args = p.parse_args(argv)
    tiny = is_tiny(args)
    timesteps = args.timesteps or (512 if tiny else 100_000)
    episodes = args.episodes or (1 if tiny else 5)
    overrides = {"max_time": 150.0} if tiny else {}

    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    torch.set_num_threads(1)
    vec = VecNormalize(VecMonitor(DummyVecEnv(
        [lambda: CentralisedTeamEnv(args.preset, **overrides)])), norm_reward=False,
        clip_obs=10.0)
    print(f"team view of orchard {args.preset} {overrides}: observation "
          f"{vec.observation_space.shape}, action {vec.action_space}, masks "
          f"{vec.env_method('action_masks')[0].shape}")
    n_steps = 256 if tiny else 2048
    model = MaskablePPO("MlpPolicy", vec, n_steps=n_steps, batch_size=min(256, n_steps),
                        n_epochs=2 if tiny else 10, learning_rate=3e-4, gamma=0.995,
                        seed=args.seed, device="cpu", verbose=0)
    vec.seed(args.seed)
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    print(f"trained MaskablePPO for {model.num_timesteps} steps in "
          f"{time.perf_counter() - t0:.1f}s")

    vec.training = False  # freeze the observation statistics for evaluation
    seeds = [EVAL_SEED + i for i in range(episodes)]
    print(metric_line("maskable-ppo-team", evaluate(vec, model, seeds)))
    print(metric_line("random-masked", evaluate(vec, None, seeds, np.random.default_rng(0))))
    vec.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
