"""The SB3 VecEnv over a vector env: slot layout, episode ends, masks, SB3 training."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from alliance_marl.envs import orchard_v0  # noqa: E402
from alliance_marl.train.sb3_vector import VectorSlotsVecEnv, make_slots_vec_env  # noqa: E402


def test_slots_are_robots_of_worlds_and_episode_ends_reach_every_slot():
    venv = make_slots_vec_env(3, "small", max_time=4.0)
    assert venv.num_envs == 3 * 2
    venv.seed(10)
    obs = venv.reset()
    inner = venv.venv
    assert np.array_equal(obs["tasks"][2 * 2 + 1], inner._last["tasks"][2, 1])
    assert np.array_equal(venv.action_masks()[3], inner._last["action_mask"][1, 1] == 1)
    zero = np.zeros(6, dtype=np.int64)
    for t in range(40):
        obs, rew, done, infos = venv.step(zero)
        if t < 39:
            assert not done.any()
    assert done.all() and rew.shape == (6,)
    for d in infos:
        assert d["TimeLimit.truncated"] is True
        assert d["terminal_observation"]["time"][0] == pytest.approx(4.0)
        assert d["episode_metrics"]["sim_time"] == pytest.approx(4.0)
        assert set(d["terminal_observation"]) == set(venv.observation_space.spaces)
        assert d["terminal_observation"]["self"].shape == venv.observation_space["self"].shape
    assert obs["time"][0, 0] == 0.0  # already reset (SB3's same-step convention)


def test_seeded_reset_is_deterministic_and_checks_inputs():
    a, b = make_slots_vec_env(2, "small"), make_slots_vec_env(2, "small")
    a.seed(3)
    b.seed(3)
    oa, ob = a.reset(), b.reset()
    rng = np.random.default_rng(0)
    for _ in range(300):
        m = a.action_masks()
        act = np.array([rng.choice(np.flatnonzero(r)) for r in m])
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert np.array_equal(ra, rb) and all(np.array_equal(oa[k], ob[k]) for k in oa)
    with pytest.raises(ValueError, match="same_step"):
        VectorSlotsVecEnv(orchard_v0.vector_env(2, "small"))
    with pytest.raises(ValueError, match="fields"):
        make_slots_vec_env(1, "small", fields=["action_mask"])
    with pytest.raises(ValueError, match=r"expected \(4,\)"):
        a.step(np.zeros(3, dtype=int))


def test_maskable_ppo_trains_on_the_slots_and_never_leaves_the_masks():
    from sb3_contrib import MaskablePPO

    venv = make_slots_vec_env(4, "small", max_time=30.0, fields=["self", "tasks", "bases"])
    model = MaskablePPO("MultiInputPolicy", venv, n_steps=64, batch_size=128, n_epochs=1,
                        seed=0, verbose=0)
    invalid = []

    from stable_baselines3.common.callbacks import BaseCallback

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            invalid.extend(bool(i.get("invalid_action")) for i in self.locals["infos"])
            return True

    model.learn(64 * 8 * 2, callback=Count())
    assert len(invalid) >= 64 * 8 and not any(invalid)
    acts, _ = model.predict(venv.reset(), action_masks=venv.action_masks())
    assert acts.shape == (8,)
