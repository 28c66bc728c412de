"""Body builders and client helpers for the pybullet backend (no URDF files: every
body is built with ``createMultiBody``). Every call takes the client id explicitly;
``p`` is the ``pybullet`` module.

Geometry (z up, metres):

- ground: an infinite plane; it touches wheels and casters only;
- robot: a chassis cylinder of radius ``robot_radius`` (``CHASSIS_BOTTOM`` to
  ``CHASSIS_BOTTOM + CHASSIS_HEIGHT`` above the ground) carried by two driven wheels
  (radius ``wheel_radius``, ``axle`` apart, revolute joints about the robot's y axis;
  a wheel collides as a sphere of that radius, which rolls exactly like a wheel on
  flat ground with one contact point, cheaper and smoother than a cylinder's
  several; it is drawn as a cylinder) and two frictionless sphere casters fore and
  aft. Bullet multiplies the friction of the two bodies in contact and the ground's
  is 1, so ``wheel_friction`` is the wheel–ground coefficient. The base frame sits on the axle,
  so the centre of mass is low and the robot stays level. Link 0 is the left wheel,
  link 1 the right wheel, link 2 the two casters;
- trees: static cylinders of ``tree_radius``; pickers: static boxes with half-extent
  ``picker_radius`` (the picker's circle is inscribed); field edges: static walls
  whose inner faces lie on the field boundary; bases: visual markers only.

Static bodies are plain rigid bodies (``useMaximalCoordinates``): a fixed-base
multibody costs a forward-dynamics pass per physics step, a static rigid body nothing.

Collision groups keep contact queries cheap and unambiguous: wheels and casters
touch only the ground, the chassis touches only obstacles and other chassis. So
every contact of a robot's base link (link -1) is a real collision. The proximity
rays (``RAY_MASK``) see only the static obstacles: robots are not in the rays' group
at all (a ray near a robot multibody costs about 6 µs in ``rayTestBatch`` even when
its mask would reject the robot; the backend reads robots as upright discs instead).
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np

# a ray query has Bullet's default filter group 1, so bit 1 in a body's mask means
# "visible to the proximity rays"; no body is in group 1
GROUP_RAYS, GROUP_GROUND, GROUP_WHEEL, GROUP_CHASSIS, GROUP_OBSTACLE = 1, 2, 4, 8, 16
RAY_MASK = GROUP_OBSTACLE

CHASSIS_BOTTOM = 0.03  # [m] ground clearance of the chassis
CHASSIS_HEIGHT = 0.30  # [m]
RAY_Z = CHASSIS_BOTTOM + CHASSIS_HEIGHT / 2  # [m] height of the proximity rays
WHEEL_WIDTH = 0.03  # [m]
WHEEL_SHAPE = "sphere"  # collision shape of a wheel: "sphere" or "cylinder"
WHEEL_MASS = 0.3  # [kg] each
CASTER_MASS = 0.05  # [kg] each
TREE_HEIGHT = 2.5  # [m]
PICKER_HEIGHT = 1.7  # [m]
WALL_HEIGHT = 1.0  # [m]
WALL_THICKNESS = 0.5  # [m]
TOP_FOV = 8.0  # [deg] vertical field of view of the top camera (nearly orthographic)

COLOURS = {
    "ground": (0.87, 0.80, 0.63, 1.0),
    "tree": (0.13, 0.47, 0.16, 1.0),
    "picker": (0.95, 0.55, 0.10, 1.0),
    "wall": (0.55, 0.45, 0.35, 1.0),
    "base": (0.15, 0.35, 0.85, 1.0),
    "wheel": (0.1, 0.1, 0.1, 1.0),
}
ROBOT_COLOURS = ((0.85, 0.15, 0.15, 1.0), (0.2, 0.6, 0.9, 1.0), (0.6, 0.3, 0.8, 1.0),
                 (0.95, 0.85, 0.2, 1.0), (0.3, 0.8, 0.5, 1.0), (0.9, 0.5, 0.7, 1.0))


def yaw_quat(theta: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``theta`` [rad] about z."""
    return 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)


def _filter(p, cid: int, body: int, link: int, group: int, mask: int) -> None:
    p.setCollisionFilterGroupMask(body, link, group, mask, physicsClientId=cid)


def build_ground(p, cid: int, width: float, height: float) -> int:
    col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[width / 2 + 2, height / 2 + 2, 0.005],
                              rgbaColor=COLOURS["ground"],
                              visualFramePosition=[0, 0, -0.005], physicsClientId=cid)
    body = p.createMultiBody(0, col, vis, basePosition=[width / 2, height / 2, 0],
                             useMaximalCoordinates=True, physicsClientId=cid)
    p.changeDynamics(body, -1, lateralFriction=1.0, contactProcessingThreshold=0.0,
                     physicsClientId=cid)
    _filter(p, cid, body, -1, GROUP_GROUND, GROUP_WHEEL)
    return body


