"""The TorchRL env over the vector orchard: TorchRL's own spec check, partial resets,
seeds, masks, ALLIANCE through TorchRL against the vector env, and MAPPO's pieces."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from alliance_marl.envs import orchard_v0, timed_tasks_v0  # noqa: E402
from alliance_marl.policies.batched import BatchedTeamPolicy  # noqa: E402
from alliance_marl.train.torchrl_env import (  # noqa: E402
    OrchardTorchRLEnv,
    TeamPolicyActor,
    make_torchrl_env,
    masked_random_policy,
)

# env 0 ends every 2 steps, env 1 every 3: check_env_specs' 3-step rollout resets them
SPEC_PER_ENV = [{"max_time": 0.2}, {"max_time": 0.3}, {}, {}]
BUSY = {"fill_time_mean": 3.0, "fill_time_std": 1.0}
"""Baskets within seconds, so that short episodes have tasks, rewards and varied masks."""


def _leaves_equal(a, b) -> bool:
    ka = set(a.keys(True, True))
    if ka != set(b.keys(True, True)):
        return False
    return all(torch.equal(torch.nan_to_num(a.get(k).float(), nan=-7.0),
                           torch.nan_to_num(b.get(k).float(), nan=-7.0)) for k in ka)


@pytest.mark.parametrize("categorical", [True, False])
def test_check_env_specs_with_partial_resets(categorical):
    env = make_torchrl_env(4, "small", per_env=SPEC_PER_ENV, categorical_actions=categorical)
    check_env_specs(env, seed=0, break_when_any_done="both")
    td = env.rollout(6, break_when_any_done=False)  # rand_action: masked spec
    assert td["next", "done"][0].any() and td["next", "done"][1].any()
    assert not td["next", "done"][2:].any()
    assert not td["next", "agents", "info", "invalid_action"].any()
    assert td["agents", "observation"].shape == (4, 6, 2, env.obs_dim)
    assert td["next", "state"].shape == (4, 6, env.state_dim)
    assert td["next", "agents", "reward"].shape == (4, 6, 2, 1)
    assert td["next", "agents", "done"].shape == (4, 6, 2, 1)
    assert torch.equal(td["next", "agents", "done"].all(-2), td["next", "done"])


def test_check_env_specs_on_the_timed_task_env():
    venv = timed_tasks_v0.vector_env(3, "thesis-1", autoreset_mode="disabled", n_robots=3,
                                     n_tasks=4)
    env = OrchardTorchRLEnv(venv)
    check_env_specs(env, seed=1)
    assert set(env.observation_layout) == {"self", "tasks", "inbox", "time"}


def test_layout_is_the_vector_env_observation_exactly():
    env = make_torchrl_env(3, "small", seed=5)
    td = env.reset()
    venv = orchard_v0.vector_env(3, "small")
    ref, _ = venv.reset(seed=5)
    # the actor side holds each robot's own observation only; global data is at the root
    assert set(td["agents"].keys(True, True)) == {
        "observation", "action_mask", "done", "terminated", "truncated",
        ("info", "invalid_action")}
    assert {"state", "metrics"} <= set(td.keys())
    got = env.unflatten_observation(td)
    assert set(got) == set(ref)
    for k in ref:
        assert got[k].dtype == ref[k].dtype and np.array_equal(got[k], ref[k]), k
    sl = env.observation_layout["self"][0]
    assert np.array_equal(td["agents", "observation"][:, :, sl].numpy(), ref["self"])
    assert np.array_equal(td["state"].numpy(), np.stack([e.state() for e in venv.envs]))
    assert env.obs_dim == env.observation_layout["time"][0].stop


def test_random_masked_rollout_crosses_episode_ends_with_sane_metrics():
    max_time = [4.0, 6.0, 9.0, 30.0]
    env = make_torchrl_env(4, "small", per_env=[{"max_time": t} for t in max_time], seed=2,
                           **BUSY)
    torch.manual_seed(0)
    td = env.rollout(120, masked_random_policy, break_when_any_done=False)
    nxt = td["next"]
    done = nxt["done"].squeeze(-1)
    assert done[:3].any(-1).all() and not done[3].any()  # envs 0-2 ended, 3 did not
    assert not nxt["agents", "info", "invalid_action"].any()
    # the step after an end starts a new episode: time 0 in the root observation
    t_sl = env.observation_layout["time"][0]
    for b, t in zip(*torch.nonzero(done[:, :-1], as_tuple=True), strict=True):
        assert td["agents", "observation"][b, t + 1, 0, t_sl].item() == 0.0
        assert td["state"][b, t + 1, -1].item() == 0.0  # state()'s last entry: time
        for o in range(4):  # a partial reset leaves the other envs as they were
            if o != b and not done[o, t]:
                for k in (("agents", "observation"), "state", ("agents", "action_mask")):
                    assert torch.equal(td[k][o, t + 1], nxt[k][o, t])
        assert nxt["metrics", "sim_time"][b, t].item() == pytest.approx(max_time[b])
        assert nxt["truncated"][b, t].item() or nxt["terminated"][b, t].item()
    m = nxt["metrics"]
    pub, comp = m["tasks_published"][done], m["tasks_completed"][done]
    f_ref = torch.where(pub > 0, 100.0 * comp / pub.clamp(min=1), torch.full_like(pub, 100.0))
    assert torch.allclose(m["F_ratio"][done], f_ref)  # [%]
    assert (m["tasks_completed"][done] <= m["tasks_published"][done]).all()
    assert (m["invalid_actions"][done] == 0).all()
    assert (m["sim_time"][~done] == 0).all()
    for b, e in enumerate(env.venv.envs):  # the current episodes
        mb = e.metrics()
        assert mb["apples_waiting"] + mb["apples_on_board"] + mb["apples_delivered"] + \
            mb["apples_stranded"] == pytest.approx(mb["apples_published"])
        assert mb["tasks_completed_twice"] == 0
        t_now = nxt["agents", "observation"][b, -1, 0, t_sl].item()
        assert mb["sim_time"] == pytest.approx(t_now, abs=1e-4) or done[b, -1]


def test_same_seed_same_rollout():
    def run(env, seed):
        env.set_seed(seed)
        torch.manual_seed(123)
        return env.rollout(40, masked_random_policy, break_when_any_done=False)

    kw = {"per_env": [{"max_time": 1.5}, {"max_time": 2.5}, {}], **BUSY}
    env = make_torchrl_env(3, "small", **kw)
    a, b = run(env, 4), run(env, 4)
    assert a["next", "done"].any()
    assert _leaves_equal(a, b)
    assert _leaves_equal(a, run(make_torchrl_env(3, "small", **kw), 4))  # a new env
    assert not _leaves_equal(a, run(env, 5))
    # set_seed(s): env b's first episode is the single env's with seed s + b
    env.set_seed(9)
    td = env.reset()
    single = orchard_v0.parallel_env("small", max_time=2.5, **BUSY)
    obs, _ = single.reset(seed=9 + 1)
    tasks = env.unflatten_observation(td)["tasks"]
    assert np.array_equal(tasks[1, 0], obs["robot_0"]["tasks"])
    assert np.array_equal(td["state"][1].numpy(), single.state())


def test_actions_outside_the_mask_are_reported():
    env = make_torchrl_env(2, "small", seed=0)
    td = env.reset()
    mask = td["agents", "action_mask"]
    assert not mask[0, 0].all()
    bad = int(torch.nonzero(~mask[0, 0])[0])
    act = torch.zeros((2, env.n_agents), dtype=torch.int64)  # idle is always allowed
    act[0, 0] = bad
    td.set(("agents", "action"), act)
    out = env.step(td)["next"]
    flags = out["agents", "info", "invalid_action"].squeeze(-1)
    assert flags.tolist() == [[True, False], [False, False]]
    assert env.venv.envs[0].metrics()["invalid_actions"] == 1
    # the action spec carries the current masks: rand_action stays inside them
    td = out.clone()
    for _ in range(20):
        td = env.rand_action(td)
        a = td["agents", "action"]
        assert td["agents", "action_mask"].gather(-1, a.unsqueeze(-1)).all()
        td = env.step(td)["next"]
        assert not td["agents", "info", "invalid_action"].any()


def test_alliance_through_torchrl_is_the_vector_env_trajectory():
    B, steps, seed = 3, 600, 21
    per_env = [{"max_time": 25.0}, {"max_time": 35.0}, {"max_time": 50.0}]
    ov = {"loss_prob": 0.2, **BUSY}
    # the vector env's own loop (next_step autoreset), per env: the steps' rewards,
    # next task observations, dones and the metrics of every finished episode
    venv = orchard_v0.vector_env(B, "small", per_env=per_env, **ov)
    pol = BatchedTeamPolicy.from_vector_env("alliance", venv)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    ref = [[] for _ in range(B)]
    ref_metrics = [[] for _ in range(B)]
    env_metrics = ("T_mission", "tasks_completed", "F_ratio", "sim_time")
    calls = 0
    while min(len(r) for r in ref) < steps:
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        obs, rew, term, trunc, infos = venv.step(a)
        calls += 1
        for b in range(B):
            if waiting[b]:
                continue
            ref[b].append((a[b].tolist(), rew[b].tolist(), obs["tasks"][b].copy(),
                           bool(term[b] or trunc[b])))
            if infos.get("_metrics", np.zeros(B, bool))[b]:
                ref_metrics[b].append([float(infos["metrics"][k][b])
                                       for k in env_metrics])
    # the same through TorchRL's rollout (partial resets through "_reset")
    env = make_torchrl_env(B, "small", per_env=per_env, seed=seed, episode_metrics=env_metrics,
                           **ov)
    pol2 = BatchedTeamPolicy.from_vector_env("alliance", env.venv)
    pol2.reset(seed=seed)
    td = env.rollout(steps, TeamPolicyActor(pol2, env), break_when_any_done=False)
    nxt = td["next"]
    ends = 0
    for b in range(B):
        done = nxt["done"][b].squeeze(-1)
        ends += int(done.sum())
        for t in range(steps):
            a, r, o, d = ref[b][t]
            assert td["agents", "action"][b, t].tolist() == a, (b, t)
            assert nxt["agents", "reward"][b, t].squeeze(-1).tolist() == \
                pytest.approx(r, rel=1e-6), (b, t)
            step_obs = env.unflatten_observation(nxt[b, t].unsqueeze(0))
            assert np.array_equal(step_obs["tasks"][0], o), (b, t)
            assert bool(done[t]) == d, (b, t)
        got_m = [[nxt["metrics", k][b, t].item() for k in env_metrics]
                 for t in torch.nonzero(done).flatten().tolist()]
        assert len(got_m) >= 1
        assert np.allclose(got_m, ref_metrics[b][:len(got_m)], rtol=1e-6, equal_nan=True)
    assert ends >= B + 1  # every env ended at least once, env 0 twice: partial resets
    assert nxt["metrics", "tasks_completed"].sum() > 0  # ALLIANCE did some work


@pytest.mark.filterwarnings("ignore:The env passed to Collector:FutureWarning")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_mappo_pieces_run_on_a_collector():
    from tensordict.nn import TensorDictModule, TensorDictSequential
    try:
        from torchrl.collectors import Collector
    except ImportError:  # TorchRL < 0.15
        from torchrl.collectors import SyncDataCollector as Collector
    from torchrl.modules import MLP, MaskedCategorical, MultiAgentMLP, ProbabilisticActor
    from torchrl.objectives import ClipPPOLoss

    torch.manual_seed(0)
    env = make_torchrl_env(4, "small", max_time=2.0, seed=0, **BUSY)
    R, D, S = env.n_agents, env.obs_dim, env.state_dim
    net = MultiAgentMLP(n_agent_inputs=D, n_agent_outputs=env.n_targets, n_agents=R,
                        centralised=False, share_params=True, num_cells=[32])
    actor = ProbabilisticActor(
        TensorDictModule(net, [("agents", "observation")], [("agents", "logits")]),
        in_keys={"logits": ("agents", "logits"), "mask": ("agents", "action_mask")},
        out_keys=[("agents", "action")], distribution_class=MaskedCategorical,
        return_log_prob=True)
    critic = TensorDictSequential(
        TensorDictModule(MLP(in_features=S, out_features=1, num_cells=[32]), ["state"],
                         ["state_value"]),
        TensorDictModule(lambda v: v.unsqueeze(-2).expand(*v.shape[:-1], R, 1),
                         ["state_value"], [("agents", "state_value")]))
    loss = ClipPPOLoss(actor, critic)
    loss.set_keys(reward=("agents", "reward"), action=("agents", "action"),
                  sample_log_prob=("agents", "action_log_prob"),
                  value=("agents", "state_value"), done=("agents", "done"),
                  terminated=("agents", "terminated"))
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)
    collector = Collector(env, actor, frames_per_batch=4 * 30, total_frames=4 * 60)
    n = 0
    for batch in collector:
        assert batch.shape == (4, 30)
        assert batch["next", "done"].any()  # episodes of 20 steps
        assert not batch["next", "agents", "info", "invalid_action"].any()
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        assert batch["advantage"].shape == (4, 30, R, 1)
        out = loss(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        total.backward()
        assert all(p.grad is not None for p in net.parameters())
        n += 1
    collector.shutdown()
    assert n == 2


def test_input_errors():
    with pytest.raises(ValueError, match="action_mode='velocity'"):
        OrchardTorchRLEnv(orchard_v0.vector_env(2, "small", action_mode="velocity",
                                                autoreset_mode="disabled"))
    with pytest.raises(ValueError, match="autoreset_mode='disabled'"):
        OrchardTorchRLEnv(orchard_v0.vector_env(2, "small"))
    with pytest.raises(TypeError, match="MultiAgentVectorEnv"):
        OrchardTorchRLEnv(orchard_v0.parallel_env("small"))
    with pytest.raises(ValueError, match="env 1: state"):
        make_torchrl_env(2, "small", per_env=[{}, {"baskets_per_picker": 3}])
    make_torchrl_env(2, "small", per_env=[{}, {"baskets_per_picker": 3}], with_state=False)
    env = make_torchrl_env(2, "small", episode_metrics=("F_ratio", "nonsense"))
    with pytest.raises(ValueError, match="nonsense"):
        env.reset()
    env = make_torchrl_env(2, "small", max_time=0.1, seed=0)
    td = env.rand_step(env.reset())
    assert td["next", "done"].all()
    with pytest.raises(RuntimeError, match="ended"):
        env.step(td["next"].clone().set(("agents", "action"), td["agents", "action"]))
