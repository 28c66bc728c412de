"""One episode: (policy name or object, env id and config, seed) → one metrics row.

Every policy goes through the same loop: ``policy.reset(seed)``, ``env.reset(seed)``,
then ``env.step(policy.act(obs))`` until the episode ends. The policy only sees the
observations. The row holds every key of ``env.unwrapped.metrics()`` plus
``steps`` and ``wall_time`` [s].

The loop lives in :mod:`alliance_marl.policies.rollout` and the env factory in
:mod:`alliance_marl.envs.factory`, where training uses them too; they are re-exported
here under their old names.
"""

from __future__ import annotations

from alliance_marl.envs.factory import DEFAULT_PRESETS, ENV_MODULES, env_module, make_env
from alliance_marl.policies.rollout import make_team_policy, run_episode, run_episodes, write_video

__all__ = ["ENV_MODULES", "DEFAULT_PRESETS", "env_module", "make_env", "make_team_policy",
           "run_episode", "run_episodes", "write_video"]
