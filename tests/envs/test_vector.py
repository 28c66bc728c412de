"""The vector envs: env b of a batch is the single env run alone; Gymnasium's autoreset
modes and seeding; per-env configs; input errors."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0

SHORT = {"orchard_v0": ("small", {"max_time": 40.0}),
         "timed_tasks_v0": ("thesis-1", {"n_robots": 3, "n_tasks": 4})}
MODS = {"orchard_v0": orchard_v0, "timed_tasks_v0": timed_tasks_v0}


def _single_run(mod, preset, overrides, seed, actions_fn, steps):
    """The single env stepped with ``actions_fn(t, obs_rows)``; resets (unseeded)
    when an episode ends, like the vector env's next-step autoreset."""
    env = mod.parallel_env(preset, **overrides)
    env.allow_fast = False  # the reference: the world's step called from Python
    obs, _ = env.reset(seed=seed)
    out = []
    pending_reset = False
    for t in range(steps):
        if pending_reset:
            obs, _ = env.reset()
            out.append(("reset", obs, None))
            pending_reset = False
            continue
        acts = actions_fn(t, obs)
        obs, rew, term, trunc, _ = env.step(acts)
        done = any(term.values()) or any(trunc.values())
        out.append(("step", obs, (rew, done, env.metrics() if done else None)))
        pending_reset = done
    return out, env.metrics()


def _metrics_of(infos: dict, b: int) -> dict | None:
    """Env ``b``'s metrics from Gymnasium's info layout (a dict of arrays), or None."""
    if not infos.get("_metrics", np.zeros(b + 1, bool))[b]:
        return None
    return {k: v[b] for k, v in infos["metrics"].items() if not k.startswith("_")}


def _same_metrics(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        (x != x and y != y) or x == y for x, y in ((a[k], b[k]) for k in a))


def _rows(obs_b: dict, b: int, agents: list[str]) -> dict:
    return {a: {k: v[b, i] if k != "time" else v[b] for k, v in obs_b.items()}
            for i, a in enumerate(agents)}


