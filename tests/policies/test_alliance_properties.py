"""Parker's ALLIANCE properties (model page §2), one test each, with scripted inboxes.

Time grid: dt = 0.1 s, step k at t = k * dt. A message in the inbox at step t
"arrived" at t. Unless a test says otherwise theta = 100, so delta_fast = 100/s
adds 10 per step and an untouched free task activates on its 10th step (t = 0.9).
"""

from __future__ import annotations

import numpy as np
import pytest

from alliance_marl.envs.obs_layout import TYPE_RETURN, TYPE_TIMED

from .policy_fakes import DT, Msg, TinyRadio, make_controller, make_obs, times

KEY = (TYPE_TIMED, 5)


def every(t: float, start: float, period: float, stop: float = np.inf) -> bool:
    """True on the steps of a broadcast every ``period`` from ``start`` to ``stop``."""
    if t < start - 1e-9 or t > stop + 1e-9:
        return False
    k = (t - start) / period
    return abs(k - round(k)) < 1e-6


def run(c, steps, tasks=(5,), inbox_fn=lambda t: [], **obs_kw):
    """Step controller ``c``; returns {t: action}."""
    out = {}
    for t in times(steps):
        out[t] = c.act(make_obs(t, tasks, inbox=inbox_fn(t), **obs_kw))
    return out


def first_active(actions, target=1):
    return next((t for t, a in actions.items() if a == target), None)


def trace_at(c, t):
    return next(r for r in c.trace if abs(r["t"] - t) < 1e-9)


def test_free_task_activates_after_theta_over_delta_fast():
    c = make_controller(delta_fast=100.0)
    acts = run(c, 15)
    assert first_active(acts) == pytest.approx(0.9)
    assert trace_at(c, 0.8)["m"][KEY] == pytest.approx(90.0)


def test_reset_once_per_teammate():
    # delta_fast 1 per step: nothing activates during the test
    c = make_controller(delta_fast=10.0, phi=90.0)

    def inbox(t):
        msgs = []
        if every(t, 1.0, 0.3):
            msgs.append(Msg(1, 5))  # teammate 1 from t = 1.0, on and on
        if every(t, 2.0, 0.3):
            msgs.append(Msg(2, 5))  # teammate 2 from t = 2.0
        if every(t, 1.2, 0.3):
            msgs.append(Msg(3, 6))  # teammate 3 about ANOTHER task
        return msgs

    run(c, 40, inbox_fn=inbox)
    m = {round(r["t"], 6): r["m"][KEY] for r in c.trace}
    assert m[0.9] == pytest.approx(10.0)
    assert m[1.0] == 0.0  # teammate 1's first message
    slow = 100.0 / 90.0 * DT  # delta_slow = theta / phi per step
    assert m[1.9] == pytest.approx(9 * slow)  # later messages from 1 (1.3, 1.6, 1.9) do not reset
    assert m[2.0] == 0.0  # teammate 2's first message resets again
    assert m[3.9] == pytest.approx(19 * slow)  # and its later ones do not
    assert c.motivation.counts["resets"] == 2
    assert [r["t"] for r in c.trace if r["resets"] == [KEY]] == pytest.approx([1.0, 2.0])


def test_phi_window_takeover_while_teammate_keeps_broadcasting():
    # delta_slow = 10/s (1 per step) is slower than theta/phi, so the takeover is due to C2
    c = make_controller(delta_fast=100.0, delta_slow=10.0, phi=3.0)
    acts = run(c, 60, inbox_fn=lambda t: [Msg(1, 5)] if every(t, 0.5, 0.3) else [])
    # first message at 0.5 resets; 0.6 .. 3.4 (29 steps) at delta_slow -> 29;
    # from t = 0.5 + phi = 3.5 impatience is delta_fast: 39 at 3.5, ..., 109 at t = 4.2
    assert trace_at(c, 3.4)["rate"][KEY] == 10.0
    assert trace_at(c, 3.4)["m"][KEY] == pytest.approx(29.0)
    assert trace_at(c, 3.5)["rate"][KEY] == 100.0
    assert first_active(acts) == pytest.approx(4.2)
    assert all(a == 1 for t, a in acts.items() if t >= 4.2)  # keeps it; teammate still talking


