"""The single env as a batch of one: an orchard or timed-task episode in the batched
core's scope runs its compiled batch step (``env.fast_path``) with the same
observations, rewards, flags, infos and metrics as the env's step called from Python
(``allow_fast = False``)."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from tests.conftest import masked_random_actions


def _make(fast: bool, preset: str = "small", mod=orchard_v0, **kw):
    env = mod.parallel_env(preset, **kw)
    env.allow_fast = fast
    return env


def _run(env, seed: int, steps: int, bad_every: int = 0):
    """Every step's outputs, and every observation kept (not copied) as a user would."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    kept, rows = [obs], []
    for t in range(steps):
        if not env.agents:
            obs, info = env.reset()
            kept.append(obs)
            rows.append(("reset", env.unwrapped.metrics()))
            continue
        acts = masked_random_actions(env, obs, rng)
        if bad_every and t % bad_every == 0:
            acts["robot_0"] = 1  # often outside the mask
        obs, rew, term, trunc, infos = env.step(acts)
        kept.append(obs)
        rows.append((rew, term, trunc, infos))
    return kept, rows, env.unwrapped.metrics()


def _same_obs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for agent in a:
        for k in a[agent]:
            x, y = a[agent][k], b[agent][k]
            assert x.dtype == y.dtype and np.array_equal(x, y), (agent, k)


@pytest.mark.parametrize("preset,kw", [
    ("small", {"n_pickers": 2, "baskets_per_picker": 1, "fill_time_mean": 20.0,
               "fill_time_std": 5.0, "max_time": 60.0}),  # episodes end with the work done
    ("default", {"max_time": 60.0, "fill_time_mean": 25.0, "reward": {"shared": False},
                 "latency": 0.35}),
    ("thesis-1", {"n_robots": 3, "n_tasks": 6, "reward": {"shared": False}}),
    ("thesis-2", {"n_robots": 3, "n_tasks": 12, "work_model": "thesis", "latency": 0.35,
                  "inbox_size": 2, "max_time": 40.0}),  # truncated
])
def test_fast_path_equals_the_python_step(preset, kw):
    mod = timed_tasks_v0 if preset.startswith("thesis") else orchard_v0
    fast, slow = _make(True, preset, mod, **kw), _make(False, preset, mod, **kw)
    a, b = _run(fast, 3, 1300, bad_every=7), _run(slow, 3, 1300, bad_every=7)
    assert fast.fast_path and not slow.fast_path
    fp = fast._solo
    if mod is orchard_v0:  # baskets and loads that end are the Python step's
        assert fp.compiled_steps > 10 * fp.python_steps > 0
    else:  # the timed batch step has no event for Python
        assert fp.compiled_steps > 1000 and fp.python_steps == 0
    assert len(a[0]) == len(b[0])
    for oa, ob in zip(a[0], b[0], strict=True):  # kept observations were not overwritten
        _same_obs(oa, ob)
    assert repr(a[1]) == repr(b[1])  # rewards, flags, infos (invalid actions) and resets
    assert sum(r[0] == "reset" for r in a[1]) >= 2
    assert repr(sorted(a[2].items())) == repr(sorted(b[2].items()))


_FAULTS = [{"kind": "stall", "robot": 2, "at": 15.0, "duration": 10.0},
           {"kind": "slow", "robot": 0, "at": 5.0, "factor": 0.5},
           {"kind": "radio", "robot": 0, "at": 8.0, "duration": 20.0},
           {"kind": "fail", "robot": 1, "after_tasks": 2},
           {"kind": "join", "robot": 3, "at": 30.0}]


@pytest.mark.parametrize("kw", [
    {"n_robots": 4, "loss_prob": 0.3, "comm_range": 16.0, "inbox_size": 1, "faults": _FAULTS},
    {"gps_noise": 0.05, "compass_noise": 0.02, "task_expiry": 3.0, "mttf": 30.0,
     "mttr": 5.0, "loss_prob": 0.1},
    {"n_robots": 4, "latency": 0.05, "jitter": 0.45, "loss_prob": 0.2, "comm_range": 16.0,
     "inbox_size": 2, "faults": _FAULTS},
    {"n_robots": 4, "loss_model": "gilbert_elliott", "ge_p_good_to_bad": 0.05,
     "ge_p_bad_to_good": 0.1, "ge_loss_bad": 0.9, "ge_loss_good": 0.05, "comm_range": 16.0,
     "jitter": 0.2, "faults": _FAULTS},
    {"loss_model": "gilbert_elliott", "ge_per_link": False, "ge_p_good_to_bad": 0.02,
     "ge_p_bad_to_good": 0.05, "ge_loss_bad": 1.0, "mttf": 30.0, "mttr": 5.0},
], ids=["faults-loss-range", "noise-expiry-random-faults", "jitter-loss-range-faults",
        "gilbert-elliott-per-link", "gilbert-elliott-global"])
