"""Batched team policies over a vector env equal the per-env policies."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.policies.alliance import AllianceParams
from alliance_marl.policies.batched import BatchedTeamPolicy
from alliance_marl.policies.registry import make_policy


def _single_episodes(mod, preset, ov, name, seed, steps, **pol_kw):
    """(observation of robot_0's tasks, actions) per step of the single env and policy,
    resetting both (unseeded) when an episode ends, as the vector env does."""
    env = mod.parallel_env(preset, **ov)
    pol = make_policy(name, env, **pol_kw)
    pol.reset(seed=seed)
    obs, _ = env.reset(seed=seed)
    out, restart = [], False
    for _ in range(steps):
        if restart:
            pol.reset()
            obs, _ = env.reset()
            out.append(None)
            restart = False
            continue
        acts = pol.act(obs)
        out.append([int(acts[a]) for a in env.possible_agents])
        obs, _, term, trunc, _ = env.step(acts)
        restart = any(term.values()) or any(trunc.values())
    return out, env.metrics()


@pytest.mark.parametrize("mod,preset,ov,name", [
    (orchard_v0, "small", {"max_time": 60.0, "loss_prob": 0.2}, "alliance"),
    (orchard_v0, "small", {"max_time": 60.0}, "alliance-eta"),
    (timed_tasks_v0, "thesis-1", {"n_robots": 3, "n_tasks": 6}, "alliance"),
    (orchard_v0, "small", {"max_time": 60.0}, "greedy"),
    (orchard_v0, "small", {"max_time": 60.0}, "rl-params"),
])
def test_batched_policy_plays_the_per_env_episodes(mod, preset, ov, name):
    B, steps, seed = 3, 1400, 11
    venv = mod.vector_env(B, preset, **ov)
    pol = BatchedTeamPolicy.from_vector_env(name, venv)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    got = [[] for _ in range(B)]
    ends = 0
    for _ in range(steps):
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        for b in range(B):
            got[b].append(None if waiting[b] else a[b].tolist())
        obs, _, term, trunc, _ = venv.step(a)
        ends += int((term | trunc).sum())
    assert ends >= B
    for b in range(B):
        ref, metrics = _single_episodes(mod, preset, ov, name, seed + b, steps)
        # the vector env's reset step shows as None in both lists
        assert got[b][:len(ref)] == ref, b
        assert venv.envs[b].metrics() == pytest.approx(metrics, nan_ok=True)


def test_batched_policy_checks_its_inputs():
    venv = orchard_v0.vector_env(2, "small")
    pol = BatchedTeamPolicy.from_vector_env("alliance", venv)
    with pytest.raises(ValueError, match="expected None, an int, or 2 seeds"):
        pol.reset(seed=[1])
    obs, _ = venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"episode_start has shape \(3,\)"):
        pol.act(obs, np.zeros(3, bool))
    with pytest.raises(ValueError, match=r"skip has shape \(1,\)"):
        pol.act(obs, None, np.zeros(1, bool))


def _attempts(pol):
    return {a: [(x.robot, x.key, x.start, x.end, x.outcome) for x in c.params.attempts.attempts]
            for a, c in pol.controllers.items()}


def _check_alone(b, got, env, ref, seed, before):
    """Env ``b`` and its policy ``ref`` run alone from ``seed`` (reset unseeded when an
    episode ends, as the vector env does) take the batch's actions ``got`` (None: the
    vector env's reset step); ``before(t)`` runs before step ``t``."""
    ref.reset(seed=seed)
    o, _ = env.reset(seed=seed)
    restart = False
    for t in range(len(got)):
        before(t)
        if restart:
            ref.reset()
            o, _ = env.reset()
            restart = False
            assert got[t] is None
            continue
        acts = ref.act(o)
        assert got[t] == [int(acts[x]) for x in env.possible_agents], (b, t)
        o, _, term, trunc, _ = env.step(acts)
        restart = any(term.values()) or any(trunc.values())


def test_compiled_alliance_steps_in_one_call_and_equals_per_env():
    """ALLIANCE over a batch steps every compiled controller in one kernel call; a team
    of Python controllers and a parameter changed mid-episode take the other path; all
    equal the per-env runs, attempt logs included."""
    ov, B, steps, seed = {"max_time": 80.0, "loss_prob": 0.1}, 3, 1700, 4
    venv = orchard_v0.vector_env(B, "small", **ov)
    kernels = ["auto", "python", "auto"]
    pol = BatchedTeamPolicy([make_policy("alliance", e, kernels=k)
                             for e, k in zip(venv.envs, kernels, strict=True)],
                            venv.possible_agents)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    got = [[] for _ in range(B)]
    for t in range(steps):
        if t == 300:  # a new constant: reloaded; a callable: that robot goes to Python
            pol.policies[0].set_params(psi=7.0)
            pol.policies[2].params("robot_1").set(phi=lambda k, key, t: 3.0)
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        for b in range(B):
            got[b].append(None if waiting[b] else a[b].tolist())
        obs, *_ = venv.step(a)
    assert pol._alliance_envs().all()
    for b in range(B):
        env = orchard_v0.parallel_env("small", **ov)
        ref = make_policy("alliance", env, kernels=kernels[b])

        def change(t, b=b, ref=ref):
            if t == 300 and b == 0:
                ref.set_params(psi=7.0)
            if t == 300 and b == 2:
                ref.params("robot_1").set(phi=lambda k, key, t: 3.0)

        _check_alone(b, got[b], env, ref, seed + b, change)
        assert _attempts(pol.policies[b]) == _attempts(ref), b
    compiled = [[c.compiled for c in p.controllers.values()] for p in pol.policies]
    assert compiled[0] == [True, True] and compiled[1] == [False, False]
    assert compiled[2] == [True, False]


def test_mixed_batch_steps_its_alliance_envs_in_the_kernel(monkeypatch):
    """A batch of ALLIANCE and other policies: the ALLIANCE envs' controllers step in
    one kernel call, the others env by env; every env plays its per-env episode."""
    from alliance_marl.policies.alliance import kernel as K

    calls = []
    batch = K.compiled_batch()
    monkeypatch.setattr(K, "compiled_batch", lambda: lambda states, which, *a: (
        calls.append(which.tolist()), batch(states, which, *a))[1])
    steps, seed = 1300, 21
    names = ["greedy", "alliance", "random", "alliance-eta", "alliance"]
    venv, pol, got = _play_mixed(names, steps, seed)
    assert pol._alliance_envs().tolist() == [False, True, False, True, True]
    assert not pol._alliance_envs().all()
    R = len(venv.possible_agents)
    ran = {q // R for w in calls for q in w}
    assert len(calls) >= steps // 2 and ran == {1, 4}  # alliance-eta's callables: Python
    _check_mixed_alone(names, got, seed)


MIXED_OV = {"max_time": 60.0, "loss_prob": 0.1}


def _play_mixed(names, steps, seed):
    """The policies ``names`` over a vector env of ``small`` orchards (``MIXED_OV``) for
    ``steps`` steps; returns the env, the batched policy and each env's actions
    (``None``: the vector env's reset step)."""
    venv = orchard_v0.vector_env(len(names), "small", **MIXED_OV)
    pol = BatchedTeamPolicy([make_policy(n, e) for n, e in zip(names, venv.envs, strict=True)],
                            venv.possible_agents)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    got = [[] for _ in names]
    for _ in range(steps):
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        for b in range(len(names)):
            got[b].append(None if waiting[b] else a[b].tolist())
        obs, *_ = venv.step(a)
    return venv, pol, got


def _check_mixed_alone(names, got, seed):
    for b, name in enumerate(names):
        env = orchard_v0.parallel_env("small", **MIXED_OV)
        _check_alone(b, got[b], env, make_policy(name, env), seed + b, lambda t: None)


def test_set_policies_of_a_batch_act_as_one_and_play_their_per_env_episodes(monkeypatch):
    """The MAPPO / IPPO envs of a batch act through one ``SetPolicyBatch`` per
    checkpoint (never their own ``act``); every env plays its per-env episode."""
    pytest.importorskip("torch")  # the train extra, which the shipped actors come with
    from alliance_marl.train.policies import SetPolicy

    seed = 31
    names = ["mappo", "greedy", "ippo", "mappo", "ippo", "mappo"]
    alone = SetPolicy.act
    monkeypatch.setattr(SetPolicy, "act", lambda self, o: pytest.fail("per-env act"))
    _, pol, got = _play_mixed(names, 1300, seed)
    assert sorted(envs for envs, _ in pol._batches()) == [[0, 3, 5], [2, 4]]
    assert sum(x is None for x in got[0]) >= 1  # an episode ended: the reset is covered
    monkeypatch.setattr(SetPolicy, "act", alone)
    _check_mixed_alone(names, got, seed)


def _calls(log: list):
    return lambda attempt: log.append((attempt.robot, attempt.key, attempt.outcome))


def _change(b, pol, log, params):
    """Change b of the mid-episode changes of the next test, applied to ``pol``
    (``params``: a parameter object made beforehand)."""
    from alliance_marl.policies.alliance import AllianceOptions

    c = pol.controllers["robot_0"]
    if b == 0:
        pol.set_params(psi=4.0)  # a new constant (the parameters' version)
    elif b == 1:
        c.motivation.params = params  # another parameter object
    elif b == 2:
        c.motivation.options = AllianceOptions(clamp_at_theta=True, tie_break="lowest_id")
    elif b == 3:
        c.hold_on_idle_mask = True
    elif b == 4:  # an attempt-log listener: that robot's steps go to the Python code
        c.params.attempts.subscribe(_calls(log))


def _seen(b, c) -> bool:
    """Whether the step after change b ran with it."""
    from alliance_marl.policies.alliance import kernel as K

    if b == 4:
        return not c.compiled  # a listener: the Python code
    par = c.compiled_state.par
    return {0: par[K.P_PSI] == 4.0, 1: par[K.P_LAM] == 1.0, 2: par[K.P_CLAMP] == 1.0,
            3: par[K.P_HOLD] == 1.0}[b]


def test_batched_alliance_sees_every_change_between_steps():
    """The batch checks its controllers again after any change that decides whether
    the kernel can run them (``alliance.changes.CHANGES``): each kind of change, made
    in one env at a step of its own, gives the per-env decisions, attempt logs and listener
    calls."""
    ov = {"max_time": 90.0, "fill_time_mean": 15.0, "fill_time_std": 4.0}
    B, steps, seed = 5, 1100, 8
    at = [250 + 37 * b for b in range(B)]  # one change per step: each is seen alone
    venv = orchard_v0.vector_env(B, "small", **ov)
    pol = BatchedTeamPolicy.from_vector_env("alliance", venv)
    pol.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    logs = [[] for _ in range(B)]
    got = [[] for _ in range(B)]
    new = AllianceParams(psi=0.5, lam=1.0)
    for t in range(steps):
        for b in range(B):
            if t == at[b]:
                _change(b, pol.policies[b], logs[b], new)
        waiting = venv.awaiting_reset
        a = pol.act(obs, venv.episode_start, waiting)
        for b in range(B):
            got[b].append(None if waiting[b] else a[b].tolist())
            if t == at[b]:  # the kernel's copy of what changed, as the step used it
                assert _seen(b, pol.policies[b].controllers["robot_0"]), b
        obs, *_ = venv.step(a)
    assert pol._alliance_envs().all()
    assert logs[4]  # the listener was called
    for b in range(B):
        env = orchard_v0.parallel_env("small", **ov)
        ref, ref_log = make_policy("alliance", env), []

        def change(t, b=b, ref=ref, ref_log=ref_log):
            if t == at[b]:
                _change(b, ref, ref_log, AllianceParams(psi=0.5, lam=1.0))

        _check_alone(b, got[b], env, ref, seed + b, change)
        assert _attempts(pol.policies[b]) == _attempts(ref), b
        assert logs[b] == ref_log, b