def test_delta_slow_theta_over_phi_activates_exactly_phi_after_first_message():
    for phi, t0 in ((3.0, 0.5), (2.0, 0.3), (4.5, 0.7)):
        c = make_controller(delta_fast=100.0, phi=phi)  # delta_slow default = theta / phi
        acts = run(c, 80, inbox_fn=lambda t, t0=t0: [Msg(1, 5)] if every(t, t0, 0.3) else [])
        assert first_active(acts) == pytest.approx(t0 + phi), phi
        # ... also when delta_fast equals delta_slow (no boost at the end)
        c = make_controller(delta_fast=100.0 / phi, phi=phi)
        acts = run(c, 80, inbox_fn=lambda t, t0=t0: [Msg(1, 5)] if every(t, t0, 0.3) else [])
        assert first_active(acts) == pytest.approx(t0 + phi), phi


def test_tau_silence_switches_to_delta_fast():
    c = make_controller(delta_fast=100.0, delta_slow=5.0, phi=100.0, tau=2.0)
    # messages at 0.5, 0.8, 1.1 then silence
    acts = run(c, 60, inbox_fn=lambda t: [Msg(1, 5)] if every(t, 0.5, 0.3, stop=1.1) else [])
    assert trace_at(c, 3.0)["rate"][KEY] == 5.0  # 3.0 - 1.1 = 1.9 < tau
    assert trace_at(c, 3.1)["rate"][KEY] == 100.0  # 3.1 - 1.1 = tau: presumed stopped
    assert trace_at(c, 3.0)["m"][KEY] == pytest.approx(25 * 0.5)
    assert first_active(acts) == pytest.approx(3.9)  # 12.5 + 9 * 10 >= 100


def test_psi_yields_when_teammate_heard_then_regrows_from_zero():
    c = make_controller(delta_fast=100.0, delta_slow=1.0, phi=0.3, tau=0.5, psi=2.0, lam=100.0)

    def inbox(t):
        if every(t, 0.1, 1.0, stop=0.1) or every(t, 2.0, 0.3):
            return [Msg(1, 5)]
        return []

    acts = run(c, 50, inbox_fn=inbox)
    # reset at 0.1; 0.2, 0.3 slow (0.1 each); from 0.4 fast -> active at 1.3
    assert first_active(acts) == pytest.approx(1.3)
    assert acts[3.3] == 1  # active exactly psi: not longer than psi
    assert acts[3.4] == 0  # longer than psi and teammate heard within tau: yields
    ev = trace_at(c, 3.4)
    assert ev["event"] == "acquiesced" and ev["m"][KEY] == 0.0
    assert trace_at(c, 3.5)["m"][KEY] == pytest.approx(10.0)  # regrows by the formula
    assert first_active({t: a for t, a in acts.items() if t > 3.4}) == pytest.approx(4.4)
    att = c.params.attempts.closed(robot=0, key=KEY)
    assert [(a.start, a.end, a.outcome) for a in att] == [(1.3, 3.4, "acquiesced")]


def test_lambda_gives_up_without_teammate_and_psi_needs_one():
    c = make_controller(delta_fast=100.0, psi=1.0, lam=3.0)
    acts = run(c, 60)
    assert first_active(acts) == pytest.approx(0.9)
    assert all(acts[t] == 1 for t in times(31, start=9))  # 0.9 .. 3.9: psi passed, nobody heard
    assert acts[4.0] == 0  # active 3.1 > lambda
    assert trace_at(c, 4.0)["event"] == "gave_up"
    assert c.motivation.counts["gave_up"] == 1 and c.motivation.counts["acquiesced"] == 0
    assert first_active({t: a for t, a in acts.items() if t > 4.0}) == pytest.approx(5.0)


def test_own_messages_are_not_teammate_messages():
    c = make_controller(delta_fast=100.0, phi=90.0)
    acts = run(c, 20, inbox_fn=lambda t: [Msg(0, 5)] if every(t, 0.3, 0.2) else [])
    assert first_active(acts) == pytest.approx(0.9)  # no reset, no delta_slow
    assert c.motivation.counts["resets"] == 0 and not c.motivation.first


def test_teammate_return_to_base_messages_do_not_touch_own_return_set():
    c = make_controller(n_slots=2, n_bases=1, delta_fast=100.0)
    acts = run(c, 15, tasks=(), n_slots=2, n_bases=1,
               inbox_fn=lambda t: [Msg(1, 0, type=TYPE_RETURN)] if every(t, 0.4, 0.3) else [])
    assert first_active(acts, target=3) == pytest.approx(0.9)  # base 0 = target 1 + 2 + 0
    assert c.params.attempts.is_open(1, (TYPE_RETURN, 0))  # still monitored