def test_fast_path_with_faults_loss_and_noise_equals_the_python_step(kw):
    """Faults and team changes are Python steps; range, loss (Bernoulli and
    Gilbert-Elliott) and jitter (the world generator's draws), receivers whose radio is
    down, sensor noise and task expiry run compiled."""
    fast, slow = _make(True, "small", **kw), _make(False, "small", **kw)
    a, b = _run(fast, 3, 1500, bad_every=7), _run(slow, 3, 1500, bad_every=7)
    assert fast.fast_path and not slow.fast_path
    fp = fast._solo
    assert fp.compiled_steps > 10 * fp.python_steps > 0
    for oa, ob in zip(a[0], b[0], strict=True):
        _same_obs(oa, ob)
    assert repr(a[1]) == repr(b[1])
    m = a[2]
    assert repr(sorted(m.items())) == repr(sorted(b[2].items()))
    assert m["faults"] > 0 and m["messages_lost"] > 0  # what is tested did happen
    if "comm_range" in kw:
        assert m["messages_out_of_range"] > 0
    if "comm_range" in kw and "jitter" not in kw:  # (the jitter run's episode has none)
        assert m["messages_receiver_down"] > 0
    radio = fast.unwrapped.world.radio
    if "loss_model" in kw:  # the compiled steps used and advanced the chains
        assert radio.ge_step.max() > 0
    if "jitter" in kw:  # one broadcast reached robots at different steps
        due, reach = radio.pq_due_rx, radio.pq_rx
        assert max(len(set(due[i][reach[i]].tolist())) for i in range(len(due))) > 1


def test_fast_path_runs_only_in_scope():
    for kw in ({"action_mode": "velocity"}, {"kernels": "python"},
               {"schedule": [[5.0, 3.0, 3.0, 10]]}):
        env = orchard_v0.parallel_env("small", **kw)
        env.reset(seed=0)
        assert not env.fast_path, kw
    for kw in ({}, {"loss_prob": 0.2, "comm_range": 5.0}, {"gps_noise": 0.05}, {"jitter": 0.2},
               {"loss_model": "gilbert_elliott"},
               {"task_expiry": 3.0}, {"mttf": 50.0},
               {"faults": [{"kind": "fail", "robot": 0, "at": 3.0}]}):
        env = orchard_v0.parallel_env("small", **kw)
        env.reset(seed=0)
        assert env.fast_path, kw
    env = timed_tasks_v0.parallel_env("thesis-1", kernels="python")
    env.reset(seed=0)
    assert not env.fast_path
    for kw in ({"invalid_action": "warn"}, {"loss_prob": 0.2, "jitter": 0.2},
               {"loss_model": "gilbert_elliott", "comm_range": 5.0}, {"task_expiry": 3.0},
               {"mttf": 50.0}, {"faults": [{"kind": "fail", "robot": 0, "at": 3.0}]}):
        env = timed_tasks_v0.parallel_env("thesis-1", **kw)
        env.reset(seed=0)
        assert env.fast_path, kw


def test_timed_fast_path_raises_before_the_step():
    """``invalid_action="raise"`` on the compiled path: the error comes before the
    step, which leaves the world as it was."""
    env = timed_tasks_v0.parallel_env("thesis-1", n_robots=3, invalid_action="raise")
    obs, _ = env.reset(seed=0)
    assert env.fast_path
    masked = [a for a in range(env.n_targets) if not obs["robot_1"]["action_mask"][a]]
    t, k = env.world.t, env.world.k
    with pytest.raises(ValueError, match="robot_1"):
        env.step({"robot_0": 0, "robot_1": masked[0], "robot_2": 0})
    assert (env.world.t, env.world.k) == (t, k)
    env.step({a: 0 for a in env.agents})
    assert env.world.k == k + 1


@pytest.mark.parametrize("mod,preset", [(orchard_v0, "small"), (timed_tasks_v0, "thesis-1")],
                         ids=["orchard", "timed"])
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_copy_mid_episode_continues_identically(how, mod, preset):
    env = mod.parallel_env(preset)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(150):
        obs, *_ = env.step(masked_random_actions(env, obs, rng))
    clone = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    assert clone.fast_path
    n0 = clone._solo.compiled_steps
    for _ in range(300):
        if not env.agents:
            break
        acts = masked_random_actions(env, obs, rng)
        o1, r1, *_ = env.step(acts)
        o2, r2, *_ = clone.step(acts)
        assert r1 == r2
        _same_obs(o1, o2)
        obs = o1
    assert clone._solo.compiled_steps > n0 + 100  # the copy kept running compiled
    assert repr(sorted(env.metrics().items())) == repr(sorted(clone.metrics().items()))
