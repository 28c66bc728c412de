"""RLlib PPO on the orchard through RLlib's PettingZoo wrapper.

``ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv`` wraps the orchard
``parallel_env`` unmodified as an RLlib ``MultiAgentEnv``. RLlib's default PPO
module needs flat observations, so RLlib's own ``FlattenObservations`` connector
flattens each robot's ``Dict`` observation (its ``action_mask`` included, as input
features); one policy (``"shared"``) acts for every robot from its own observation.

Training does not mask actions: a masked-out target is treated as idle by the env
and counted in its ``invalid_actions`` metric. The evaluation applies the masks: it
runs the trained module greedily on the plain ParallelEnv, taking the best allowed
target per robot, on the held-out seeds (10000, 10001, ...), beside a random masked
policy, and prints a METRICS line for each (``examples/_common.py``).

Needs the ``rllib`` extra (``pip install '.[rllib]'``: ``ray[rllib]``, which pins
gymnasium 1.2.2).

Run::

    python examples/rllib_pettingzoo.py          # small orchard, 10 iterations (minutes)
    python examples/rllib_pettingzoo.py --tiny   # 1 iteration of 200 env steps (CI)
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np
from _common import EVAL_SEED, is_tiny, metric_line, parser

from alliance_marl.envs import orchard_v0

ENV_NAME = "alliance_marl_orchard"
POLICY = "shared"


def make_env(config: dict):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(orchard_v0.parallel_env(config["preset"],
                                                         **config["overrides"]))


def flatten_connector(env=None, spaces=None, device=None):
    from ray.rllib.connectors.env_to_module import FlattenObservations

    return FlattenObservations(multi_agent=True)


def evaluate(module, preset: str, overrides: dict, seeds: list[int],
             rng: np.random.Generator | None = None) -> list:
    """Greedy masked actions of ``module`` (or random allowed targets when ``module``
    is None) on the plain ParallelEnv; metrics and team return per seed."""
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.numpy import flatten_inputs_to_1d_tensor
    from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space

    rows = []
    for s in seeds:
        env = orchard_v0.parallel_env(preset, **overrides)
        struct = get_base_struct_from_space(env.observation_space("robot_0"))
        obs, _ = env.reset(seed=s)
        ret = 0.0
        while env.agents:
            agents = list(env.agents)
            masks = np.stack([obs[a]["action_mask"] for a in agents]).astype(bool)
            if module is None:
                act = [int(rng.choice(np.flatnonzero(m))) for m in masks]
            else:
                flat = np.stack([flatten_inputs_to_1d_tensor(obs[a], struct, batch_axis=False)
                                 for a in agents]).astype(np.float32)
                with torch.no_grad():
                    out = module.forward_inference({Columns.OBS: torch.from_numpy(flat)})
                logits = out[Columns.ACTION_DIST_INPUTS].numpy()
                act = np.where(masks, logits, -np.inf).argmax(axis=1).tolist()
            obs, rew, *_ = env.step(dict(zip(agents, act, strict=True)))
            ret += rew["robot_0"]  # team-shared reward
        rows.append({**env.unwrapped.metrics(), "return": ret})
        env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--preset", default="small", help="orchard preset (default: small)")
    p.add_argument("--iterations", type=int, default=None, help="PPO training iterations")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=0, help="training seed (below 10000)")
    args = p.parse_args(argv)
    tiny = is_tiny(args)
    iterations = args.iterations or (1 if tiny else 10)
    episodes = args.episodes or (1 if tiny else 3)
    batch = 200 if tiny else 2000
    overrides = {"max_time": 150.0} if tiny else {}
    env_config = {"preset": args.preset, "overrides": overrides}

    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    import ray
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    torch.set_num_threads(1)  # tiny networks: more threads only contend for the cores
    register_env(ENV_NAME, make_env)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        config = (PPOConfig()
                  .environment(ENV_NAME, env_config=env_config)
                  .env_runners(num_env_runners=0, env_to_module_connector=flatten_connector)
                  .multi_agent(policies={POLICY},
                               policy_mapping_fn=lambda agent_id, *a, **k: POLICY)
                  .training(train_batch_size_per_learner=batch,
                            minibatch_size=min(batch, 500), num_epochs=1 if tiny else 5,
                            gamma=0.99, lr=3e-4)
                  .learners(num_learners=0)
                  .debugging(seed=args.seed))
        algo = config.build_algo()
    print(f"RLlib PPO on ParallelPettingZooEnv(orchard {args.preset} {overrides}), "
          f"policy {POLICY!r} for every robot, FlattenObservations")
    t0 = time.perf_counter()
    for it in range(iterations):
        res = algo.train()
        er = res.get("env_runners", {})
        ret = er.get("episode_return_mean", float("nan"))
        # RLlib's multi-agent episode return sums every robot's (shared) reward
        ret_s = "no episode ended yet" if ret != ret else f"{ret:.3f} (summed over robots)"
        print(f"iteration {it + 1}: env steps "
              f"{int(er.get('num_env_steps_sampled_lifetime', 0))}, episode return {ret_s}")
    print(f"trained RLlib PPO for {iterations} iterations in {time.perf_counter() - t0:.1f}s")
    module = algo.get_module(POLICY)
    seeds = [EVAL_SEED + i for i in range(episodes)]
    print(metric_line("rllib-ppo", evaluate(module, args.preset, overrides, seeds)))
    print(metric_line("random-masked", evaluate(None, args.preset, overrides, seeds,
                                                np.random.default_rng(0))))
    algo.stop()
    ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