def test_suppression_acts_only_within_one_robot():
    a = make_controller(0, delta_fast=100.0)
    a.params.set_task((TYPE_TIMED, 6), delta_fast=50.0)
    b = make_controller(1, delta_fast=100.0)
    b.params.set_task((TYPE_TIMED, 6), delta_fast=50.0)
    acts_a, acts_b = {}, {}
    for t in times(30):  # no radio between a and b
        acts_a[t] = a.act(make_obs(t, [5, 6]))
        acts_b[t] = b.act(make_obs(t, [6]))
    assert first_active(acts_a) == pytest.approx(0.9)  # a takes task 5 (faster)
    k6 = (TYPE_TIMED, 6)
    assert trace_at(a, 0.8)["m"][k6] == pytest.approx(45.0)
    assert all(r["m"][k6] == 0.0 for r in a.trace if r["t"] >= 0.9 - 1e-9)  # suppressed in a
    assert trace_at(b, 1.5)["m"][k6] == pytest.approx(80.0)  # b untouched by a's activity
    assert first_active(acts_b) == pytest.approx(1.9)
    # and two robots may be active on the same task: no suppression across robots
    c = make_controller(2, delta_fast=100.0)
    acts_c = run(c, 12, tasks=(5,))
    assert first_active(acts_c) == pytest.approx(0.9) and acts_a[1.1] == acts_c[1.1] == 1


def test_tie_break_lowest_id_vs_random():
    tasks = (11, 12, 13, 14, 15)
    lowest = [first_active(run(make_controller(seed=s, tie_break="lowest_id", trace=False),
                               12, tasks=tasks, n_slots=5), target=1) for s in range(20)]
    assert lowest == pytest.approx([0.9] * 20)
    picks = []
    for s in range(300):
        c = make_controller(seed=s, n_slots=5, trace=False)
        acts = run(c, 10, tasks=tasks, n_slots=5)
        picks.append(acts[0.9])
        assert all(a == 0 for t, a in acts.items() if t < 0.9)
    counts = np.bincount(picks, minlength=6)[1:]
    assert counts.sum() == 300 and counts.min() >= 35 and counts.max() <= 85  # ~60 each
    again = [run(make_controller(seed=s, n_slots=5, trace=False), 10, tasks=tasks,
                 n_slots=5)[0.9] for s in range(10)]
    assert again == picks[:10]  # seeded: same choices
    # only the maxima compete: a faster task wins whatever the seed
    c = make_controller(seed=3, n_slots=5)
    c.params.set_task((TYPE_TIMED, 14), delta_fast=120.0)
    assert first_active(run(c, 10, tasks=tasks, n_slots=5), target=4) == pytest.approx(0.8)


def _duel(seed, *, same_timers=False, immediate=False, rate_jitter=0.0):
    rng = np.random.default_rng(1000 + seed)
    rho = [0.3, 0.3] if same_timers else list(rng.uniform(0.2, 0.4, 2))
    phase = [0.0, 0.0] if same_timers else list(rng.uniform(0, 1, 2) * np.array(rho))
    cs = [make_controller(i, n_slots=1, seed=seed * 7 + i, trace=False, rate_jitter=rate_jitter)
          for i in range(2)]
    radio = TinyRadio(cs, rho, phase, immediate=immediate, work_time=5.0)
    t_done, _ = radio.run(t_max=60.0)
    workers = sum(p >= 5.0 - 1e-9 for p in radio.progress)
    return t_done, workers, [c.motivation.counts for c in cs]


@pytest.mark.parametrize("mode", ["env_like", "fully_symmetric", "symmetric_with_jitter"])
def test_symmetric_tie_does_not_livelock(mode):
    kw = {"env_like": {}, "fully_symmetric": dict(same_timers=True, immediate=True),
          "symmetric_with_jitter": dict(same_timers=True, immediate=True, rate_jitter=0.3)}[mode]
    results = [_duel(s, **kw) for s in range(20)]
    for t_done, workers, counts in results:
        assert t_done is not None and t_done <= 10.0  # 0.9 + tau + 1 s + 5 s of work + slack
        assert workers >= 1
        for cnt in counts:
            assert cnt["resets"] <= 1  # once per teammate per task: no reset ping-pong
            assert cnt["activations"] <= 2
    single = sum(w == 1 for _, w, _ in results)
    if mode == "env_like":  # tie broken by the rho jitter unless both timers fire together
        assert single >= 10
    elif mode == "fully_symmetric":  # identical in every respect: both do it, but it ends
        assert single == 0
    else:
        assert single >= 16