CASES = {  # name: (module, preset, overrides, B, vector-env options)
    "orchard_v0": ("orchard_v0", "small", {"max_time": 40.0}, 3, {}),
    "orchard_v0-per-world": ("orchard_v0", "small", {"max_time": 40.0}, 3, {"fast": False}),
    "orchard_v0-default-B8": ("orchard_v0", "default", {"max_time": 40.0}, 8, {}),
    "orchard_v0-default-B8-parallel": ("orchard_v0", "default", {"max_time": 40.0}, 8,
                                       {"fast_parallel": True}),
    "orchard_v0-default-individual": ("orchard_v0", "default", {
        "max_time": 60.0, "reward": {"shared": False}, "latency": 0.35}, 4, {}),
    "orchard_v0-episodes-end": ("orchard_v0", "small", {  # work done: end-of-work news
        "n_pickers": 2, "baskets_per_picker": 1, "fill_time_mean": 20.0,
        "fill_time_std": 5.0, "max_time": 60.0}, 3, {}),
    "orchard_v0-faults-loss-noise": ("orchard_v0", "small", {  # faults are Python steps
        "max_time": 40.0, "n_robots": 4, "loss_prob": 0.3, "comm_range": 16.0,
        "jitter": 0.25, "gps_noise": 0.05, "task_expiry": 5.0, "mttf": 40.0, "mttr": 5.0,
        "faults": [{"kind": "fail", "robot": 1, "at": 12.0},
                   {"kind": "join", "robot": 3, "at": 20.0},
                   {"kind": "radio", "robot": 0, "at": 5.0, "duration": 10.0}]}, 3,
        {"fast_parallel": True}),
    "timed_tasks_v0": ("timed_tasks_v0", "thesis-1", {"n_robots": 3, "n_tasks": 4}, 3, {}),
    "timed_tasks_v0-per-world": ("timed_tasks_v0", "thesis-1", {"n_robots": 3, "n_tasks": 4},
                                 3, {"fast": False}),
    "timed_tasks_v0-thesis-individual": ("timed_tasks_v0", "thesis-2", {
        "n_robots": 3, "n_tasks": 12, "work_model": "thesis", "reward": {"shared": False},
        "latency": 0.35, "max_time": 60.0}, 4, {}),
    "timed_tasks_v0-thesis-parallel": ("timed_tasks_v0", "thesis-1", {
        "n_robots": 4, "n_tasks": 6, "work_model": "thesis"}, 5, {"fast_parallel": True}),
    "timed_tasks_v0-lossy": ("timed_tasks_v0", "thesis-2", {  # the radio's draws, compiled
        "n_robots": 3, "n_tasks": 12, "loss_prob": 0.3, "jitter": 0.25, "latency": 0.15,
        "comm_range": 4.0, "robot_positions": [[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]],
        "max_time": 60.0}, 4, {"fast_parallel": True}),
    "timed_tasks_v0-gilbert-elliott": ("timed_tasks_v0", "thesis-1", {
        "n_robots": 3, "n_tasks": 6, "loss_model": "gilbert_elliott", "ge_p_good_to_bad": 0.1,
        "ge_loss_bad": 1.0}, 3, {}),
    "timed_tasks_v0-faults-expiry": ("timed_tasks_v0", "thesis-1", {  # faults: Python steps
        "n_robots": 4, "n_tasks": 10, "loss_prob": 0.2, "task_expiry": 3.0, "mttf": 10.0,
        "mttr": 4.0, "max_time": 30.0, "faults": [{"kind": "fail", "robot": 1, "at": 6.0},
                                {"kind": "join", "robot": 3, "after_tasks": 2},
                                {"kind": "slow", "robot": 0, "at": 2.0, "factor": 0.5}]}, 3,
        {"fast_parallel": True}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_env_b_of_a_batch_is_the_single_env_run_alone(case):
    name, preset, ov, B, vkw = CASES[case]
    mod = MODS[name]
    steps, seed = 900, 7
    venv = mod.vector_env(B, preset, **vkw, **ov)
    # both envs run the compiled batch step unless it is turned off
    assert venv.fast_path == (vkw.get("fast") is not False)
    obs, _ = venv.reset(seed=seed)
    agents = venv.possible_agents
    rng = np.random.default_rng(0)
    actions = []  # the batch's actions, replayed per env below
    got = [[] for _ in range(B)]
    ends = 0
    for _ in range(steps):
        a = venv.sample_masked(obs, rng)
        a[0, 0] = 1 if a[0, 0] == 0 else a[0, 0]  # some actions outside the mask
        actions.append(a)
        obs, rew, term, trunc, infos = venv.step(a)
        ends += int((term | trunc).sum())
        for b in range(B):
            got[b].append((obs, b, rew[b].copy(), bool(term[b] or trunc[b]),
                           _metrics_of(infos, b), venv.episode_start[b]))
        obs = {k: v.copy() for k, v in obs.items()}
    assert ends >= B, "the test must cross episode boundaries"
    for b in range(B):
        ref = _single_run(mod, preset, ov, seed + b,
                          lambda t, o, b=b: {a: int(actions[t][b, i])
                                             for i, a in enumerate(agents)}, steps)
        ref, m_last = ref
        assert _same_metrics(venv.metrics()[b], m_last), b  # mid-episode too
        for t, (kind, o_ref, extra) in enumerate(ref):
            o_b, bb, rew, done, metrics, start = got[b][t]
            rows = _rows(o_b, bb, agents)
            for a in agents:
                for k in o_ref[a]:
                    assert np.array_equal(rows[a][k], o_ref[a][k]), (b, t, a, k)
            assert start == (kind == "reset")
            if kind == "step":
                r_ref, d_ref, m_ref = extra
                assert rew.tolist() == [r_ref[a] for a in agents] and done == d_ref
                if d_ref:
                    assert _same_metrics(metrics, m_ref), (b, t)


def test_fast_path_runs_in_scope_only():
    venv = orchard_v0.vector_env(4, "small")
    assert venv.fast_path and venv.fast_path_reason is None
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(900):  # 90 s: baskets fill after about 60 s
        obs, *_ = venv.step(venv.sample_masked(obs, rng))
    fp = venv._fast
    assert fp.compiled_steps > 0 and fp.python_steps > 0  # full baskets go to Python
    assert fp.compiled_steps > 10 * fp.python_steps
    # each world's radio counts in its batch row and sends into the ring the step reads
    assert all(np.shares_memory(e.world.radio.wi, fp.wi[b])
               and fp._entries[b].ring[0] is e.world.radio.pq for b, e in enumerate(venv.envs))
    # ... and each world's scalar rows are its batch rows
    assert all(e.world.wi.base is fp.wi and np.shares_memory(e.world.wi, fp.wi[b])
               and np.shares_memory(e.world.wf, fp.wf[b]) for b, e in enumerate(venv.envs))
    for ov, why in (({"action_mode": "velocity"}, "action_mode"), ({"kernels": "python"},
                                                                   "python"),
                    ({"schedule": [[5.0, 3.0, 3.0, 10]]}, "schedule"),
                    ({"invalid_action": "warn"}, "invalid")):
        v = orchard_v0.vector_env(2, "small", **ov)
        assert not v.fast_path and why in v.fast_path_reason, (ov, v.fast_path_reason)
        with pytest.raises(ValueError, match="fast=True"):
            orchard_v0.vector_env(2, "small", fast=True, **ov)
    mixed = orchard_v0.vector_env(2, "small", per_env=[{}, {"schedule": [[5.0, 3.0, 3.0, 10]]}])
    assert not mixed.fast_path and mixed.fast_path_reason.startswith("env 1")
    # per-env loss, range, jitter, noise and faults share the compiled step
    mixed = orchard_v0.vector_env(3, "small", per_env=[
        {"jitter": 0.3}, {"loss_prob": 0.1, "comm_range": 9.0}, {"gps_noise": 0.1, "faults": (
            {"kind": "fail", "robot": 1, "at": 5.0},)}], fast=True)
    assert mixed.fast_path
    assert not orchard_v0.vector_env(2, "small", fast=False).fast_path


def test_timed_fast_path_runs_in_scope_only():
    venv = timed_tasks_v0.vector_env(3, "thesis-1", n_robots=3)
    assert venv.fast_path and venv.fast_path_reason is None
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(600):
        obs, *_ = venv.step(venv.sample_masked(obs, rng))
    fp = venv._fast
    assert fp.compiled_steps > 20 * max(fp.python_steps, 1)
    # each world's scalar rows are its batch rows
    assert all(e.world._wi.base is fp.wi and np.shares_memory(e.world._wi, fp.wi[b])
               and np.shares_memory(e.world._wf, fp.wf[b]) for b, e in enumerate(venv.envs))
    assert timed_tasks_v0.vector_env(2, "thesis-1", loss_prob=0.3, comm_range=5.0).fast_path
    assert timed_tasks_v0.vector_env(2, "thesis-1", task_expiry=30.0, mttf=100.0).fast_path
    for ov, why in (({"kernels": "python"}, "python"), ({"invalid_action": "warn"}, "invalid")):
        v = timed_tasks_v0.vector_env(2, "thesis-1", **ov)
        assert not v.fast_path and why in v.fast_path_reason, (ov, v.fast_path_reason)
        with pytest.raises(ValueError, match="fast=True"):
            timed_tasks_v0.vector_env(2, "thesis-1", fast=True, **ov)


def test_orchard_batch_world_is_current_after_every_step():
    """A batch world's scalars (kept in its batch rows) are the single env's after each
    step, over compiled and Python steps, with a lossy radio."""
    kw = {"max_time": 120.0, "loss_prob": 0.2}
    venv = orchard_v0.vector_env(2, "small", **kw)
    env = orchard_v0.parallel_env("small", kernels="python", **kw)
    obs, _ = venv.reset(seed=3)
    env.reset(seed=3)
    rng = np.random.default_rng(2)
    wd, ref = venv.envs[0].world, env.world
    for _ in range(1200):
        a = venv.sample_masked(obs, rng)
        obs, *_ = venv.step(a)
        env.step({ag: int(a[0, i]) for i, ag in enumerate(env.possible_agents)})
        if not env.agents:
            break
        for name in ("t", "k", "next_beacon", "invalid_actions", "dropped_inbox", "_eow_sent"):
            assert getattr(wd, name) == getattr(ref, name), name
        assert wd.radio.counts == ref.radio.counts
        assert np.array_equal(wd.next_tx, ref.next_tx)
    fp = venv._fast
    assert fp.compiled_steps > 0 and fp.python_steps > 0
    assert ref.radio.counts["messages_lost"] > 0 and ref.tasks.n > 0


def test_timed_batch_world_is_current_after_every_step():
    """A batch world's counters and segments are the single env's after each step."""
    venv = timed_tasks_v0.vector_env(2, "thesis-1", n_robots=3, n_tasks=6)
    env = timed_tasks_v0.parallel_env("thesis-1", n_robots=3, n_tasks=6)
    obs, _ = venv.reset(seed=5)
    env.reset(seed=5)
    rng = np.random.default_rng(2)
    wd, ref = venv.envs[0].world, env.world
    for step in range(800):  # mostly keep working on the first slot; switch now and then
        a = (venv.sample_masked(obs, rng) if step % 9 == 0
             else (obs["action_mask"][:, :, 1] == 1).astype(np.int64))
        obs, *_ = venv.step(a)
        env.step({ag: int(a[0, i]) for i, ag in enumerate(env.possible_agents)})
        if not env.agents:
            break
        for name in ("t", "k", "n_published", "n_completed", "activations", "work_switches",
                     "idle_steps", "deployed_steps", "next_beacon", "invalid_actions"):
            assert getattr(wd, name) == getattr(ref, name), name
        assert wd.segments == ref.segments
    assert ref.n_completed > 0 and ref.segments


@pytest.mark.parametrize("name", ["orchard_v0", "timed_tasks_v0"])
def test_a_copied_batch_continues_identically(name):
    import copy
    import pickle

    preset, ov = {"orchard_v0": ("small", {"max_time": 100.0}),  # full baskets: Python steps
                  "timed_tasks_v0": SHORT["timed_tasks_v0"]}[name]
    venv = MODS[name].vector_env(3, preset, **ov)
    assert venv.fast_path
    obs, _ = venv.reset(seed=1)
    rng = np.random.default_rng(4)
    for _ in range(50):
        obs, *_ = venv.step(venv.sample_masked(obs, rng))
    batches = [venv, pickle.loads(pickle.dumps(venv)), copy.deepcopy(venv)]
    rngs = [np.random.default_rng(9) for _ in batches]
    obs_now = [obs] * 3
    for _ in range(800):
        outs = [v.step(v.sample_masked(o, r)) for v, o, r in zip(batches, obs_now, rngs,
                                                                    strict=True)]
        o_ref, rew_ref, t_ref, tr_ref, _ = outs[0]
        for o, rew, t, tr, _ in outs[1:]:
            assert all(np.array_equal(o[k], o_ref[k]) for k in o_ref)
            assert np.array_equal(rew, rew_ref) and np.array_equal(t | tr, t_ref | tr_ref)
        obs_now = [out[0] for out in outs]
    if name == "orchard_v0":  # the copies crossed Python steps (full baskets)
        assert batches[0]._fast.python_steps > 0
    for v in batches[1:]:
        assert all(_same_metrics(x, y) for x, y in zip(v.metrics(), venv.metrics(),
                                                      strict=True))


def test_a_ring_grown_in_a_python_step_is_the_one_the_compiled_steps_use(monkeypatch):
    """A world's radio that grows its ring during a Python step (a send call larger than
    its free rows) hands the new arrays to the compiled steps that follow."""
    from alliance_marl.envs.core import radio as rd

    def play():
        venv = orchard_v0.vector_env(2, "small", max_time=100.0, loss_prob=0.2, jitter=0.2)
        obs, _ = venv.reset(seed=3)
        rng, out = np.random.default_rng(5), []
        for _ in range(900):
            obs, rew, *_ = venv.step(venv.sample_masked(obs, rng))
            out.append((obs["self"].copy(), obs["inbox"].copy(), rew.copy()))
        return venv, out

    ref_venv, ref = play()
    send, grown = rd.Radio.send, []

    def growing_send(self, step, *args):
        if step >= 400 and id(self) not in grown:  # once per radio, mid-episode
            grown.append(id(self))
            self.reserve(2 * self.capacity)
        send(self, step, *args)

    monkeypatch.setattr(rd.Radio, "send", growing_send)
    venv, got = play()
    assert len(grown) >= 2 and venv._fast.python_steps > 0
    for (a, b, c), (x, y, z) in zip(got, ref, strict=True):
        assert np.array_equal(a, x) and np.array_equal(b, y) and np.array_equal(c, z)
    assert all(_same_metrics(x, y) for x, y in zip(venv.metrics(), ref_venv.metrics(),
                                                  strict=True))
    for b, e in enumerate(venv.envs):
        assert venv._fast._entries[b].ring[0] is e.world.radio.pq


def test_batch_of_one_is_the_single_env():
    venv = orchard_v0.vector_env(1, "small")
    env = orchard_v0.parallel_env("small")
    obs, _ = venv.reset(seed=3)
    o1, _ = env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(300):
        a = venv.sample_masked(obs, rng)
        obs, rew, *_ = venv.step(a)
        o1, r1, *_ = env.step({ag: int(a[0, i]) for i, ag in enumerate(env.possible_agents)})
        assert np.array_equal(obs["tasks"][0, 1], o1["robot_1"]["tasks"])
        assert np.array_equal(obs["self"][0, 0], o1["robot_0"]["self"])
        assert rew[0].tolist() == list(r1.values())
    assert venv.metrics()[0] == env.metrics()


def test_same_step_autoreset_reports_final_obs_and_metrics():
    venv = orchard_v0.vector_env(2, "small", autoreset_mode="same_step", per_env=[
        {"max_time": 5.0}, {"max_time": 8.0}])
    assert venv.metadata["autoreset_mode"].value == "SameStep"
    obs, _ = venv.reset(seed=0)
    zero = np.zeros((2, venv.n_agents), dtype=np.int64)
    for _ in range(49):
        obs, _, term, trunc, infos = venv.step(zero)
        assert not trunc.any()
    obs, _, term, trunc, infos = venv.step(zero)  # t = 5 s: env 0 truncates
    assert trunc.tolist() == [True, False]
    assert infos["_final_obs"].tolist() == [True, False]
    assert infos["final_obs"][0]["time"][0] == pytest.approx(5.0)
    assert obs["time"][0, 0] == 0.0 and obs["time"][1, 0] == pytest.approx(5.0)  # reset
    assert infos["final_info"]["metrics"]["sim_time"][0] == pytest.approx(5.0)
    assert _metrics_of(infos, 0)["sim_time"] == pytest.approx(5.0)
    assert _metrics_of(infos, 1) is None
    assert venv.episode_start.tolist() == [True, False]


def test_next_step_autoreset_ignores_the_action_and_gives_reward_zero():
    venv = orchard_v0.vector_env(1, "small", max_time=3.0)
    obs, _ = venv.reset(seed=0)
    zero = np.zeros((1, venv.n_agents), dtype=np.int64)
    for _ in range(30):
        obs, rew, term, trunc, infos = venv.step(zero)
    assert trunc[0] and infos["_metrics"][0] and obs["time"][0, 0] == pytest.approx(3.0)
    obs, rew, term, trunc, infos = venv.step(np.full_like(zero, 7))  # ignored
    assert obs["time"][0, 0] == 0.0 and not rew.any() and not (term | trunc).any()
    assert venv.episode_start[0] and not infos["invalid_action"].any()


def test_disabled_autoreset_needs_a_masked_reset():
    venv = orchard_v0.vector_env(2, "small", autoreset_mode="disabled",
                                 per_env=[{"max_time": 2.0}, {}])
    obs, _ = venv.reset(seed=0)
    zero = np.zeros((2, venv.n_agents), dtype=np.int64)
    for _ in range(20):
        obs, *_ = venv.step(zero)
    with pytest.raises(RuntimeError, match="env 0 ended"):
        venv.step(zero)
    t1 = obs["time"][1, 0]
    assert venv.awaiting_reset.tolist() == [True, False]
    kept = obs["time"].copy()
    obs2, _ = venv.reset(options={"reset_mask": np.array([True, False])})
    assert obs2["time"][0, 0] == 0.0 and obs2["time"][1, 0] == t1
    assert np.array_equal(obs["time"], kept)  # the step's arrays are not overwritten
    venv.step(zero)
    assert venv.state().shape == (2, venv.envs[0].state_space.shape[0])


@pytest.mark.parametrize("mod,preset,kw", [
    (orchard_v0, "small", {}), (orchard_v0, "small", {"schedule": [[5.0, 3.0, 3.0, 10]]}),
    (timed_tasks_v0, "thesis-1", {})], ids=["orchard", "orchard-per-world", "timed"])
def test_hold_ended_leaves_ended_envs_unstepped(mod, preset, kw):
    with pytest.raises(ValueError, match="disabled"):
        mod.vector_env(2, preset).hold_ended = True
    venv = mod.vector_env(3, preset, autoreset_mode="disabled",
                          per_env=[{"max_time": 2.0}, {"max_time": 3.0}, {}], **kw)
    assert venv.fast_path is not bool(kw)
    venv.hold_ended = True
    obs, _ = venv.reset(seed=0)
    zero = np.zeros((3, venv.n_agents), dtype=np.int64)
    ends = {}
    for k in range(40):
        obs, rew, term, trunc, _ = venv.step(zero)
        for b in np.flatnonzero(term | trunc).tolist():
            assert b not in ends  # each env ends once: a held env does not step again
            ends[b] = (k, {f: obs[f][b].copy() for f in obs}, venv.envs[b].world.k)
        for b, (_, final, steps) in ends.items():
            assert venv.envs[b].world.k == steps
            assert all(np.array_equal(obs[f][b], final[f]) for f in obs)
            assert not venv.episode_start[b]
            if k > ends[b][0]:
                assert not (term[b] or trunc[b]) and not rew[b].any()
    assert sorted(ends) == [0, 1] and ends[0][0] == 19 and ends[1][0] == 29
    assert venv.awaiting_reset.tolist() == [True, True, False]
    obs, _ = venv.reset(options={"reset_mask": np.array([True, False, False])})
    venv.step(zero)
    assert venv.envs[0].world.k == 1 and venv.envs[1].world.k == ends[1][2]


def test_batched_state_needs_equal_task_capacity():
    venv = orchard_v0.vector_env(2, "small", per_env=[{}, {"baskets_per_picker": 9}])
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"env 1: state\(\) has shape"):
        venv.state()


def test_seeding_int_list_and_determinism():
    a = orchard_v0.vector_env(3, "small")
    b = orchard_v0.vector_env(3, "small")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=[5, 6, 7])
    zero = np.zeros((3, 2), dtype=np.int64)
    for _ in range(700):  # pickers publish at random times
        oa, ra, *_ = a.step(zero)
        ob, rb, *_ = b.step(zero)
        assert all(np.array_equal(oa[k], ob[k]) for k in oa) and np.array_equal(ra, rb)
    assert not np.array_equal(oa["tasks"][0], oa["tasks"][1])  # seeds 5 and 6 differ
    with pytest.raises(ValueError, match="expected None, an int, or 3 ints"):
        a.reset(seed=[1, 2])


