"""The compiled controller step (``policies/alliance/kernel.py``) against the Python
controller: same actions, same motivation state, same attempt logs, step by step."""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.envs.obs_layout import TYPE_COLLECTION, TYPE_RETURN
from alliance_marl.policies.registry import make_policy

from .policy_fakes import Msg, make_controller, make_obs, times


def motivation_state(m):
    """Everything a Motivation carries from one step to the next (dict orders included
    where the Python code depends on them)."""
    return {"keys": m.keys, "m": list(m._m), "akey": m._akey, "apos": m._apos, "ma": m._ma,
            "since": m._since, "first": dict(m.first), "last": dict(m.last),
            "recent": {k: dict(v) for k, v in m._recent.items()}, "sweep_at": m._sweep_at,
            "pending": list(m._pending.items()), "pending_t0": m._pending_t0,
            "tm": list(m._tm.items()), "tm_next": m._tm_next, "counts": dict(m.counts)}


def log_state(log):
    return ([(a.robot, a.key, a.start, a.end, a.outcome) for a in log.attempts],
            [(a.robot, a.key, a.start) for a in log.open_attempts()])


def compare(preset, env_kw, pol_kw, seed, *, max_steps=4000, check_every=5, during=None,
            env_mod=timed_tasks_v0):
    """Run the Python and the compiled policy side by side; return the compiled one."""
    envs = [env_mod.parallel_env(preset, **env_kw) for _ in range(2)]
    pols = [make_policy("alliance", envs[0], kernels="python", **pol_kw),
            make_policy("alliance", envs[1], kernels="numba", **pol_kw)]
    obs = []
    for env, pol in zip(envs, pols, strict=True):
        pol.reset(seed=seed)
        obs.append(env.reset(seed=seed)[0])
    assert all(c.compiled for c in pols[1].controllers.values())
    assert not any(c.compiled for c in pols[0].controllers.values())
    for k in range(max_steps):
        if not envs[0].agents:
            break
        if during is not None:
            for pol in pols:
                during(k, pol)
        acts = [pol.act(o) for pol, o in zip(pols, obs, strict=True)]
        assert acts[0] == acts[1], f"step {k}"
        if k % check_every == 0:
            for a, c0 in pols[0].controllers.items():
                c1 = pols[1].controllers[a]
                assert motivation_state(c1.motivation) == motivation_state(c0.motivation), \
                    f"{a}, step {k}"
                assert log_state(c1.params.attempts) == log_state(c0.params.attempts), \
                    f"{a}, step {k}"
        obs = [env.step(act)[0] for env, act in zip(envs, acts, strict=True)]
    assert not envs[0].agents, "the mission did not end"
    assert envs[0].metrics() == envs[1].metrics()
    assert pols[0].event_counts() == pols[1].event_counts()
    return pols[1]


@pytest.mark.parametrize(("preset", "env_kw", "pol_kw"), [
    ("thesis-1", {"n_robots": 3}, {}),
    ("thesis-1", {"n_robots": 4, "work_model": "thesis"},
     {"tie_break": "lowest_id", "clamp_at_theta": True}),
    ("thesis-3-join", {"work_model": "thesis"}, {}),
    ("thesis-3-fail", {"loss_prob": 0.3}, {"reset_while_active": False}),
    ("thesis-1", {"n_robots": 6, "work_model": "thesis", "loss_prob": 0.5, "latency": 0.35,
                  "inbox_size": 2, "n_task_slots": 4},
     {"phi": 0.5, "psi": 0.7, "tau": 0.3, "lam": 1.5}),
])
def test_compiled_controllers_match_python(preset, env_kw, pol_kw):
    pol = compare(preset, env_kw, pol_kw, seed=1)
    counts = pol.event_counts()
    assert sum(c["activations"] for c in counts.values()) > len(counts)
    assert all(c.compiled for c in pol.controllers.values())


