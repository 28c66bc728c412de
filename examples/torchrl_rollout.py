"""TorchRL's PettingZooWrapper around the orchard: ALLIANCE and a random masked policy.

The orchard ``parallel_env`` goes into ``torchrl.envs.libs.pettingzoo.PettingZooWrapper``
unmodified. The wrapper groups ``robot_0 .. robot_{n-1}`` into one group ``"robot"``,
turns each robot's ``Dict`` observation into a nested tensordict
(``("robot", "observation", "self")``, ``..."tasks"``, ...), moves the observation's
``action_mask`` to ``("robot", "action_mask")`` and applies it to the action spec, so
``env.rand_action`` samples only allowed targets.

Two policies run on the same held-out seeds through the wrapper:

- ``alliance``: the package's registered ALLIANCE (``make_policy("alliance", env)``),
  driven as in :func:`alliance_marl.eval.runner.run_episode` (``policy.reset(seed)``,
  ``env.reset(seed)``, then one ``policy.act`` per step); each robot's controller gets
  its own observation back from the tensordict. The script checks that every episode
  gives exactly the metrics of ``run_episode`` without TorchRL (exit 1 otherwise).
- ``random-masked``: ``env.rand_action`` (uniform over each robot's allowed targets,
  seeded through ``torch.manual_seed``).

What to know (found in torchrl 0.15's ``envs/libs/pettingzoo.py``):

- The rewards are per robot, shape ``(n_robots, 1)``; the orchard's reward is
  team-shared, so every robot carries the same team value: the team return is one
  robot's column (summing over robots would count it ``n_robots`` times).
- A failed or not yet joined robot stays in ``agents`` (the orchard's Flatland
  pattern), so the wrapper needs no ``use_mask=True``: its ``"mask"`` (alive agents)
  would be all true until the last step and all false on it, because the orchard
  empties ``agents`` when the episode ends. Use the action mask and the ``self``
  status column (``alliance_marl.envs.obs_layout.S_STATUS``) to see failures.
- The wrapper builds its info spec from the first ``reset()``'s infos, which are
  empty in the orchard, so the step infos (``reward_terms``, ``faults``) are dropped;
  read ``env.unwrapped.metrics()`` of the wrapped env instead (as here).
- It warns that it is tested with PettingZoo 1.24.3; the package pins 1.27, which
  works here.

Run::

    python examples/torchrl_rollout.py            # default orchard, 2 seeds, one robot fails
    python examples/torchrl_rollout.py --tiny     # small orchard, 1 short episode (CI)
"""

from __future__ import annotations

import math
import sys
import time
import warnings

import numpy as np
import torch
from _common import EVAL_SEED, is_tiny, metric_line, parser
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

from alliance_marl.envs import orchard_v0
from alliance_marl.eval.runner import run_episode
from alliance_marl.policies.registry import make_policy


class TeamPolicyModule:
    """A package team policy as a TorchRL policy: tensordict in, ``("robot",
    "action")`` set. Each robot gets back its own observation dict (numpy), with its
    action mask, as the PettingZoo env would give it."""

    def __init__(self, policy, agents: list[str], group: str = "robot") -> None:
        self.policy, self.agents, self.group = policy, list(agents), group

    def __call__(self, td):
        g = td.get(self.group)
        obs_td = g.get("observation")
        mask = g.get("action_mask").numpy().astype(np.int8)
        obs = {a: {**{k: obs_td.get(k)[i].numpy() for k in obs_td.keys()},
                   "action_mask": mask[i]}
               for i, a in enumerate(self.agents)}
        acts = self.policy.act(obs)
        td.set((self.group, "action"),
               torch.tensor([int(acts.get(a, 0)) for a in self.agents], dtype=torch.int64))
        return td


def run(env, raw, policy, seed: int, max_steps: int) -> dict:
    """One episode through the TorchRL wrapper; the wrapped env's metrics + return."""
    if policy is None:
        torch.manual_seed(seed)
        act = env.rand_action
    else:
        policy.policy.reset(seed=seed)
        act = policy
    td = env.reset(seed=seed)
    ret, steps = 0.0, 0
    while steps < max_steps:
        td = env.step(act(td))
        steps += 1
        ret += float(td.get(("next", "robot", "reward"))[0, 0])  # team-shared: one robot's
        if bool(td.get(("next", "done"))):
            break
        td = env.step_mdp(td)
    row = dict(raw.unwrapped.metrics())
    row["return"], row["steps"] = ret, steps
    return row


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--preset", default=None, help="orchard preset (default: default)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per policy")
    args = p.parse_args(argv)
    tiny = is_tiny(args)
    preset = args.preset or ("small" if tiny else "default")
    episodes = args.episodes or (1 if tiny else 2)
    overrides = ({"max_time": 150.0, "faults": [{"kind": "fail", "robot": 1, "at": 90.0}]}
                 if tiny else {"loss_prob": 0.3,
                               "faults": [{"kind": "fail", "robot": 1, "at": 300.0}]})
    torch.set_num_threads(1)
    raw = orchard_v0.parallel_env(preset, **overrides)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        env = PettingZooWrapper(env=raw)
    agents = env.group_map["robot"]
    print(f"orchard {preset} {overrides} through TorchRL PettingZooWrapper: "
          f"group_map={{'robot': {agents}}}, action spec "
          f"{tuple(env.full_action_spec['robot', 'action'].shape)}, action_mask "
          f"{tuple(env.full_observation_spec['robot', 'action_mask'].shape)}")
    max_steps = int(math.ceil(raw.config.max_time / raw.config.dt)) + 1
    seeds = [EVAL_SEED + i for i in range(episodes)]
    ok = True
    for label in ("alliance", "random-masked"):
        pol = (TeamPolicyModule(make_policy("alliance", raw), agents)
               if label == "alliance" else None)
        t0 = time.perf_counter()
        rows = [run(env, raw, pol, s, max_steps) for s in seeds]
        wall = time.perf_counter() - t0
        print(metric_line(label, rows) + f" wall={wall:.1f}s")
        if label == "alliance":  # the same episodes without TorchRL
            for s, row in zip(seeds, rows, strict=True):
                ref = run_episode("alliance", "orchard_v0", preset, seed=s, overrides=overrides)
                same = all(_same(row[k], ref[k]) for k in ("F_ratio", "T_mission",
                                                           "tasks_completed", "distance_total",
                                                           "messages_sent"))
                same = same and row["steps"] == ref["steps"]
                ok &= same
                print(f"alliance seed {s}: TorchRL episode equals run_episode: {same}")
    env.close()
    return 0 if ok else 1


def _same(a, b) -> bool:
    a, b = float(a), float(b)
    return (math.isnan(a) and math.isnan(b)) or a == b


if __name__ == "__main__":
    sys.exit(main())
