"""The kernels give bit-identical results compiled and as Python functions
(``kernels="python"``), on fuzzed inputs; the fused timed-task step equals the general
one. Whole trajectories are checked against recorded hashes in ``test_golden.py``."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from alliance_marl.envs import orchard_v0, timed_tasks_v0
from alliance_marl.envs.backends.kinematic import KinematicBackend
from alliance_marl.envs.config import ConfigError, OrchardConfig
from alliance_marl.envs.core import kernels
from alliance_marl.envs.core.layout import Layout
from alliance_marl.envs.core.navigation import Navigator
from alliance_marl.envs.timed_config import TimedTasksConfig

numba = pytest.importorskip("numba")


def _pair(n: int, **kw):
    cfg = OrchardConfig(n_robots=n, **kw)
    lay = Layout.from_config(cfg)
    fast = KinematicBackend(dataclasses.replace(cfg, kernels="numba"), lay)
    slow = KinematicBackend(dataclasses.replace(cfg, kernels="python"), lay)
    assert fast.compiled and not slow.compiled
    return cfg, lay, fast, slow


def _crowded_poses(rng, lay, n):
    """Robots just off trees and each other, some beside the field edges."""
    trees = lay.tree_xy[rng.integers(len(lay.tree_xy), size=n)]
    xy = trees + rng.uniform(-0.9, 0.9, (n, 2))
    xy[: n // 4] = rng.uniform(0.2, 1.5, (n // 4, 2))  # near the lower-left corner
    xy[1::3] = xy[::3][: len(xy[1::3])] + rng.uniform(-0.6, 0.6, (len(xy[1::3]), 2))
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


@pytest.mark.parametrize("n", [1, 3, 12])
def test_motion_and_rays_compiled_match_python_bit_for_bit(n):
    rng = np.random.default_rng(n)
    cfg, lay, fast, slow = _pair(n, n_rays=7)
    seen = np.zeros(3, dtype=int)
    for _ in range(4):
        pose = _crowded_poses(rng, lay, n)
        pickers = pose[rng.integers(n, size=3), :2] + rng.uniform(-0.7, 0.7, (3, 2))
        for b in (fast, slow):
            b.reset(pose, pickers)
        for _ in range(60):
            v = rng.uniform(-1.5, 1.5, n) * (rng.random(n) < 0.8)
            w = rng.uniform(-2, 2, n)
            present = rng.random(n) < 0.9
            a, b = fast.step(v, w, present, 0.1), slow.step(v, w, present, 0.1)
            for field in ("v", "w", "distance", "hit_tree", "hit_robot", "hit_picker"):
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field), field)
            np.testing.assert_array_equal(fast.pose, slow.pose)
            np.testing.assert_array_equal(fast._prev_hit, slow._prev_hit)
            np.testing.assert_array_equal(fast.proximity(present), slow.proximity(present))
            seen += slow._prev_hit.sum(axis=1)
    # the fuzz reaches every collision class (trees, robots, pickers) where it can
    assert seen[0] > 0 and seen[2] > 0
    if n > 1:
        assert seen[1] > 0


def test_navigator_compiled_matches_python():
    rng = np.random.default_rng(3)
    cfg = OrchardConfig(n_robots=8, n_rays=5)
    lay = Layout.from_config(cfg)
    offs = np.linspace(-cfg.ray_fov / 2, cfg.ray_fov / 2, cfg.n_rays)
    fast, slow = Navigator(lay, 8, offs, 0.1), Navigator(lay, 8, offs, 0.1)
    pickup = rng.uniform(0, lay.width, (20, 2))
    for _ in range(400):
        xy = rng.uniform([0, 0], [lay.width, lay.height], (8, 2))
        heading = rng.uniform(-np.pi, np.pi, 8)
        kind = rng.integers(0, 3, 8)
        tid = np.where(kind == 1, rng.integers(20, size=8),
                       np.where(kind == 2, rng.integers(len(lay.base_xy), size=8), -1))
        prox = rng.uniform(0, 3, (8, 5)) * (rng.random((8, 5)) < 0.7)
        speed = rng.uniform(0, 1, 8) * (rng.random(8) < 0.7)
        moving = (kind != 0) & (rng.random(8) < 0.9)
        stop_t, stop_b = np.full(8, 0.4), np.full(8, 0.75)
        vmax, wmax = np.full(8, 1.0), np.full(8, 1.5)
        out = [nav.command_targets(xy, heading, kind, tid, pickup, lay.base_xy, stop_t, stop_b,
                                   prox, vmax, wmax, moving, speed, compiled=c)
               for nav, c in ((fast, True), (slow, False))]
        np.testing.assert_array_equal(out[0][0], out[1][0])
        np.testing.assert_array_equal(out[0][1], out[1][1])
        for name in ("wait", "avoid_left", "overtake_left", "turn", "cmd_v"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), name)
    assert np.any(np.asarray(slow.avoid_left) > 0) or np.any(np.asarray(slow.overtake_left) > 0)


def _digest(h, obs: dict, rew: dict) -> None:
    """Feed one step's observations and rewards, in agent and key order, to ``h``."""
    for a in sorted(obs):
        for key in sorted(obs[a]):
            h.update(obs[a][key].tobytes())
    h.update(np.array([rew[a] for a in sorted(rew)]).tobytes())