def _static_batch(p, cid: int, col: int, vis: int, xyz: np.ndarray) -> list[int]:
    if len(xyz) == 0:
        return []
    pts = [list(map(float, q)) for q in xyz]
    if len(pts) == 1:
        ids = [p.createMultiBody(0, col, vis, basePosition=pts[0], useMaximalCoordinates=True,
                                 physicsClientId=cid)]
    else:
        ids = list(p.createMultiBody(0, col, vis, basePosition=pts[0], batchPositions=pts,
                                     useMaximalCoordinates=True, physicsClientId=cid))
    for b in ids:
        p.changeDynamics(b, -1, lateralFriction=0.5, restitution=0.0, physicsClientId=cid)
        _filter(p, cid, b, -1, GROUP_OBSTACLE, GROUP_CHASSIS | GROUP_RAYS)
    return ids


def build_trees(p, cid: int, tree_xy: np.ndarray, radius: float) -> list[int]:
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=TREE_HEIGHT,
                                 physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=TREE_HEIGHT,
                              rgbaColor=COLOURS["tree"], physicsClientId=cid)
    xyz = np.column_stack([tree_xy, np.full(len(tree_xy), TREE_HEIGHT / 2)])
    return _static_batch(p, cid, col, vis, xyz)


def build_pickers(p, cid: int, xy: np.ndarray, radius: float) -> list[int]:
    half = [radius, radius, PICKER_HEIGHT / 2]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=COLOURS["picker"],
                              physicsClientId=cid)
    xyz = np.column_stack([xy, np.full(len(xy), PICKER_HEIGHT / 2)])
    return _static_batch(p, cid, col, vis, xyz)


def build_walls(p, cid: int, width: float, height: float) -> list[int]:
    t, z = WALL_THICKNESS, WALL_HEIGHT / 2
    ids = []
    for cx, cy, hx, hy in ((-t / 2, height / 2, t / 2, height / 2 + t),
                           (width + t / 2, height / 2, t / 2, height / 2 + t),
                           (width / 2, -t / 2, width / 2 + t, t / 2),
                           (width / 2, height + t / 2, width / 2 + t, t / 2)):
        half = [hx, hy, z]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=COLOURS["wall"],
                                  physicsClientId=cid)
        ids += _static_batch(p, cid, col, vis, np.array([[cx, cy, z]]))
    return ids


def build_bases(p, cid: int, base_xy: np.ndarray, radius: float) -> list[int]:
    """Flat discs marking the unloading areas; no collision shape."""
    ids = []
    for x, y in base_xy:
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=0.01,
                                  rgbaColor=COLOURS["base"], physicsClientId=cid)
        ids.append(p.createMultiBody(0, -1, vis, basePosition=[float(x), float(y), 0.006],
                                     useMaximalCoordinates=True, physicsClientId=cid))
    return ids


