"""The PettingZoo → SB3 VecEnv adapter: slots, episode ends, seeding, attributes,
subprocesses, masks for MaskablePPO."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from alliance_marl.train.vec_adapter import PettingZooVecEnv, iter_slots  # noqa: E402
from tests.train.helpers import TINY_TIMED, CountingEnv, tuning_kwargs  # noqa: E402


def _vec(n=2, mode="dummy", **kw):
    return PettingZooVecEnv([lambda: CountingEnv(**kw) for _ in range(n)], mode=mode)


def test_slot_order_is_copy_major_then_agents():
    vec = _vec(2)
    obs = vec.reset()
    assert vec.num_envs == 6
    assert obs.shape == (6, 4)
    assert obs[:, 0].tolist() == [0, 1, 2, 0, 1, 2]  # agent index within each copy
    assert iter_slots(2, vec.possible_agents)[4] == (1, "a1")
    assert vec.slot(1, "a1") == 4 and vec.slot_owner(4) == (1, "a1")
    _, rew, _, _ = vec.step(np.array([0, 1, 2, 1, 1, 1]))
    assert rew.tolist() == [0, 2, 4, 1, 2, 3]
    # a dict keyed by agent is split per slot: each slot sees its own action
    assert vec.get_attr("last_actions") == [0, 1, 2, 1, 1, 1]
    vec.close()


@pytest.mark.parametrize("terminate", [True, False])
def test_termination_versus_truncation(terminate):
    vec = _vec(1, horizon=2, terminate=terminate)
    vec.reset()
    _, _, done, infos = vec.step(np.zeros(3, dtype=int))
    assert not done.any() and "terminal_observation" not in infos[0]
    obs, _, done, infos = vec.step(np.zeros(3, dtype=int))
    assert done.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is (not terminate)
        term_obs = info["terminal_observation"]
        assert term_obs[0] == i and term_obs[1] == 2  # last obs of the episode
    assert obs[:, 1].tolist() == [0, 0, 0]  # first obs of the next episode
    assert obs[:, 2].tolist() == [2, 2, 2]
    vec.close()


def test_seeding_is_reproducible_and_per_copy():
    def draws(seed):
        vec = _vec(2)
        vec.seed(seed)
        first = vec.reset()[:, 3].tolist()
        seen = [list(x) for x in vec.get_attr("resets_seen", indices=[0, 3])]
        later = []
        for _ in range(6):  # crosses two episode ends (horizon 3)
            o, *_ = vec.step(np.zeros(6, dtype=int))
            later.append(o[:, 3].tolist())
        seen_after = [list(x) for x in vec.get_attr("resets_seen", indices=[0, 3])]
        vec.close()
        return first, seen, later, seen_after

    a, b, c = draws(11), draws(11), draws(12)
    assert a == b
    assert a[1] == [[11], [12]]  # copy c is seeded with seed + c at its first reset
    assert a[3] == [[11, None, None], [12, None, None]]  # later resets: unseeded
    assert a[3] == [[11, None, None], [12, None, None]]  # later resets: unseeded
    assert a[0] != c[0]


def test_env_method_get_set_has_attr():
    vec = _vec(2)
    vec.reset()
    assert vec.get_attr("custom") == ["hello"] * 6
    vec.set_attr("custom", "bye", indices=[4])
    assert vec.get_attr("custom") == ["hello"] * 3 + ["bye"] * 3  # per copy
    assert vec.env_method("per_agent", 7, indices=[1, 5]) == [(1, 7), (2, 7)]
    assert vec.env_method("whole") == [0] * 6
    assert vec.has_attr("per_agent") and not vec.has_attr("nope")
    assert not vec.has_attr("action_masks")
    vec.close()


def test_action_masks_reach_sb3_contrib():
    pytest.importorskip("sb3_contrib")
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported
    from stable_baselines3.common.vec_env import VecMonitor

    vec = VecMonitor(_vec(2, masked=True))
    vec.reset()
    assert is_masking_supported(vec)
    masks = get_action_masks(vec)
    assert masks.shape == (6, 3)
    assert masks[:, 2].tolist() == [True, False, True, True, False, True]
    vec.close()


def test_subprocess_mode_matches_dummy_mode():
    def run(mode):
        vec = _vec(2, mode=mode, horizon=2, terminate=False)
        vec.seed(3)
        out = [vec.reset()]
        infos = []
        for k in range(4):
            o, r, d, inf = vec.step(np.full(6, k % 3))
            out.append(o)
            infos.append([(i.get("TimeLimit.truncated"), i.get("t")) for i in inf])
        attr = vec.get_attr("custom")
        vec.close()
        return np.stack(out), infos, attr

    d = run("dummy")
    s = run("subproc")
    np.testing.assert_array_equal(d[0], s[0])
    assert d[1] == s[1] and d[2] == s[2]


def test_subprocess_errors_surface_in_parent():
    vec = PettingZooVecEnv([lambda: CountingEnv()], mode="subproc")
    vec.reset()
    with pytest.raises(AttributeError):
        vec.env_method("does_not_exist")
    vec.close()


def test_agents_leaving_early_is_an_error():
    class Leaving(CountingEnv):
        def step(self, actions):
            out = super().step(actions)
            if self.t == 1:
                self.agents = self.agents[:1]
            return out

    vec = PettingZooVecEnv([lambda: Leaving(horizon=5)])
    vec.reset()
    with pytest.raises(RuntimeError, match="agents must"):
        vec.step(np.zeros(3, dtype=int))


def test_robot_tuning_env_under_adapter_and_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from alliance_marl.train.tuning_env import RobotParamTuningEnv

    vec = VecMonitor(PettingZooVecEnv([lambda: RobotParamTuningEnv(**tuning_kwargs())] * 2,
                                      mode="subproc"))
    vec.seed(0)
    model = PPO("MlpPolicy", vec, n_steps=16, batch_size=32, n_epochs=1, device="cpu", seed=0)
    model.learn(64)
    assert model.num_timesteps >= 64
    vec.close()


def test_team_tuning_env_under_sb3_subprocvecenv():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from alliance_marl.train.tuning_env import ParamTuningEnv

    vec = SubprocVecEnv([lambda: ParamTuningEnv(**tuning_kwargs())] * 2)
    vec.seed(4)
    obs = vec.reset()
    assert obs.shape[0] == 2
    for _ in range(30):
        obs, r, d, infos = vec.step(np.zeros((2, 4), dtype=np.float32))
        for i, info in enumerate(infos):
            if d[i]:
                assert info["TimeLimit.truncated"] is False
                assert "terminal_observation" in info
    vec.close()


def test_marl_env_masks_and_maskable_ppo():
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecMonitor

    from alliance_marl.train.marl_env import MarlEnv

    vec = VecMonitor(PettingZooVecEnv([lambda: MarlEnv("timed_tasks_v0", "thesis-1",
                                                       TINY_TIMED, action_repeat=2)]))
    vec.seed(0)
    obs = vec.reset()
    masks = vec.env_method("action_masks")
    assert len(masks) == 2 and masks[0].dtype == bool and masks[0][0]
    assert vec.observation_space.contains(obs[0])
    model = MaskablePPO("MlpPolicy", vec, n_steps=32, batch_size=32, n_epochs=1,
                        device="cpu", seed=0)
    model.learn(64)
    vec.close()


def test_subprocess_env_construction_error_surfaces():
    def broken():
        raise ValueError("cannot build this env")

    with pytest.raises(ValueError, match="cannot build"):
        PettingZooVecEnv([broken], mode="subproc")