_WORLD_STATE = (
    "t", "k", "n_published", "n_completed", "activations", "work_switches",
    "redundant_finishes", "invalid_actions", "dropped_inbox", "idle_steps", "deployed_steps",
    "first_work_t", "next_beacon", "_wf", "segments",
    "step_completers", "step_events", "known", "heard_done", "first_heard", "last_heard",
    "work_units", "b1_iters", "k0", "t_publish", "t_complete", "completions", "completer",
    "taken_t", "target", "last_task", "seg_start", "per_robot_completed")


def _world_state(w) -> dict:
    out = {}
    for name in _WORLD_STATE:
        v = getattr(w, name)
        out[name] = ((v.dtype.str, v.tobytes()) if isinstance(v, np.ndarray)
                     else repr(v))  # repr: NaN == NaN
    out["next_tx"] = repr(np.asarray(w.next_tx, dtype=float).tolist())
    out["radio"] = repr((w.radio.counts, w.radio.seq.tolist()))
    return out


@pytest.mark.parametrize("preset,kw,policy", [
    ("thesis-1", dict(n_robots=3), "alliance"),
    ("thesis-1", dict(n_robots=6, work_model="thesis", thesis_first_iteration=10,
                      n_task_slots=3, max_time=40.0), "alliance"),
    ("thesis-2", dict(n_robots=3, n_tasks=30, schedule="start_gaps", latency=0.35,
                      inbox_size=2, beacon_period=1.0), "alliance"),
    ("thesis-1", dict(n_robots=3, work_time=[5.0, 10.0, 3.0], broadcast_period=0.1), "random"),
    ("thesis-1", dict(n_robots=4, loss_prob=0.3), "alliance"),
    ("thesis-2", dict(n_robots=3, n_tasks=20, comm_range=4.0, loss_prob=0.2, jitter=0.3,
                      robot_positions=[[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]],
                      latency=0.15, beacon_period=1.0), "alliance"),
    ("thesis-1", dict(n_robots=3, loss_model="gilbert_elliott", ge_p_good_to_bad=0.1,
                      ge_p_bad_to_good=0.2, ge_loss_bad=1.0), "alliance"),
    ("thesis-1", dict(n_robots=3, task_expiry=2.0, loss_prob=0.4, beacon_period=4.0),
     "alliance"),
    ("thesis-1", dict(n_robots=3, work_model="thesis", loss_prob=0.2, faults=[
        {"kind": "slow", "robot": 0, "at": 5.0, "factor": 0.5},
        {"kind": "radio", "robot": 1, "at": 8.0, "duration": 20.0},
        {"kind": "stall", "robot": 2, "at": 15.0, "duration": 10.0},
        {"kind": "fail", "robot": 1, "at": 60.0}]), "alliance"),
    ("thesis-1", dict(n_robots=4, mttf=40.0, mttr=8.0, jitter=0.3, faults=[
        {"kind": "join", "robot": 3, "after_tasks": 5}]), "random"),
], ids=["plain", "thesis-few-slots-truncated", "latency-beacons", "random-policy", "loss",
        "range-loss-jitter", "gilbert-elliott", "task-expiry", "scheduled-faults",
        "random-faults-join"])