@pytest.mark.parametrize("name", ["orchard_v0", "timed_tasks_v0"])
def test_per_env_configs_on_the_compiled_step(name):
    """Worlds with their own configs in one compiled batch (on the orchard, one with
    Gilbert-Elliott loss beside lossless ones): each is the single env with its own
    overrides."""
    mod = MODS[name]
    preset, ov = SHORT[name]
    per_env = ([{"max_time": 25.0}, {"v_max": 0.6, "reward": {"shared": False}},
                {"loss_model": "gilbert_elliott", "ge_p_good_to_bad": 0.05}]
               if name == "orchard_v0" else
               [{"work_model": "thesis"}, {"max_time": 12.0, "broadcast_period": 0.5},
                {"work_time": 2.0, "reward": {"shared": False}}])
    venv = mod.vector_env(3, preset, per_env=per_env, **ov)
    assert venv.fast_path
    obs, _ = venv.reset(seed=11)
    rng = np.random.default_rng(3)
    actions, got = [], []
    for _ in range(500):
        a = venv.sample_masked(obs, rng)
        actions.append(a)
        obs, rew, term, trunc, _ = venv.step(a)
        got.append(({k: v.copy() for k, v in obs.items()}, rew.copy()))
    agents = venv.possible_agents
    for b in range(3):
        ref, _ = _single_run(mod, preset, {**ov, **per_env[b]}, 11 + b,
                             lambda t, o, b=b: {a: int(actions[t][b, i])
                                                for i, a in enumerate(agents)}, 500)
        for t, (kind, o_ref, extra) in enumerate(ref):
            o_b, rew = got[t]
            rows = _rows(o_b, b, agents)
            assert all(np.array_equal(rows[a][k], o_ref[a][k]) for a in agents
                       for k in o_ref[a]), (b, t)
            if kind == "step":
                assert rew[b].tolist() == [extra[0][a] for a in agents], (b, t)


