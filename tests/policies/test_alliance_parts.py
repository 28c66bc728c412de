"""Parameter provider, attempt log, options, behaviours and the arbiter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from alliance_marl.envs.obs_layout import TYPE_COLLECTION, TYPE_RETURN
from alliance_marl.policies.alliance import (
    AllianceOptions,
    AllianceParams,
    Arbiter,
    AttemptLog,
    Avoid,
    Behaviour,
    NavigateSafely,
    RobotGeometry,
    list_behaviours,
    make_behaviour,
    register_behaviour,
)
from alliance_marl.policies.alliance.behaviours import build_behaviours

from .policy_fakes import make_obs

K = (TYPE_COLLECTION, 3)


def test_params_defaults_and_delta_slow_rule():
    p = AllianceParams()
    assert (p.theta, p.tau, p.rho) == (100.0, 2.0, None)
    assert (p.phi(1, K, 0.0), p.psi(K, 0.0), p.lam(K, 0.0), p.delta_fast(K, 0.0)) == (
        90.0, 90.0, 300.0, 100.0)
    assert p.delta_slow(1, K, 0.0) == pytest.approx(100.0 / 90.0)
    p.set(phi=20.0, theta=50.0)
    assert p.delta_slow(1, K, 0.0) == pytest.approx(2.5)


def test_params_callables_and_per_task_overrides():
    seen = []

    def phi(k, key, t):
        seen.append((k, key, t))
        return 10.0 + k

    p = AllianceParams(phi=phi, delta_fast=lambda key, t: 1.0 + t)
    assert p.phi(2, K, 3.0) == 12.0 and seen == [(2, K, 3.0)]
    assert p.delta_slow(2, K, 3.0) == pytest.approx(100.0 / 12.0)
    assert p.delta_fast(K, 4.0) == 5.0 and not p.uniform_fast
    p.set(delta_fast=7.0)
    assert p.uniform_fast
    p.set_task((TYPE_RETURN, 0), psi=5.0, delta_fast=50.0)
    assert p.psi((TYPE_RETURN, 0), 0.0) == 5.0 and p.psi(K, 0.0) == 90.0
    assert p.delta_fast((TYPE_RETURN, 0), 0.0) == 50.0 and not p.uniform_fast
    p.clear_task()
    assert p.uniform_fast and p.psi((TYPE_RETURN, 0), 0.0) == 90.0
    rec = p.as_dict()
    assert rec["phi"].startswith("callable:") and rec["units"]["rates"] == "motivation/s"
    yaml.safe_dump(rec)


@pytest.mark.parametrize("kw, msg", [
    (dict(theta=0.0), "theta"), (dict(delta_fast=-1.0), "delta_fast"),
    (dict(phi=float("nan")), "phi"), (dict(tau=0), "tau"), (dict(psi="x"), "psi"),
    (dict(typo=1.0), "unknown ALLIANCE parameter 'typo'"),
])
def test_params_reject_bad_values(kw, msg):
    with pytest.raises(ValueError, match=msg):
        AllianceParams(**kw)
    with pytest.raises(ValueError, match="per-task"):
        AllianceParams().set_task(K, theta=3.0)


def test_options_validation_and_record():
    assert AllianceOptions().as_dict() == {
        "reset_while_active": True, "clamp_at_theta": False, "tie_break": "random",
        "broadcast_while_idle": False, "rate_jitter": 0.0, "hold_on_idle_mask": False}
    for bad in (dict(tie_break="first"), dict(broadcast_while_idle=True),
                dict(rate_jitter=1.5), dict(clamp_at_theta=1)):
        with pytest.raises(ValueError):
            AllianceOptions(**bad)


def test_clamp_and_reset_while_active_options():
    from .policy_fakes import Msg, make_controller
    for clamp in (False, True):
        c = make_controller(delta_fast=100.0, clamp_at_theta=clamp)
        for t in [k / 10 for k in range(15)]:
            c.act(make_obs(t, [5]))
        assert c.motivation.motivation(c.active_key) == (100.0 if clamp else 150.0)
    for literal in (True, False):
        c = make_controller(delta_fast=100.0, reset_while_active=literal)
        acts = [c.act(make_obs(t / 10, [5], inbox=[Msg(1, 5)] if t == 12 else []))
                for t in range(14)]
        assert acts[12] == (0 if literal else 1)


def test_attempt_log_listeners_and_filters():
    log = AttemptLog()
    got = []
    log.subscribe(got.append)
    log.open(0, K, 1.0)
    assert log.open(0, K, 9.0).start == 1.0  # already open
    log.close(0, K, 4.0, "finished")
    log.open(1, K, 2.0)
    log.close(1, K, 3.0, "silent")
    assert [a.outcome for a in got] == ["finished", "silent"]
    assert log.durations().tolist() == [3.0] and log.durations(outcome=None).tolist() == [3.0, 1.0]
    assert log.close(0, K, 5.0, "finished") is None
    with pytest.raises(ValueError, match="outcome"):
        log.open(2, K, 0.0) and log.close(2, K, 1.0, "won")


def _ctx_obs(heading=0.0, prox=(3.0,) * 5):
    return make_obs(0.0, n_slots=1, n_bases=1, heading=heading, proximity=prox)


def test_navigate_safely_straight_arc_approach_and_stop():
    arb = Arbiter([NavigateSafely()], RobotGeometry(v_max=1.0, w_max=1.5))
    assert arb.step(_ctx_obs(), 5.0, 0.0, 0.8).tolist() == pytest.approx([1.0, 0.0])
    v, w = arb.step(_ctx_obs(heading=0.3), 5.0, 0.0, 0.8).tolist()  # small error: P-correction
    assert v == 1.0 and w == pytest.approx(-2.5 * 0.3 / 1.5)
    assert arb.step(_ctx_obs(), -5.0, 0.1, 0.8).tolist() == pytest.approx([0.2, 1.0])  # arc
    assert arb.step(_ctx_obs(), 0.0, -5.0, 0.8).tolist() == pytest.approx([0.2, -1.0])
    assert arb.step(_ctx_obs(), 1.0, 0.0, 0.8).tolist() == pytest.approx([0.8, 0.0])  # approach
    assert arb.step(_ctx_obs(), 0.5, 0.0, 0.8).tolist() == [0.0, 0.0]  # arrived: nobody acts
    assert arb.current is None


def test_avoid_episode_turn_until_clear_then_hold_straight():
    avoid, nav = Avoid(), NavigateSafely()
    arb = Arbiter([avoid, nav], RobotGeometry(), dt=0.1)
    go = (5.0, 0.0, 0.8)  # goal 5 m straight ahead
    right_clear = (3.0, 3.0, 0.3, 0.5, 0.5)  # rays right (-45 deg) to left (+45 deg)
    assert arb.step(_ctx_obs(prox=right_clear), *go).tolist() == pytest.approx([0.15, -1.0])
    assert arb.current is avoid and avoid.state == "running"
    # 0.6 m is beyond avoid_dist 0.45 but within release 1.5 x 0.45: keep turning
    assert arb.step(_ctx_obs(prox=(3.0, 3.0, 0.6, 3.0, 3.0)), *go).tolist()[1] == -1.0
    # clear: straight on at clear_speed for hold = 1 s (10 ticks), then NavigateSafely
    clear = _ctx_obs()
    for _ in range(10):
        assert arb.step(clear, *go).tolist() == pytest.approx([0.5, 0.0])
    assert arb.step(clear, *go).tolist() == pytest.approx([1.0, 0.0])
    assert arb.current is nav and avoid.state == "paused"
    # same activation: the turn side is kept even if the left is now clearer
    left_clear = (0.5, 0.5, 0.3, 3.0, 3.0)
    assert arb.step(_ctx_obs(prox=left_clear), *go).tolist() == pytest.approx([0.15, -1.0])
    arb.start()  # a new activation chooses again
    assert arb.step(_ctx_obs(prox=left_clear), *go).tolist() == pytest.approx([0.15, 1.0])
    # too close: turn on the spot
    assert arb.step(_ctx_obs(prox=(3.0, 3.0, 0.05, 3.0, 3.0)), *go).tolist()[0] == 0.0


def test_avoid_corridor_geometry():
    ctx_arb = Arbiter([Avoid(), NavigateSafely()], RobotGeometry(robot_radius=0.35))
    # a hit at +45 deg, 1.0 m from the edge, lies 0.95 m to the side: outside the corridor
    ctx_arb.step(_ctx_obs(prox=(3.0, 3.0, 3.0, 3.0, 1.0)), 5.0, 0.0, 0.8)
    assert ctx_arb.ctx.front == math.inf and ctx_arb.current.name == "navigate_safely"
    # a hit at -22.5 deg, 0.2 m away: lateral 0.21 m < 0.45 m, forward gap 0.158 m
    ctx_arb.step(_ctx_obs(prox=(3.0, 0.2, 3.0, 3.0, 3.0)), 5.0, 0.0, 0.8)
    assert ctx_arb.ctx.front == pytest.approx(0.55 * math.cos(math.pi / 8) - 0.35)
    assert ctx_arb.current.name == "avoid"
    # an obstacle beyond the goal is ignored: goal 0.25 m ahead, tree 0.3 m ahead
    arb = Arbiter([Avoid(), NavigateSafely()], RobotGeometry())
    twist = arb.step(_ctx_obs(prox=(3.0, 3.0, 0.3, 3.0, 3.0)), 0.25, 0.0, 0.1)
    assert arb.current.name == "navigate_safely" and twist.tolist() == pytest.approx([0.2, 0.0])


class _Flag(Behaviour):
    name = "flag"

    def __init__(self, out=(0.5, 0.5)):
        super().__init__()
        self.on = True
        self.out = out
        self.stops = 0

    def take_control(self, obs):
        return self.on

    def action(self, obs):
        return self.out

    def post_stop(self):
        self.stops += 1


def test_arbiter_lifecycle_and_registry():
    register_behaviour("test_flag", _Flag, overwrite=True)
    assert {"avoid", "navigate_safely", "test_flag"} <= set(list_behaviours())
    first, second = make_behaviour("test_flag"), _Flag(out=(-3.0, 0.1))
    arb = Arbiter([first, second], RobotGeometry())
    obs = _ctx_obs()
    assert arb.step(obs, 1, 0, 0).tolist() == [0.5, 0.5] and first.state == "running"
    first.on = False
    assert arb.step(obs, 1, 0, 0).tolist() == pytest.approx([-1.0, 0.1])  # clipped
    assert (first.state, second.state) == ("paused", "running")
    first.on = True
    arb.step(obs, 1, 0, 0)
    assert (first.state, second.state) == ("running", "paused")
    arb.stop()
    assert (first.state, second.state, first.stops, second.stops) == ("stopped", "stopped", 1, 1)
    arb.start()
    assert first.state == "new"
    with pytest.raises(ValueError, match="instances"):
        build_behaviours([first])
    with pytest.raises(ValueError, match="unknown behaviour"):
        build_behaviours(["nope"])
    assert [type(b) for b in build_behaviours(None)] == [Avoid, NavigateSafely]


def test_geometry_ray_offsets():
    assert RobotGeometry(n_rays=1).ray_offsets().tolist() == [0.0]
    off = RobotGeometry(n_rays=5, ray_fov=math.pi / 2).ray_offsets()
    assert off.tolist() == pytest.approx(np.linspace(-math.pi / 4, math.pi / 4, 5).tolist())
