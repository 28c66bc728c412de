"""rl-params version 2: per-task parameters decided on events, the per-row network,
its masked likelihood, the registered policy and a tiny end-to-end training run."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest

from alliance_marl.eval.runner import make_env, run_episode
from alliance_marl.policies.alliance.task_params import N_FEATURES, eta_rule
from alliance_marl.train.nets import ROW_TENSORS, RowActor
from alliance_marl.train.task_rl import N_OUT, HeldTaskParams, RobotTaskParamEnv, RowLayout

SMALL = {"max_time": 300.0}


def _zero_actor(layout: RowLayout, hidden: int = 4, seed: int = 0) -> RowActor:
    """Random hidden layers, a zero head: every action is 0."""
    rng = np.random.default_rng(seed)
    C, H = layout.n_cols, hidden
    shapes = {"pi_enc.0": (H, C), "pi_enc.2": (H, H), "pi_head.0": (H, 2 * H),
              "pi_head.2": (N_OUT, H)}
    layers = {k: (rng.normal(size=s) if k != "pi_head.2" else np.zeros(s), np.zeros(s[0]))
              for k, s in shapes.items()}
    return RowActor(layers, layout.n_rows, layout.n_cols)


def _random_actor(layout: RowLayout, hidden: int = 6, seed: int = 0) -> RowActor:
    rng = np.random.default_rng(seed)
    C, H = layout.n_cols, hidden
    shapes = {"pi_enc.0": (H, C), "pi_enc.2": (H, H), "pi_head.0": (H, 2 * H),
              "pi_head.2": (N_OUT, H)}
    return RowActor({k: (rng.normal(size=s), rng.normal(size=s[0])) for k, s in shapes.items()},
                    layout.n_rows, layout.n_cols)


def _run_env(env: RobotTaskParamEnv, seed: int, actor: RowActor | None = None):
    obs, _ = env.reset(seed=seed)
    info, steps, flags_seen = {}, 0, []
    while env.agents:
        flags_seen.append(env._flags.copy())
        acts = {a: (np.zeros(env.action_space(a).shape) if actor is None
                    else actor.act(o[None])[0]) for a, o in obs.items()}
        obs, _, _, _, infos = env.step(acts)
        info = infos[env.possible_agents[0]]
        steps += 1
    return info["metrics"], steps, np.array(flags_seen)


def test_zero_actions_are_alliance_eta_bit_for_bit():
    env = RobotTaskParamEnv("orchard_v0", "small", SMALL)
    got, steps, flags = _run_env(env, seed=4)
    want = run_episode("alliance-eta", "orchard_v0", "small", seed=4, overrides=SMALL)
    for k in ("T_task_mean", "T_mission", "F_ratio", "tasks_completed", "picker_wait_total"):
        assert got[k] == want[k], k
    # events, not periods: far fewer learner steps than env steps, every robot
    # decides at the start, and a step ends when some robot decides (or at the end)
    assert steps < want["steps"] / 10
    assert flags[0].all() and flags[1:].any(axis=1).all()
    # the registered policy with a network whose actions are 0 is the same team
    e = make_env("orchard_v0", "small", SMALL)
    from alliance_marl.train.policies import RLTaskParamsPolicy

    pol = RLTaskParamsPolicy(e, actor=_zero_actor(env.core.layout),
                             options=env.core.options)
    row = run_episode(pol, env=e, seed=4)
    assert row["T_task_mean"] == want["T_task_mean"] and row["T_mission"] == want["T_mission"]
    assert pol.record()["decisions"] > 0


def test_policy_reproduces_the_training_env_with_any_network():
    env = RobotTaskParamEnv("orchard_v0", "small", SMALL)
    actor = _random_actor(env.core.layout)
    want, _, _ = _run_env(env, seed=7, actor=actor)
    from alliance_marl.train.policies import RLTaskParamsPolicy

    e = make_env("orchard_v0", "small", SMALL)
    got = run_episode(RLTaskParamsPolicy(e, actor=actor, options=env.core.options), env=e,
                      seed=7)
    assert got["T_task_mean"] == want["T_task_mean"]
    assert got["T_mission"] == want["T_mission"]
    zero = run_episode("alliance-eta", "orchard_v0", "small", seed=7, overrides=SMALL)
    assert got["T_task_mean"] != zero["T_task_mean"]  # the multipliers do act


def test_row_actor_is_invariant_to_slot_order_and_ignores_padding():
    lay = RowLayout(6, 1)
    actor = _random_actor(lay)
    rng = np.random.default_rng(1)
    F = rng.uniform(0, 60, size=(4, N_FEATURES))
    x = lay.encode(F, True)
    perm = np.array([2, 0, 3, 1])
    xp = lay.encode(F[perm], True)
    a = actor.act(x[None])[0].reshape(lay.n_rows, N_OUT)
    ap = actor.act(xp[None])[0].reshape(lay.n_rows, N_OUT)
    np.testing.assert_allclose(ap[:4], a[:4][perm], atol=1e-12)
    # padded rows (valid flag 0) do not enter the context of the valid ones
    junk = x.copy().reshape(-1)
    rows = junk[1:].reshape(lay.n_rows, lay.n_cols)
    rows[5, :N_FEATURES] = 3.0
    np.testing.assert_allclose(actor.act(junk[None])[0][:4 * N_OUT],
                               actor.act(x[None])[0][:4 * N_OUT], atol=1e-12)


def test_held_multipliers_and_their_errors():
    fn = HeldTaskParams(eta_rule(0.2, 0.1), 90.0, 90.0, max_factor=4.0)
    row = [10.0] + [0.0] * (N_FEATURES - 1)
    assert fn.eval_key(("t", 1), row) == {"delay": pytest.approx(1.2), "phi": 90.0,
                                          "psi": 90.0}
    fn.set([("t", 1)], np.array([[1.0, -1.0, 0.5]]))
    got = fn.eval_key(("t", 1), row)
    assert got["delay"] == pytest.approx(4.8) and got["phi"] == pytest.approx(22.5)
    assert got["psi"] == pytest.approx(180.0)
    assert fn.eval_key(("t", 2), row)["delay"] == pytest.approx(1.2)  # never decided on
    fn.set([("t", 1)], np.array([[9.0, 0.0, 0.0]]))  # clipped to [-1, 1]
    assert fn.eval_key(("t", 1), row)["delay"] == pytest.approx(4.8)
    with pytest.raises(ValueError, match="finite"):
        fn.set([("t", 1)], np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="max_factor"):
        HeldTaskParams(eta_rule(), 90.0, 90.0, max_factor=1.0)
    with pytest.raises(ValueError, match="not supported"):
        RobotTaskParamEnv("orchard_v0", "small", SMALL, reward={"completed": 1.0})
    with pytest.raises(ValueError, match="max_hold"):
        RobotTaskParamEnv("orchard_v0", "small", SMALL, max_hold=0.0)


def test_probe_rules_zero_is_alliance_eta():
    from alliance_marl.train.task_rl_probe import RULES, probe

    assert {"zero", "delay/4", "phi*4", "psi/4"} <= set(RULES)
    got = probe(["zero"], [5000])["zero"][0]
    want = run_episode("alliance-eta", "orchard_v0", None, seed=5000)["T_task_mean"]
    assert got == want


torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")


def test_masked_likelihood_and_numpy_inference_match_torch():
    from alliance_marl.train.row_policy import RowActorCritic

    lay = RowLayout(5, 1)
    pol = RowActorCritic(lay.space(), lay.action_space(), lambda _: 3e-4,
                         n_rows=lay.n_rows, n_cols=lay.n_cols, hidden=8)
    with torch.no_grad():
        for p in pol.parameters():
            p.add_(0.3 * torch.randn_like(p))
    rng = np.random.default_rng(0)
    F = rng.uniform(0, 40, size=(3, N_FEATURES))
    x = np.stack([lay.encode(F, True), lay.encode(F, False)])
    obs = torch.as_tensor(x)
    a = torch.as_tensor(rng.uniform(-1, 1, size=(2, lay.n_rows * N_OUT)), dtype=torch.float32)
    _, logp, ent = pol.evaluate_actions(obs, a)
    assert logp[1].item() == 0.0 and ent[1].item() == 0.0  # not deciding: no likelihood
    b = a.clone()
    b[:, 3 * N_OUT:] = 0.7  # padded rows' actions are never applied
    assert torch.equal(pol.evaluate_actions(obs, b)[1], logp)
    b[0, 0] += 0.5
    assert pol.evaluate_actions(obs, b)[1][0] != logp[0]
    sd = {k: v.detach().numpy() for k, v in pol.state_dict().items()}
    actor = RowActor.from_state_dict(sd, lay.n_rows, lay.n_cols)
    det = pol(obs, deterministic=True)[0].detach().numpy()
    np.testing.assert_allclose(actor.act(x), np.clip(det, -1, 1), atol=1e-5)
    assert set(ROW_TENSORS) <= {k.rsplit(".", 1)[0] for k in sd}


def test_tiny_training_run_writes_a_curve_and_a_loadable_checkpoint(tmp_path):
    from alliance_marl.policies.registry import make_policy
    from alliance_marl.train.checkpoint import load_checkpoint, load_sb3_model
    from alliance_marl.train.cli import main as train_main
    from alliance_marl.train.policies import RLTaskParamsPolicy

    out = tmp_path / "v2.npz"
    rc = train_main(["params-v2", "--timesteps", "96", "--preset", "small", "--set",
                     "max_time=120", "--n-envs", "1", "--n-steps", "16", "--val-every",
                     "48", "--val-seeds", "1", "--eval-seeds", "0", "--out", str(out),
                     "--quiet"])
    assert rc == 0
    ck = load_checkpoint(out, kind="rl-params")
    assert ck.algo == "ppo_rows" and ck.config["version"] == 2
    tr = ck.meta["training"]
    assert tr["env_steps"] > 0 and tr["learner_samples"] >= 96 and tr["command"]
    assert tr["reset_while_active"] is False
    with open(tmp_path / "v2-curve.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 3 and float(rows[0]["env_steps"]) == 0
    assert all(np.isfinite(float(r["val_T_task_mean"])) for r in rows)
    assert float(rows[-1]["env_steps"]) == tr["env_steps"]
    assert int(rows[-1]["decisions"]) > 0
    env = make_env("orchard_v0", "small", {"max_time": 120.0})
    pol = make_policy(f"rl-params:{out}", env)
    assert isinstance(pol, RLTaskParamsPolicy)
    assert run_episode(pol, env=env, seed=10_000)["F_ratio"] >= 0
    model = load_sb3_model(out)  # the SB3 model rebuilds from the arrays alone
    lay = ck.config["layout"]
    x = np.stack([RowLayout(lay["n_task_slots"], lay["n_bases"]).encode(
        np.ones((2, N_FEATURES)), True)])
    np.testing.assert_allclose(ck.actor().act(x),
                               np.clip(model.predict(x, deterministic=True)[0], -1, 1),
                               atol=1e-5)
    if os.path.exists(tmp_path / "v2-curve.png"):
        assert os.path.getsize(tmp_path / "v2-curve.png") > 1000



def test_the_row_network_runs_on_other_slot_counts():
    from alliance_marl.train.policies import RLTaskParamsPolicy

    big = RobotTaskParamEnv("orchard_v0", "default", SMALL)
    actor = _random_actor(big.core.layout)
    e = make_env("orchard_v0", "small", SMALL)
    small_rows = RobotTaskParamEnv("orchard_v0", "small", SMALL).core.layout.n_rows
    assert small_rows != big.core.layout.n_rows
    pol = RLTaskParamsPolicy(e, actor=actor, options=big.core.options)
    assert pol.actor.n_rows == small_rows
    assert run_episode(pol, env=e, seed=3)["F_ratio"] >= 0