def build_robot(p, cid: int, *, radius: float, wheel_radius: float, axle: float,
                mass: float, wheel_friction: float, pose, colour) -> int:
    """A differential-drive robot at ``pose = (x, y, θ)``; returns its body id."""
    R = wheel_radius
    zc = CHASSIS_BOTTOM + CHASSIS_HEIGHT / 2 - R  # chassis centre relative to the axle
    chassis_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius,
                                         height=CHASSIS_HEIGHT,
                                         collisionFramePosition=[0, 0, zc],
                                         physicsClientId=cid)
    chassis_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=CHASSIS_HEIGHT,
                                      rgbaColor=colour, visualFramePosition=[0, 0, zc],
                                      physicsClientId=cid)
    wheel_col = (p.createCollisionShape(p.GEOM_SPHERE, radius=R, physicsClientId=cid)
                 if WHEEL_SHAPE == "sphere" else
                 p.createCollisionShape(p.GEOM_CYLINDER, radius=R, height=WHEEL_WIDTH,
                                        physicsClientId=cid))
    wheel_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=R, length=WHEEL_WIDTH,
                                    rgbaColor=COLOURS["wheel"], physicsClientId=cid)
    # both casters in one link (a compound of two spheres on a fixed joint): one link
    # fewer to integrate than two caster links, and it keeps its own zero friction
    caster_x = max(radius - R - 0.02, R + 0.01)
    caster_col = p.createCollisionShapeArray(
        [p.GEOM_SPHERE, p.GEOM_SPHERE], radii=[R, R],
        collisionFramePositions=[[caster_x, 0, 0], [-caster_x, 0, 0]], physicsClientId=cid)
    # wheel frames: local z (the cylinder axis and the joint axis) along the robot's +y
    wq = p.getQuaternionFromEuler([-math.pi / 2, 0, 0])
    x, y, th = (float(v) for v in pose)
    body = p.createMultiBody(
        baseMass=mass, baseCollisionShapeIndex=chassis_col,
        baseVisualShapeIndex=chassis_vis, basePosition=[x, y, R],
        baseOrientation=yaw_quat(th),
        linkMasses=[WHEEL_MASS, WHEEL_MASS, 2 * CASTER_MASS],
        linkCollisionShapeIndices=[wheel_col, wheel_col, caster_col],
        linkVisualShapeIndices=[wheel_vis, wheel_vis, -1],
        linkPositions=[[0, axle / 2, 0], [0, -axle / 2, 0], [0, 0, 0]],
        linkOrientations=[wq, wq, [0, 0, 0, 1]],
        linkInertialFramePositions=[[0, 0, 0]] * 3,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 3,
        linkParentIndices=[0, 0, 0],
        linkJointTypes=[p.JOINT_REVOLUTE, p.JOINT_REVOLUTE, p.JOINT_FIXED],
        linkJointAxis=[[0, 0, 1]] * 3,
        physicsClientId=cid)
    p.changeDynamics(body, -1, lateralFriction=0.5, linearDamping=0.0, angularDamping=0.0,
                     physicsClientId=cid)
    # contactProcessingThreshold 0: the solver ignores the near-but-apart points a
    # rolling sphere leaves in its contact manifold (a large speed-up, same motion)
    for link, mu in ((0, wheel_friction), (1, wheel_friction), (2, 0.0)):
        p.changeDynamics(body, link, lateralFriction=mu, rollingFriction=0.0,
                         spinningFriction=0.0, contactProcessingThreshold=0.0,
                         physicsClientId=cid)
        _filter(p, cid, body, link, GROUP_WHEEL, GROUP_GROUND)
    _filter(p, cid, body, -1, GROUP_CHASSIS, GROUP_CHASSIS | GROUP_OBSTACLE)
    return body


# --------------------------------------------------------------------------- camera


def camera_image(p, cid: int, field: tuple[float, float], pose, width: int, height: int,
                 view: str) -> np.ndarray:
    """``(height, width, 3)`` uint8 image from the CPU TinyRenderer. ``view="top"``:
    the field ``(width, height)`` [m] from far above with a narrow field of view;
    ``view="chase"``: behind and above ``pose = (x, y, θ)``, looking along θ."""
    aspect = width / height
    if view == "top":
        cx, cy = field[0] / 2, field[1] / 2
        half = max(field[1] / 2, field[0] / 2 / aspect) * 1.04
        dist = half / math.tan(math.radians(TOP_FOV / 2))
        vm = p.computeViewMatrix([cx, cy, dist], [cx, cy, 0], [0, 1, 0], physicsClientId=cid)
        fov, near, far = TOP_FOV, dist - 5, dist + 1
    elif view == "chase":
        x, y, th = (float(v) for v in pose)
        c, s = math.cos(th), math.sin(th)
        vm = p.computeViewMatrix([x - 2.0 * c, y - 2.0 * s, 1.6], [x + 3.0 * c, y + 3.0 * s, 0.3],
                                 [0, 0, 1], physicsClientId=cid)
        fov, near, far = 70.0, 0.1, 100.0
    else:
        raise ValueError(f"render view = {view!r}: expected 'top' or 'chase'")
    pm = p.computeProjectionMatrixFOV(fov, aspect, near, far, physicsClientId=cid)
    _, _, rgba, _, _ = p.getCameraImage(width, height, vm, pm, renderer=p.ER_TINY_RENDERER,
                                        flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=cid)
    img = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
    return np.ascontiguousarray(img[..., :3])


# --------------------------------------------------------------------------- state


def save_state(p, cid: int) -> bytes:
    """The serialised dynamics world (``saveBullet``) as bytes."""
    fd, path = tempfile.mkstemp(suffix=".bullet")
    os.close(fd)
    try:
        p.saveBullet(path, physicsClientId=cid)
        with open(path, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(path)


def restore_state(p, cid: int, blob: bytes) -> None:
    """Load :func:`save_state` bytes into a world built with the same bodies in the
    same order."""
    fd, path = tempfile.mkstemp(suffix=".bullet")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        p.restoreState(fileName=path, physicsClientId=cid)
    finally:
        os.unlink(path)
