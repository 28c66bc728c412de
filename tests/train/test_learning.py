"""PPO with a small budget improves the held-out return on a scenario whose default
parameters are clearly poor (impatience far too slow, φ/ψ far too large)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from tests.train.helpers import POOR_BASE, POOR_SCENARIO  # noqa: E402

KW = {"env_id": "timed_tasks_v0", "preset": "thesis-1", "overrides": POOR_SCENARIO,
      "decision_period": 5.0, "base_params": POOR_BASE, "max_factor": 8.0}
EVAL_SEEDS = range(10_000, 10_004)


def _evaluate(model) -> float:
    from alliance_marl.train.tuning_env import ParamTuningEnv

    env = ParamTuningEnv(**KW)
    total = 0.0
    for s in EVAL_SEEDS:
        obs, _ = env.reset(seed=s)
        while True:
            act, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(act)
            total += r
            if term or trunc:
                break
    return total / len(EVAL_SEEDS)


@pytest.mark.slow
def test_ppo_improves_the_evaluated_return():
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from alliance_marl.train.tuning_env import ParamTuningEnv

    vec = VecMonitor(DummyVecEnv([lambda: ParamTuningEnv(**KW)]))
    vec.seed(0)
    model = sb3.PPO("MlpPolicy", vec, policy_kwargs={"net_arch": [32, 32],
                                                     "log_std_init": -0.5},
                    n_steps=128, batch_size=64, n_epochs=10, learning_rate=1e-3,
                    device="cpu", seed=0)
    before = _evaluate(model)
    model.learn(1024)
    after = _evaluate(model)
    # untrained (multipliers ~1): about -6 task-minutes; a good setting reaches about -1.7
    assert after > before + 1.0, (before, after)
    assert np.isfinite(after)
