"""pybullet backend: differential-drive robots on wheels among static trees and pickers.

Select it with ``physics="bullet"`` (``pip install 'alliance_marl[bullet]'``). Same
interface and conventions as :mod:`alliance_marl.envs.backends.kinematic`. One
DIRECT client per backend; every call passes ``physicsClientId``; ``close()``
disconnects.

- **Bodies** (:mod:`.bullet_bodies`, built with ``createMultiBody``): each robot is a
  chassis cylinder of ``robot_radius`` on two velocity-motor wheels (``wheel_radius``,
  ``axle`` apart, friction ``bullet_wheel_friction``) and two frictionless casters,
  mass ``bullet_mass``. Trees are static cylinders, pickers static boxes (moved with
  ``resetBasePositionAndOrientation``), the field edges static walls (they block but
  are not counted as collisions), bases visual markers without collision.
- **Commands**: ``(v, ω)`` become wheel speeds ``v_R = v + ωL/2``, ``v_L = v − ωL/2``,
  ``φ̇ = v_wheel / R``. The motor torque is limited so that the robot accelerates at
  about ``bullet_motor_accel`` [m/s²] (default 4).
- **Time**: an env step of ``dt`` is ``n = max(1, round(dt * physics_rate))`` physics
  steps of ``dt / n`` (``physics_rate`` default 240 Hz), taken by one ``stepSimulation``
  call (pybullet's ``numSubSteps``; the motor torque limit is scaled to match).
- **Sensors**: the pose is the chassis (x, y, yaw). Proximity rays use the kinematic
  layout (``ray_offsets``): one ``rayTestBatch`` from the robots' centres against the
  static bodies (trees, pickers, walls); the other robots' chassis, upright cylinders,
  are intersected analytically as discs at their Bullet poses (the same reading a ray
  would give an upright chassis; robot multibodies are kept out of the ray queries
  because each ray near one costs pybullet ~6 µs). Reading: free distance from the
  robot's edge, clipped to ``[0, ray_range]``.
- **Collisions** are physical. After each env step every robot's chassis contacts
  (``getContactPoints`` on the base link; wheels only touch the ground) are sorted
  into tree / robot / picker / wall. As in the kinematic backend an event is counted
  for a robot commanded to move (``v != 0``) that touches a class it did not touch on
  the previous step.
- **Presence**: robots with ``present`` False are parked far outside the field, each
  on its own spot; their ``pose`` keeps the last in-field value (or what
  :meth:`place` set), where they reappear.
- **Sleeping**: a robot without a command for ``SLEEP_AFTER`` steps, at rest and
  touching nothing, is put to sleep (Bullet skips it: waiting, loading and
  unloading robots cost nothing); Bullet's own sleep timer is off, so sleeping is
  decided here only.
- **Determinism**: :meth:`reset` rebuilds the simulation from scratch, so a reset
  gives the same trajectory whatever ran before. Pickling serialises the dynamics
  world (``saveBullet``) and restores it into a new client; the live simulation is
  restored from the same snapshot, so original and copy continue bit-identically.

Agreement with the kinematic backend (default config, 240 Hz; pinned in
``tests/envs/test_bullet.py``): straight line at v_max within 0.15 m (the
acceleration lag v_max²/(2a) ≈ 0.125 m), turn in place at w_max within 0.2 rad, a
task-mode go-to-goal completes within 2 s of the kinematic time, square-on proximity
readings of trees and walls within 1 mm (grazing rays on tree cylinders within ~1 cm;
other robots read exactly as in the kinematic backend), and a robot driven into a
tree stops within 0.02 m of the contact distance.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from alliance_marl.envs.backends import bullet_bodies as bb
from alliance_marl.envs.backends.base import MotionResult, ray_offsets
from alliance_marl.envs.config import ConfigError

INSTALL_HINT = "pip install 'alliance_marl[bullet]'"
PARK_X, PARK_Y, PARK_GAP = -1000.0, -1000.0, 5.0  # parking lot of absent bodies [m]
SOLVER_ITERATIONS = 10  # per physics step (pybullet's default 50 buys nothing here)
CONTACT_TOL = 1e-3  # [m] a contact point closer than this counts as touching
SLEEP_AFTER = 5  # env steps without a command after which a robot at rest may sleep
REST_TOL = 1e-4  # [m], [rad] per env step: "at rest"
DEFAULTS = {"bullet_mass": 10.0, "bullet_wheel_friction": 1.0, "physics_rate": 240.0,
            "bullet_motor_accel": 4.0}


def _import_pybullet():
    try:
        import pybullet
    except ImportError as exc:
        raise ImportError(f"orchard.physics = 'bullet' needs pybullet: {INSTALL_HINT}") from exc
    return pybullet


def bullet_params(cfg) -> dict[str, float]:
    """The pybullet-only settings of ``cfg`` (config fields when present, else the
    defaults in ``DEFAULTS``), validated."""
    out = {k: float(getattr(cfg, k, v)) for k, v in DEFAULTS.items()}
    for k, v in out.items():
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"orchard.{k} = {v!r}: expected a finite number > 0")
    if out["physics_rate"] * cfg.dt < 1 - 1e-9:
        raise ConfigError(f"orchard.physics_rate = {out['physics_rate']!r}: expected at least "
                         f"one physics step per env step (>= 1/dt = {1 / cfg.dt})")
    return out


class BulletBackend:
    """pybullet implementation of :class:`~alliance_marl.envs.backends.base.Backend`.

    One DIRECT client per instance; every call passes ``physicsClientId``.
    ``close()`` disconnects (also done when the object is garbage-collected)."""

    name = "bullet"

    def __init__(self, cfg, layout) -> None:
        self._p = _import_pybullet()
        self.cfg = cfg
        self.lay = layout
        self.params = bullet_params(cfg)
        n = cfg.n_robots
        self.n = n
        self.r = float(cfg.robot_radius)
        self.ray_offsets = ray_offsets(cfg)
        self.ray_range = float(cfg.ray_range)
        self.wheel_radius = float(cfg.wheel_radius)
        self.axle = float(cfg.axle)
        self.pose = np.zeros((n, 3))
        self.picker_xy = np.zeros((0, 2))
        self.cid = -1
        self._built = False
        self._connect()

    # ------------------------------------------------------------------ client
    def _connect(self) -> None:
        p = self._p
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:  # pragma: no cover - pybullet ran out of clients
            raise RuntimeError("pybullet.connect(DIRECT) failed (too many open clients? "
                               "close() environments you no longer need)")

    def _build(self, pose: np.ndarray, picker_xy: np.ndarray) -> None:
        """(Re)create the whole world: same call order every time (determinism)."""
        p, cid, cfg, lay = self._p, self.cid, self.cfg, self.lay
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS,
                                    enableConeFriction=0, deterministicOverlappingPairs=1,
                                    physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        self._set_substeps(cfg.dt)
        self.ground = bb.build_ground(p, cid, lay.width, lay.height)
        self.walls = bb.build_walls(p, cid, lay.width, lay.height)
        self.trees = bb.build_trees(p, cid, lay.tree_xy, lay.tree_radius)
        self.bases = bb.build_bases(p, cid, lay.base_xy, cfg.base_radius)
        self.pickers = bb.build_pickers(p, cid, picker_xy, cfg.picker_radius)
        self.picker_xy = np.array(picker_xy, dtype=np.float64).reshape(-1, 2)
        mass = self.params["bullet_mass"]
        self.robots = [
            bb.build_robot(p, cid, radius=self.r, wheel_radius=self.wheel_radius,
                           axle=self.axle, mass=mass,
                           wheel_friction=self.params["bullet_wheel_friction"], pose=pose[i],
                           colour=bb.ROBOT_COLOURS[i % len(bb.ROBOT_COLOURS)])
            for i in range(self.n)]
        total = mass + 2 * bb.WHEEL_MASS + 2 * bb.CASTER_MASS
        # wheel torque limit: the pair can accelerate the robot at bullet_motor_accel
        self._torque = total * self.params["bullet_motor_accel"] * self.wheel_radius / 2
        self._class: dict[int, int] = {}
        for b in self.trees:
            self._class[b] = 0
        for b in self.robots:
            self._class[b] = 1
        for b in self.pickers:
            self._class[b] = 2
        self._parked = np.zeros(self.n, dtype=bool)
        self._present_key: bytes | None = None  # ``present`` as last synchronised
        self._present_idx = list(range(self.n))
        self._eye = np.eye(self.n, dtype=bool)
        self._prev_hit = np.zeros((3, self.n), dtype=bool)
        self._cmd = np.full((self.n, 2), np.nan)
        self._idle = np.zeros(self.n, dtype=np.int64)
        self._asleep = np.zeros(self.n, dtype=bool)
        self._touch = np.zeros((4, self.n), dtype=bool)  # last step's chassis contacts
        for i in range(self.n):
            self._drive(i, 0.0, 0.0)
            self._set_sleep(i, False)
        self._pose0 = np.array(pose, dtype=np.float64)
        self._picker0 = self.picker_xy.copy()
        self._dirty = True
        self._built = True

    def _ensure_client(self) -> None:
        if self.cid < 0 or not self._p.isConnected(physicsClientId=self.cid):
            self._connect()
            self._built = False

    # ------------------------------------------------------------------ Backend API
    def reset(self, pose: np.ndarray, picker_xy: np.ndarray) -> None:
        self._ensure_client()
        self.pose = np.array(pose, dtype=np.float64).reshape(self.n, 3)
        self._build(self.pose, np.asarray(picker_xy, dtype=np.float64).reshape(-1, 2))

    def move_pickers(self, picker_xy: np.ndarray) -> None:
        p, cid = self._p, self.cid
        xy = np.array(picker_xy, dtype=np.float64).reshape(-1, 2)
        if len(xy) > len(self.pickers):  # more pickers than bodies: add bodies
            extra = bb.build_pickers(p, cid, xy[len(self.pickers):], self.cfg.picker_radius)
            for b in extra:
                self._class[b] = 2
            self.pickers += extra
        z = bb.PICKER_HEIGHT / 2
        for i, b in enumerate(self.pickers):
            if i < len(xy):
                if i < len(self.picker_xy) and np.array_equal(xy[i], self.picker_xy[i]):
                    continue
                pos = [float(xy[i, 0]), float(xy[i, 1]), z]
            else:  # fewer pickers now: park the spare bodies
                pos = [PARK_X - PARK_GAP * i, PARK_Y + 50.0, z]
            p.resetBasePositionAndOrientation(b, pos, [0, 0, 0, 1], physicsClientId=cid)
            self._dirty = True
        self.picker_xy = xy

    def place(self, robot: int, pose: np.ndarray) -> None:
        self.pose[robot] = pose
        if not self._parked[robot]:
            self._teleport(robot, self.pose[robot])

    def _teleport(self, i: int, pose) -> None:
        p, cid, b = self._p, self.cid, self.robots[i]
        x, y, th = (float(v) for v in pose)
        p.resetBasePositionAndOrientation(b, [x, y, self.wheel_radius], bb.yaw_quat(th),
                                          physicsClientId=cid)
        p.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j in (0, 1):
            p.resetJointState(b, j, 0.0, 0.0, physicsClientId=cid)
        self._drive(i, 0.0, 0.0)
        self._idle[i] = 0
        self._set_sleep(i, False)
        self._touch[:, i] = True  # unknown until the next step: assume the worst
        self._dirty = True

    def _set_substeps(self, dt: float) -> None:
        """One ``stepSimulation`` call advances ``dt`` in ``n_sub`` physics steps (one
        call instead of ``n_sub`` saves pybullet's per-call cost). pybullet limits a
        velocity motor's impulse per physics step to ``force * fixedTimeStep``, and
        ``fixedTimeStep`` is now ``dt``: :meth:`_drive` divides the torque by ``n_sub``
        so that the limit stays ``torque * dt / n_sub``."""
        self._dt = dt
        n_sub = max(1, int(round(dt * self.params["physics_rate"])))
        if getattr(self, "n_sub", n_sub) != n_sub and hasattr(self, "_cmd"):
            self._cmd[:] = np.nan  # re-send the motor commands with the new scaling
        self.n_sub = n_sub
        self._p.setPhysicsEngineParameter(fixedTimeStep=dt, numSubSteps=n_sub,
                                          physicsClientId=self.cid)

    def _set_sleep(self, i: int, asleep: bool) -> None:
        """Put robot ``i`` to sleep (Bullet skips it until something touches it) or keep
        it awake with Bullet's own sleep timer disabled, so that whether a body sleeps
        is decided here only (and survives pickling)."""
        p = self._p
        state = (p.ACTIVATION_STATE_ENABLE_SLEEPING | p.ACTIVATION_STATE_SLEEP if asleep else
                 p.ACTIVATION_STATE_WAKE_UP | p.ACTIVATION_STATE_DISABLE_SLEEPING)
        p.changeDynamics(self.robots[i], -1, activationState=state, physicsClientId=self.cid)
        self._asleep[i] = asleep

    def _sync_present(self, present: np.ndarray) -> None:
        """Park robots that left the field, bring back those that (re)appeared; keeps
        ``_present_idx``, the indices of the present robots."""
        present = np.asarray(present, dtype=bool)
        key = present.tobytes()
        if key == self._present_key:
            return
        self._present_key = key
        self._present_idx = np.flatnonzero(present).tolist()
        change = np.flatnonzero(present == self._parked)
        for i in change.tolist():
            if present[i]:
                self._parked[i] = False
                self._teleport(i, self.pose[i])
            else:
                self._parked[i] = True
                self._teleport(i, (PARK_X - PARK_GAP * i, PARK_Y, 0.0))
                self._set_sleep(i, True)
                self._prev_hit[:, i] = False

    def _drive(self, i: int, v: float, w: float) -> None:
        if self._cmd[i, 0] == v and self._cmd[i, 1] == w:
            return
        self._cmd[i] = v, w
        half = w * self.axle / 2
        rw = self.wheel_radius
        self._p.setJointMotorControlArray(
            self.robots[i], [0, 1], self._p.VELOCITY_CONTROL,
            targetVelocities=[(v - half) / rw, (v + half) / rw],
            forces=[self._torque / self.n_sub] * 2, physicsClientId=self.cid)

    def step(self, v: np.ndarray, w: np.ndarray, present: np.ndarray,
             dt: float) -> MotionResult:
        p, cid = self._p, self.cid
        present = np.asarray(present, dtype=bool)
        self._sync_present(present)
        if dt != self._dt:  # another dt than cfg.dt (before the motors: torque scaling)
            self._set_substeps(dt)
        cmd = present & ((v != 0) | (w != 0))
        vl, wl, idx = v.tolist(), w.tolist(), self._present_idx
        for i in idx:
            self._drive(i, vl[i], wl[i])
            if cmd[i] and self._asleep[i]:
                self._set_sleep(i, False)
        p.stepSimulation(physicsClientId=cid)  # n_sub physics steps
        self._dirty = False
        old = self.pose
        new = old.copy()
        for i in idx:
            pos, q = p.getBasePositionAndOrientation(self.robots[i], physicsClientId=cid)
            qx, qy, qz, qw = q
            new[i] = pos[0], pos[1], math.atan2(2 * (qw * qz + qx * qy),
                                                1 - 2 * (qy * qy + qz * qz))
        self.pose = new
        d = new[:, :2] - old[:, :2]
        dth = (new[:, 2] - old[:, 2] + np.pi) % (2 * np.pi) - np.pi
        mid = old[:, 2] + dth / 2
        along = d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid)
        dist = np.hypot(d[:, 0], d[:, 1])
        touch = self._contacts()
        self._touch = touch
        hits = touch[:3] & (present & (v != 0))
        rising = hits & ~self._prev_hit
        self._prev_hit = hits
        self._sleep_idle(present, cmd, touch.any(axis=0), dist, np.abs(dth))
        return MotionResult(v=np.where(present, along / dt, 0.0),
                            w=np.where(present, dth / dt, 0.0), distance=dist,
                            hit_tree=rising[0], hit_robot=rising[1], hit_picker=rising[2])

    def _sleep_idle(self, present, cmd, touching, dist, turn) -> None:
        """Robots idle for ``SLEEP_AFTER`` steps, at rest and touching nothing but the
        ground sleep (Bullet skips them: idle robots cost nothing); every other robot is
        awake. Re-asserted every step, so a sleeper that a teammate bumped is woken."""
        idle = present & ~cmd
        self._idle = np.where(idle, self._idle + 1, 0)
        rest = (dist < REST_TOL) & (turn < REST_TOL) & ~touching
        want = idle & (self._idle >= SLEEP_AFTER) & rest
        for i in np.flatnonzero(want | (self._asleep & present)).tolist():
            self._set_sleep(i, bool(want[i]))

    def _contacts(self) -> np.ndarray:
        """(4, R) bool: present robot ``i`` touches a tree / robot / picker / wall."""
        hits = np.zeros((4, self.n), dtype=bool)
        p, cid, cls = self._p, self.cid, self._class
        for i in self._present_idx:
            for c in p.getContactPoints(bodyA=self.robots[i], linkIndexA=-1,
                                        physicsClientId=cid):
                if c[8] < CONTACT_TOL:
                    hits[cls.get(c[2], 3), i] = True
        return hits

    def proximity(self, present: np.ndarray) -> np.ndarray:
        present = np.asarray(present, dtype=bool)
        self._sync_present(present)
        if self._dirty:  # bodies were teleported: refresh the broadphase for the rays
            self._p.performCollisionDetection(physicsClientId=self.cid)
            self._dirty = False
        p = self.pose
        n, r, rng = self.n, self.r, self.ray_range
        ang = p[:, 2:3] + self.ray_offsets  # (R, K)
        k = ang.shape[1]
        direc = np.zeros((n, k, 3))
        direc[..., 0] = np.cos(ang)
        direc[..., 1] = np.sin(ang)
        centre = np.empty((n, 1, 3))
        centre[:, 0, :2] = p[:, :2]
        centre[:, 0, 2] = bb.RAY_Z
        # static bodies: rays from the robot's centre (robots are invisible to rays, so
        # its own chassis is never hit; a body touching the robot may reach over its
        # edge and reads 0)
        end = centre + (r + rng) * direc
        hit = self._p.rayTestBatch(np.repeat(centre, k, axis=1).reshape(-1, 3).tolist(),
                                   end.reshape(-1, 3).tolist(), numThreads=1,
                                   collisionFilterMask=bb.RAY_MASK, physicsClientId=self.cid)
        d = np.array([h[2] for h in hit]).reshape(n, k) * (r + rng) - r
        if n > 1:  # the other robots' chassis: upright discs at their Bullet poses
            rel = p[None, :, :2] - p[:, None, :2]  # (R, R, 2): rel[i, j] = xy_j - xy_i
            c2 = (rel * rel).sum(axis=2) - r * r
            c2[self._eye | ~present[None, :]] = np.inf  # never itself or absent robots
            if c2.min() < (2 * r + rng) ** 2 - r * r:  # a disc within ray reach
                b = direc[..., :2] @ rel.transpose(0, 2, 1)  # (R, K, R)
                disc = b * b - c2[:, None, :]
                t = np.where((disc >= 0) & (b > 0), b - np.sqrt(np.abs(disc)) - r, np.inf)
                d = np.minimum(d, t.min(axis=2))
        return np.minimum(np.maximum(d, 0.0), rng)

    # ------------------------------------------------------------------ rendering
    def render_rgb(self, width: int = 320, height: int = 240, view: str = "top",
                   robot: int = 0) -> np.ndarray:
        """A camera image ``(height, width, 3)`` uint8 from the CPU TinyRenderer.

        ``view="top"``: the whole field from above (+y up in the image);
        ``view="chase"``: behind and above ``robot``, looking along its heading."""
        if view == "chase" and not 0 <= robot < self.n:
            raise ValueError(f"render_rgb robot = {robot!r}: expected 0 <= robot < {self.n}")
        if self.cid < 0:
            raise RuntimeError("render_rgb on a closed backend: reset() the env first")
        return bb.camera_image(self._p, self.cid, (self.lay.width, self.lay.height),
                               self.pose[robot] if view == "chase" else None,
                               int(width), int(height), view)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if getattr(self, "cid", -1) >= 0:
            try:
                if self._p.isConnected(physicsClientId=self.cid):
                    self._p.disconnect(physicsClientId=self.cid)
            except Exception:  # pragma: no cover - interpreter shutting down
                pass
        self.cid = -1
        self._built = False

    def __del__(self) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        snap = None
        if self._built and self.cid >= 0:
            snap = self._snapshot()
            # restore the live simulation from the same snapshot: state that saveBullet
            # does not carry (e.g. sleep bookkeeping inside Bullet) is then the same in
            # the original and in the copy, so both continue bit-identically
            self._restore(snap)
        d = {k: v for k, v in self.__dict__.items() if k != "_p"}
        d["cid"] = -1
        d["_snapshot"] = snap
        return d

    def __setstate__(self, d: dict[str, Any]) -> None:
        snap = d.pop("_snapshot", None)
        self.__dict__.update(d)
        self._p = _import_pybullet()
        self._connect()
        if snap is not None:
            self._restore(snap)
        else:
            self._built = False

    def _snapshot(self) -> dict[str, Any]:
        """Everything needed to rebuild the simulation bit-identically: the build
        inputs plus the serialised dynamics state (``saveBullet``)."""
        blob = bb.save_state(self._p, self.cid)
        return {"pose0": self._pose0, "picker_xy0": self._picker0,
                "n_extra_pickers": len(self.pickers) - len(self._picker0), "blob": blob,
                "parked": self._parked.copy(), "prev_hit": self._prev_hit.copy(),
                "cmd": self._cmd.copy(), "picker_xy": self.picker_xy.copy(),
                "idle": self._idle.copy(), "asleep": self._asleep.copy(),
                "touch": self._touch.copy(), "dt": self._dt}

    def _restore(self, snap: dict[str, Any]) -> None:
        pose_now = self.pose
        self._build(snap["pose0"], snap["picker_xy0"])
        if snap["n_extra_pickers"]:
            extra = bb.build_pickers(self._p, self.cid,
                                     np.zeros((snap["n_extra_pickers"], 2)),
                                     self.cfg.picker_radius)
            for b in extra:
                self._class[b] = 2
            self.pickers += extra
        bb.restore_state(self._p, self.cid, snap["blob"])
        self.pose = pose_now
        self.picker_xy = snap["picker_xy"]
        self._parked = snap["parked"]
        self._present_key = None
        self._prev_hit = snap["prev_hit"]
        self._set_substeps(snap["dt"])
        self._cmd[:] = np.nan
        for i, (v, w) in enumerate(snap["cmd"].tolist()):
            if not math.isnan(v):
                self._drive(i, v, w)
            self._set_sleep(i, bool(snap["asleep"][i]))
        self._idle = snap["idle"]
        self._touch = snap["touch"]
        self._dirty = True