@pytest.mark.parametrize(("preset", "env_kw", "pol_kw"), [
    ("small", {"n_robots": 3, "max_time": 400.0}, {}),
    ("small", {"n_robots": 4, "loss_prob": 0.3, "latency": 0.35, "inbox_size": 3,
               "faults": [{"kind": "fail", "robot": 1, "at": 40.0},
                          {"kind": "stall", "robot": 2, "at": 20.0, "duration": 15.0}],
               "max_time": 400.0},
     {"phi": 4.0, "psi": 6.0, "tau": 2.0, "lam": 30.0, "tie_break": "lowest_id"}),
    ("default", {"max_time": 300.0}, {"reset_while_active": False}),
])
def test_compiled_orchard_controllers_match_python(preset, env_kw, pol_kw):
    """The orchard's controllers (task sets, then one return-to-base set per base)."""
    pol = compare(preset, env_kw, pol_kw, seed=2, max_steps=4000, check_every=7,
                  env_mod=orchard_v0)
    counts = pol.event_counts()
    assert sum(c["activations"] for c in counts.values()) > 2 * len(counts)
    assert all(c.compiled for c in pol.controllers.values())
    keys = {a.key[0] for c in pol.controllers.values() for a in c.params.attempts.attempts}
    assert TYPE_RETURN in keys and TYPE_COLLECTION in keys  # both kinds of set ran


def test_short_timers_exercise_every_outcome():
    pol = compare("thesis-1", {"n_robots": 6, "work_model": "thesis", "n_task_slots": 4},
                  {"phi": 0.5, "psi": 0.7, "tau": 0.3, "lam": 1.5}, seed=0)
    total = {k: sum(c[k] for c in pol.event_counts().values())
             for k in ("acquiesced", "gave_up", "infeasible", "resets", "finished")}
    assert all(v > 0 for v in total.values()), total


def test_a_parameter_that_stops_being_constant_hands_over_to_python():
    def during(k, pol):
        if k == 150:
            pol.set_params(psi=lambda key, t: 4.0)
        if k == 300:
            pol.set_params(phi=6.0)  # constant again: stays with the Python code

    pol = compare("thesis-1", {"n_robots": 3}, {"psi": 3.0}, seed=2, during=during)
    assert not any(c.compiled for c in pol.controllers.values())
    pol.reset(seed=2)
    assert all(c.compiled for c in pol.controllers.values())  # constants at reset


def test_new_parameter_and_option_objects_are_read():
    from alliance_marl.policies.alliance import AllianceOptions, AllianceParams

    def during(k, pol):
        for c in pol.controllers.values():
            if k == 50:
                c.motivation.params = AllianceParams(psi=0.5, lam=1.0)
            if k == 120:
                c.motivation.options = AllianceOptions(clamp_at_theta=True, tie_break="lowest_id")
            if k == 200:
                c.hold_on_idle_mask = True

    pol = compare("thesis-1", {"n_robots": 3}, {}, seed=0, during=during)
    assert all(c.compiled for c in pol.controllers.values())
    assert sum(c["gave_up"] for c in pol.event_counts().values()) > 0  # lam = 1 s took


def test_attempt_listeners_and_traces_use_python():
    env = timed_tasks_v0.parallel_env("thesis-1", n_robots=2)
    pol = make_policy("alliance", env, kernels="numba")
    heard = []
    pol.params("robot_0").attempts.subscribe(heard.append)
    pol.reset(seed=0)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
    assert heard and not pol.controllers["robot_0"].compiled
    assert pol.controllers["robot_1"].compiled
    traced = make_policy("alliance", env, kernels="numba", trace=True)
    assert not any(c.compiled for c in traced.controllers.values())


def test_inputs_the_kernel_does_not_model_go_to_python():
    c = make_controller(trace=False, n_slots=4)
    assert c.compiled
    py = make_controller(trace=False, n_slots=4, seed=0)
    py.kernels = "python"
    py.reset(np.random.default_rng(0))
    c.reset(np.random.default_rng(0))
    # observations with more slots than the controller was built for
    acts = [(c.act(make_obs(t, (3, 4, 5, 6, 7), n_slots=5)),
             py.act(make_obs(t, (3, 4, 5, 6, 7), n_slots=5))) for t in times(15)]
    assert all(a == b for a, b in acts) and not c.compiled
    # one task id in two slots (the envs never do this): the Python code's reading
    c, py = make_controller(trace=False, n_slots=2), make_controller(trace=False, n_slots=2)
    py.kernels = "python"
    py.reset(np.random.default_rng(0))
    for t in times(12):
        obs = make_obs(t, (5, 5), n_slots=2, inbox=[Msg(1, 5)] if t == 0.3 else [])
        assert c.act(obs) == py.act(obs)
        assert c.motivation.motivations.tolist() == py.motivation.motivations.tolist()
    assert not c.compiled


def test_kernels_argument_is_checked():
    env = timed_tasks_v0.parallel_env("thesis-1", n_robots=2)
    with pytest.raises(ValueError, match="kernels"):
        make_policy("alliance", env, kernels="fortran")