def test_timed_batch_of_one_matches_the_world_step(preset, kw, policy):
    """The compiled env runs its steps on the batch step with a batch of one
    (``env.fast_path``: any radio channel, task expiry and faults, whose steps it hands
    to the Python step). Every step's observations, rewards, flags and world state equal
    those of ``TimedWorld.step`` called from Python (``allow_fast = False``), compiled
    and as Python."""
    from alliance_marl.policies.registry import make_policy

    envs = [timed_tasks_v0.parallel_env(preset, **kw),
            timed_tasks_v0.parallel_env(preset, **kw, kernels="python"),
            timed_tasks_v0.parallel_env(preset, **kw)]
    envs[0].unwrapped.allow_fast = False
    envs[1].unwrapped.allow_fast = False
    pols = [make_policy(policy, env) for env in envs]
    obs = []
    for env, pol in zip(envs, pols, strict=True):
        pol.reset(seed=4)
        obs.append(env.reset(seed=4)[0])
    assert [e.unwrapped.fast_path for e in envs] == [False, False, True]
    steps = 0
    while envs[0].agents:
        acts = [pol.act(o) for pol, o in zip(pols, obs, strict=True)]
        assert acts[0] == acts[1] == acts[2], f"step {steps}"
        outs = [env.step(a) for env, a in zip(envs, acts, strict=True)]
        h = [hashlib.sha256() for _ in outs]
        for hh, out in zip(h, outs, strict=True):
            _digest(hh, out[0], out[1])
        for e, o, hh in zip(envs[1:], outs[1:], h[1:], strict=True):
            assert h[0].digest() == hh.digest() and outs[0][2:] == o[2:], f"step {steps}"
            assert _world_state(envs[0].unwrapped.world) == _world_state(e.unwrapped.world)
        obs = [out[0] for out in outs]
        steps += 1
    assert not envs[1].agents and not envs[2].agents
    m = [repr(sorted(env.unwrapped.metrics().items())) for env in envs]
    assert m[0] == m[1] == m[2] and envs[0].unwrapped.world.n_completed > 0
    solo, faults = envs[2].unwrapped._solo, envs[0].unwrapped.world.faults
    assert solo.compiled_steps + solo.python_steps == steps
    if faults.any_fault:  # the steps with a fault or team change, and only those, in Python
        assert len(faults.log) >= 4 and 0 < solo.python_steps <= len(faults.log)
    else:
        assert solo.python_steps == 0
    counts = envs[0].unwrapped.world.radio.counts  # what is compared did happen
    if "loss_prob" in kw or "loss_model" in kw:
        assert counts["messages_lost"] > 0 and counts["announcements_lost"] > 0
    if "comm_range" in kw:
        assert counts["messages_out_of_range"] > 0
    if "task_expiry" in kw:  # tasks were forgotten, and heard of again
        assert envs[0].unwrapped.metrics()["activations"] > envs[0].unwrapped.world.n_tasks


def test_timed_batch_step_scope():
    env = timed_tasks_v0.parallel_env("thesis-1", n_robots=3, kernels="python")
    env.reset(seed=0)
    assert not env.unwrapped.fast_path
    for ok in ({}, dict(loss_prob=0.1, comm_range=5.0, jitter=0.2),
               dict(loss_model="gilbert_elliott"), dict(task_expiry=3.0), dict(mttf=50.0),
               dict(faults=[{"kind": "fail", "robot": 1, "at": 5.0}])):
        env = timed_tasks_v0.parallel_env("thesis-1", n_robots=3, kernels="numba", **ok)
        env.reset(seed=0)
        assert env.unwrapped.fast_path, ok


def test_kernels_option_is_validated():
    with pytest.raises(ConfigError, match="kernels"):
        OrchardConfig(kernels="cython")
    with pytest.raises(ConfigError, match="timed.kernels"):
        TimedTasksConfig(kernels="fortran")
    with pytest.raises(ConfigError, match="kernels = 'numpy'.*'python' runs them uncompiled"):
        OrchardConfig(kernels="numpy")
    assert not orchard_v0.parallel_env("small", kernels="python").unwrapped.world.backend.compiled
    assert orchard_v0.parallel_env("small", kernels="auto").unwrapped.world.backend.compiled
    assert not timed_tasks_v0.parallel_env("thesis-1", kernels="python").unwrapped.world.compiled


def test_unknown_kernel_is_refused():
    with pytest.raises(KeyError, match="no kernel 'warp_drive'"):
        kernels.kernel("warp_drive")
