"""MAPPO / IPPO on events: decisions, features, the set network, semi-Markov GAE, and a
tiny end-to-end run of each algorithm (curve, checkpoint through the registry, who
sees the state)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from alliance_marl.envs import obs_layout as L
from alliance_marl.envs import orchard_v0
from alliance_marl.envs.config import ConfigError
from alliance_marl.train.events import RobotEvents, team_layout

BUSY = {"fill_time_mean": 3.0, "fill_time_std": 1.0}
"""Baskets within seconds, so that short runs have tasks and decisions."""


def _rollout(B=3, steps=400, seed=0, preset="small", **ov):
    venv = orchard_v0.vector_env(num_envs=B, preset=preset, **{**BUSY, **ov})
    team = RobotEvents(team_layout(venv.envs[0]), B)
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        deciding = team.observe(obs, venv.episode_start)
        yield venv, team, obs, deciding
        if deciding.any():
            b, i = np.nonzero(deciding)
            f = team.features(obs, b, i)
            choice = np.array([rng.choice(np.flatnonzero(m)) for m in f["mask"]])
            team.choose(obs, b, i, choice)
        obs, *_ = venv.step(team.actions(obs))


def test_decisions_only_with_a_choice_and_holds_follow_the_task():
    n_dec = n_steps = 0
    for _venv, team, obs, deciding in _rollout():
        allowed = (obs["action_mask"] > 0).sum(-1)
        assert np.all(allowed[deciding] >= 2)
        active = obs["self"][..., L.S_STATUS] == L.STATUS_ACTIVE
        assert not np.any(deciding & ~active)
        # a held task is sent as the slot that holds its id now
        acts = team.actions(obs)
        for b, i in zip(*np.nonzero(team.hold_kind == 1), strict=True):
            a = acts[b, i]
            if a:
                assert obs["tasks"][b, i, a - 1, L.T_ID] == team.hold_ref[b, i]
        assert np.all(obs["action_mask"][np.arange(3)[:, None], np.arange(acts.shape[1]),
                                         acts] > 0)
        n_dec += int(deciding.sum())
        n_steps += deciding.size
    assert 0 < n_dec < 0.2 * n_steps  # most robot-steps cost no decision


class _FirstAllowed:
    """An actor that takes each row's first allowed target and logs its calls' sizes."""

    def __init__(self):
        self.calls = []

    def act(self, feats, rng):
        self.calls.append(len(feats["mask"]))
        a = feats["mask"].argmax(-1)
        return a, -np.arange(len(a), dtype=np.float32)


def test_decide_by_env_runs_the_actor_env_by_env_with_the_same_result():
    B = 3
    venv = orchard_v0.vector_env(num_envs=B, preset="small", **BUSY)
    teams = [RobotEvents(team_layout(venv.envs[0]), B) for _ in range(2)]
    actors = [_FirstAllowed(), _FirstAllowed()]
    obs, _ = venv.reset(seed=4)
    n_multi = 0
    for _ in range(300):
        (a0, d0), (a1, d1) = (t.decide(obs, ac, venv.episode_start, by_env=e)
                              for t, ac, e in zip(teams, actors, (False, True), strict=True))
        assert np.array_equal(a0, a1)
        assert (d0 is None) == (d1 is None)
        if d0 is not None:
            envs = np.unique(d0[0])
            n_multi += len(envs) > 1
            assert actors[1].calls[-len(envs):] == [int((d0[0] == e).sum()) for e in envs]
            for x, y in zip(d0[:2] + d0[3:4], d1[:2] + d1[3:4], strict=True):
                assert np.array_equal(x, y)
            for k in d0[2]:
                assert np.array_equal(d0[2][k], d1[2][k]), k
        obs, *_ = venv.step(a0)
    assert n_multi > 0  # some steps had deciders in several envs
    assert sum(actors[1].calls) == sum(actors[0].calls)
    assert len(actors[1].calls) > len(actors[0].calls)
    with pytest.raises(ValueError, match="by_env=True .* no rng"):
        teams[1].decide(obs, actors[1], rng=np.random.default_rng(0), by_env=True)


def test_features_are_decentralised():
    """Robot i's features do not change when its teammates' observations do."""
    *_, (_venv, team, obs, _deciding) = _rollout(steps=300)
    b, i = np.zeros(1, int), np.zeros(1, int)
    ref = team.features(obs, b, i)
    other = {k: v.copy() for k, v in obs.items()}
    for k in ("self", "tasks", "bases", "inbox", "action_mask"):
        other[k][0, 1:] = np.random.default_rng(1).random(other[k][0, 1:].shape) * 9
    got = team.features(other, b, i)
    for k in ref:
        assert np.array_equal(ref[k], got[k]), k


def test_set_network_numpy_matches_torch_and_ignores_slot_order():
    torch = pytest.importorskip("torch")
    from alliance_marl.train.events import N_BASE_F, N_SELF_F, N_TASK_F
    from alliance_marl.train.mappo import actor_arrays
    from alliance_marl.train.set_nets import SetActorNumpy, make_set_net

    torch.manual_seed(0)
    net = make_set_net(N_SELF_F, N_TASK_F, N_BASE_F, 16, "policy")
    for p in net.parameters():  # away from the near-zero output init
        p.data.normal_(0, 0.5)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(5, N_SELF_F)).astype(np.float32)
    t = rng.normal(size=(5, 7, N_TASK_F)).astype(np.float32)
    t[..., 0] = rng.random((5, 7)) < 0.7
    bs = rng.normal(size=(5, 2, N_BASE_F)).astype(np.float32)
    with torch.no_grad():
        want = net(torch.from_numpy(s), torch.from_numpy(t), torch.from_numpy(bs)).numpy()
    np_actor = SetActorNumpy(actor_arrays(net))
    got = np_actor.logits(s, t, bs)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    perm = rng.permutation(7)
    got_p = np_actor.logits(s, t[:, perm], bs)
    np.testing.assert_allclose(got_p[:, 1:8], got[:, 1:8][:, perm], atol=1e-5)
    np.testing.assert_allclose(got_p[:, [0, 8, 9]], got[:, [0, 8, 9]], atol=1e-5)
    mask = np.ones((5, 10), bool)
    mask[:, 1:4] = False
    a, logp = np_actor.act({"self": s, "tasks": t, "bases": bs, "mask": mask},
                           np.random.default_rng(0))
    assert np.all(mask[np.arange(5), a]) and np.all(logp <= 0)


def test_semi_markov_gae_matches_a_direct_computation():
    pytest.importorskip("torchrl")
    from alliance_marl.train.mappo import gae_batch

    rng = np.random.default_rng(0)
    n = 40
    traj = rng.integers(0, 4, n)
    seq = np.zeros(n, int)
    for k in range(4):
        idx = np.flatnonzero(traj == k)
        s = np.arange(len(idx))
        s[len(s) // 2:] += 1  # a gap: the chain is cut there
        seq[idx] = s
    batch = {"traj": traj, "seq": seq, "reward": rng.normal(size=n).astype(np.float32),
             "gamma": rng.uniform(0.5, 1.0, n).astype(np.float32),
             "terminated": rng.random(n) < 0.1}
    v = rng.normal(size=n).astype(np.float32)
    nv = rng.normal(size=n).astype(np.float32)
    lam = 0.9
    adv, tgt = gae_batch(batch, v, nv, lam)
    want = np.zeros(n)
    for k in range(4):
        idx = np.flatnonzero(traj == k)
        idx = idx[np.argsort(seq[idx])]
        nxt = 0.0
        for pos in range(len(idx) - 1, -1, -1):
            j = idx[pos]
            term = batch["terminated"][j]
            chained = pos + 1 < len(idx) and seq[idx[pos + 1]] == seq[j] + 1 and not term
            g = batch["gamma"][j]
            delta = batch["reward"][j] + (0.0 if term else g * nv[j]) - v[j]
            nxt = delta + (g * lam * nxt if chained else 0.0)
            want[j] = nxt
    np.testing.assert_allclose(adv, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(tgt, want + v, rtol=1e-5, atol=1e-5)


def test_config_errors_name_the_field():
    from alliance_marl.train.mappo import MappoConfig

    with pytest.raises(ConfigError, match="lr"):
        MappoConfig(lr=-1.0)
    with pytest.raises(ConfigError, match="algo"):
        MappoConfig(algo="qmix")
    with pytest.raises(ConfigError, match="num_envs"):
        MappoConfig(num_envs=0)
    with pytest.raises(ConfigError, match="action_mode"):
        MappoConfig(overrides={"action_mode": "velocity"})


TINY = {"preset": "small", "overrides": {**BUSY, "max_time": 60.0}, "num_envs": 4,
        "rollout_steps": 150, "total_env_steps": 1800, "minibatch": 32, "epochs": 2,
        "eval_every": 2, "eval_seeds": 2}


@pytest.fixture(scope="module", params=["mappo", "ippo"])
def trained(request, tmp_path_factory):
    pytest.importorskip("torchrl")
    from alliance_marl.train.mappo import MappoConfig, train_mappo

    out = str(tmp_path_factory.mktemp(request.param) / request.param)
    res = train_mappo(MappoConfig(algo=request.param, **TINY), out, log=None)
    return request.param, out, res


def test_tiny_run_writes_a_curve_and_a_checkpoint(trained):
    algo, out, res = trained
    assert res["env_steps"] >= TINY["total_env_steps"] and res["samples"] > 0
    with open(res["curve_csv"]) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == res["iterations"] >= 3
    assert all(int(r["env_steps"]) > 0 for r in rows)
    vals = [float(r["val_T_task_mean"]) for r in rows if r.get("val_T_task_mean")]
    assert vals and all(v == v for v in vals)
    # the reference policies, on the same validation seeds, for the plot's lines
    assert float(rows[0]["ref_alliance_T_task_mean"]) > 0
    assert float(rows[0]["ref_greedy_T_task_mean"]) > 0
    from alliance_marl.train.checkpoint import load_checkpoint

    ck = load_checkpoint(res["checkpoint"], kind=algo)
    assert ck.algo == "set_ppo" and ck.meta["training"]["env_steps"] == res["env_steps"]


def test_training_is_deterministic(tmp_path):
    """The same config and seed give the same weights, bit for bit (one torch thread)."""
    pytest.importorskip("torchrl")
    from alliance_marl.train.checkpoint import load_checkpoint
    from alliance_marl.train.mappo import MappoConfig, train_mappo

    cfg = MappoConfig(algo="mappo", **{**TINY, "eval_seeds": 0})
    runs = [load_checkpoint(train_mappo(cfg, str(tmp_path / f"r{k}"), log=None)["checkpoint"])
            for k in range(2)]
    assert runs[0].meta["sha256"] == runs[1].meta["sha256"]
    other = MappoConfig(algo="mappo", **{**TINY, "eval_seeds": 0, "seed": 1})
    third = load_checkpoint(train_mappo(other, str(tmp_path / "s1"), log=None)["checkpoint"])
    assert third.meta["sha256"] != runs[0].meta["sha256"]


def test_checkpoint_acts_through_the_registry_like_the_batch(trained):
    """The registry policy on the single env makes the decisions the vector
    evaluation makes, and both stay inside the masks."""
    from alliance_marl.policies.registry import make_policy
    from alliance_marl.policies.rollout import run_episode
    from alliance_marl.train.checkpoint import load_checkpoint
    from alliance_marl.train.mappo import evaluate_actor

    algo, out, res = trained
    ov = {**BUSY, "max_time": 60.0, "invalid_action": "raise"}
    env = orchard_v0.parallel_env(preset="small", **ov)
    pol = make_policy(f"{algo}:{res['checkpoint']}", env)
    assert pol.record()["policy"] == algo
    row = run_episode(f"{algo}:{res['checkpoint']}", preset="small", seed=3, overrides=ov)
    vec = evaluate_actor(load_checkpoint(res["checkpoint"]).actor(), preset="small",
                         overrides=ov, seeds=[3])[0]
    for k in ("T_task_mean", "tasks_completed", "apples_delivered", "distance_total"):
        assert row[k] == pytest.approx(vec[k], nan_ok=True), k


def test_only_the_mappo_critic_sees_the_state(trained):
    torch = pytest.importorskip("torch")
    from alliance_marl.train.mappo import MappoConfig, _torch_modules

    algo, out, res = trained
    venv = orchard_v0.vector_env(num_envs=1, preset="small")
    layout = team_layout(venv.envs[0])
    S = venv.envs[0].state_space.shape[0]
    net, actor, critic_net, critic = _torch_modules(MappoConfig(algo=algo, **TINY), layout, S)
    assert "state" not in actor.in_keys
    if algo == "mappo":
        assert set(critic.in_keys) == {"state", "agent"}
        x = torch.zeros(2, S)
        x[1] += 3.0
        v = critic_net(x, torch.zeros(2, dtype=torch.long))
        assert not torch.allclose(v[0], v[1])  # the state moves the value
    else:
        assert "state" not in critic.in_keys


@pytest.mark.xdist_group("ray")
@pytest.mark.slow
def test_cli_runs_seeds_on_ray(tmp_path):
    """``alliance-marl train ippo --backend ray`` on a local Ray instance: one run per
    seed, the same flags."""
    ray = pytest.importorskip("ray")
    pytest.importorskip("torchrl")
    from alliance_marl.cli import main

    try:
        rc = main(["train", "ippo", "--steps", "600", "--preset", "small",
                   "--set", "fill_time_mean=3.0", "--set", "fill_time_std=1.0",
                   "--set", "max_time=30.0", "--num-envs", "2", "--rollout-steps", "150",
                   "--minibatch", "16", "--epochs", "1", "--eval-seeds", "1",
                   "--seed", "0", "1", "--out", str(tmp_path), "--backend", "ray",
                   "--quiet"])
    finally:
        ray.shutdown()
    assert rc == 0
    for s in (0, 1):
        assert (tmp_path / f"ippo-orchard-s{s}.npz").is_file()
        assert (tmp_path / f"ippo-orchard-s{s}-curve.csv").is_file()


def test_the_shipped_actors_run_without_torch():
    """The registry's mappo / ippo load the shipped checkpoints and act in numpy: no
    torch import (a fresh interpreter)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from alliance_marl.envs import orchard_v0\n"
            "from alliance_marl.policies.registry import make_policy\n"
            "env = orchard_v0.parallel_env(preset='default')\n"
            "for name in ('mappo', 'ippo'):\n"
            "    p = make_policy(name, env)\n"
            "    obs, _ = env.reset(seed=0)\n"
            "    p.reset(seed=0)\n"
            "    for _ in range(50):\n"
            "        obs, *_ = env.step(p.act(obs))\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