def test_per_env_configs_must_keep_the_shapes():
    venv = orchard_v0.vector_env(2, "small", per_env=[{"loss_prob": 0.0},
                                                      {"loss_prob": 0.5}])
    assert [e.config.radio.loss_prob for e in venv.envs] == [0.0, 0.5]
    with pytest.raises(ValueError, match="env 1: n_robots=3"):
        orchard_v0.vector_env(2, "small", per_env=[{}, {"n_robots": 3}])
    with pytest.raises(ValueError, match="env 1: observation field '(tasks|action_mask)'"):
        orchard_v0.vector_env(2, "small", per_env=[{}, {"n_task_slots": 3}])
    with pytest.raises(Exception, match=r"per_env\[1\]"):
        orchard_v0.vector_env(2, "small", per_env=[{}, {"loss_prob": 2.0}])
    with pytest.raises(ValueError, match="num_envs"):
        orchard_v0.vector_env(0, "small")


def test_bad_actions_name_the_env_and_robot():
    venv = orchard_v0.vector_env(2, "small")
    obs, _ = venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\): expected \(2, 2\)"):
        venv.step(np.zeros(3, dtype=int))
    bad = np.zeros((2, 2), dtype=int)
    bad[1, 0] = 99
    with pytest.raises(ValueError, match=r"actions\[1, 0\] \(env 1, robot_0\) = 99"):
        venv.step(bad)
    with pytest.raises(ValueError, match="dtype"):
        venv.step(np.full((2, 2), 0.5))
    v = orchard_v0.vector_env(1, "small", action_mode="velocity")
    v.reset(seed=0)
    with pytest.raises(ValueError, match=r"twist'\]\[0, 1\]"):
        v.step({"target": np.zeros((1, 2), int),
                "twist": np.array([[[0.0, 0.0], [2.0, 0.0]]])})
    obs, rew, *_ = v.step({"target": np.zeros((1, 2), int), "twist": np.zeros((1, 2, 2))})
    assert rew.shape == (1, 2)
    with pytest.raises(RuntimeError, match="before reset"):
        orchard_v0.vector_env(1, "small").step(np.zeros((1, 2), int))


def test_spaces_describe_the_arrays():
    venv = timed_tasks_v0.vector_env(4, "thesis-1", n_robots=3)
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    assert venv.single_action_space.shape == (3,)
    a = venv.sample_masked(obs, np.random.default_rng(0))
    assert venv.action_space.contains(a)
    assert (np.take_along_axis(obs["action_mask"], a[..., None], -1) == 1).all()
