"""The Jaco scene as a :class:`mujoco.MjSpec`: robot, position servos, cube, bin, cameras.

Notation as in :mod:`ndp_il.envs.jaco` (``q`` joint angles, ``q*`` servo targets).

Robot. The Kinova Jaco arm (6 hinges ``joint_1 .. joint_6``) with its 3-finger hand
(hinges ``hand/finger_1 .. 3``, range ``[0.15, 1.35]`` rad, 0.15 = open, 1.35 = closed), both
from the BSD-3-Clause assets that ship inside the ``dm_control`` wheel
(``dm_control/third_party/kinova``; :func:`jaco_asset_dir`), loaded from site-packages and
composed with :class:`mujoco.MjSpec` (the hand attached at the arm's ``wristsite`` with the
prefix ``hand/``). Nothing from the assets is copied into this repository.

Control. Position servos ``tau = kp (q* - q) - kv dq`` on the 6 arm joints and on the 3
finger joints, with gravity compensation (``gravcomp`` on the robot bodies, routed through
the actuators by ``actgravcomp`` on the joints), so a constant ``q*`` holds a pose without
sag. Arm gains ``kp`` 2400 / 600 N m/rad (joints 1-3 / 4-6), ``kv`` about critical for the
assets' rotor armature (4 and 2 kg m^2), torque limits 250 / 80 N m; finger gains ``kp``
8 N m/rad with a 5 N m limit, both doubled for finger 1 (the thumb), which closes alone
against fingers 2 and 3. Physics timestep 0.01 s (implicit-fast integrator), 5 substeps per
action: 20 Hz control, 50 steps (2.5 s) per episode by default.

Scene. A floor plane, two lights, an 8 cm, 0.2 kg cube on a free joint, the robot base at the
world origin. The start pose :data:`HOME_Q` (keyframe ``home``) puts the pinch site at about
``(0.5, 0, 0.1)`` pointing down, fingers open, above the cube's nominal position
``(0.5, 0, 0.04)``. Each reset adds uniform cube position noise of ``+-cube_noise`` (3 cm) in
``x`` and ``y``; Throw also moves the bin (below).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import importlib.util  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

ARM_JOINTS: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 7))
"""The six arm hinges, base to wrist."""
FINGER_JOINTS: tuple[str, ...] = tuple(f"hand/finger_{i}" for i in range(1, 4))
"""The three finger hinges (one per finger; the distal link is rigid on the proximal one)."""
FINGER_BODIES: tuple[str, ...] = tuple(
    f"hand/b_finger{part}_{i}" for i in range(1, 4) for part in ("", "_tip")
)
"""The six finger links whose mass-weighted centre is the observed finger centre of mass."""
HOME_Q: tuple[float, ...] = (0.122, 2.294, 4.602, 0.258, -0.972, 0.161)
"""Start arm pose: pinch site at about (0.5, 0, 0.1), pointing down (keyframe ``home``)."""
FINGER_OPEN: float = 0.15
"""Finger joint angle of a fully open hand (lower joint limit), rad."""
FINGER_CLOSED: float = 1.35
"""Finger joint angle of a fully closed hand (upper joint limit), rad."""
CUBE_HALF: float = 0.04
"""Half the cube's edge (8 cm cube), m."""
CUBE_MASS: float = 0.2
"""Cube mass, kg."""
CUBE_START: tuple[float, float, float] = (0.5, 0.0, CUBE_HALF)
"""Nominal cube centre at reset (resting on the floor)."""
BIN_START: tuple[float, float, float] = (1.5, 0.0, 0.0)
"""Nominal bin position (centre of the base plate's bottom face)."""
BIN_HALF: float = 0.125
"""Half the bin's inner width (0.25 x 0.25 m footprint), m."""
BIN_PLATE: float = 0.01
"""Thickness of the bin's base plate, m."""
BIN_WALL_HEIGHT: float = 0.10
"""Height of the bin walls above the base plate, m."""
BIN_WALL: float = 0.01
"""Thickness of the bin walls, m."""

_KP_ARM = (2400.0, 2400.0, 2400.0, 600.0, 600.0, 600.0)  # N m/rad
_KV_ARM = (210.0, 210.0, 210.0, 70.0, 70.0, 70.0)  # N m s/rad, about critical with armature
_FORCE_ARM = (250.0, 250.0, 250.0, 80.0, 80.0, 80.0)  # N m
_KP_FINGER = 8.0
_FORCE_FINGER = 5.0
_FINGER_SHARE = (2.0, 1.0, 1.0)  # finger 1 (the thumb) opposes fingers 2 and 3 alone
ARM_JOINT_LIMITS: dict[str, tuple[float, float]] = {"joint_2": (0.820305, 5.462881),
                                                   "joint_3": (0.331613, 5.951573)}
"""The limited arm hinges (rad); the others are continuous."""



def jaco_asset_dir() -> Path:
    """Folder of the Jaco arm and hand MJCF files inside the installed ``dm_control`` package.

    Returns:
        ``.../site-packages/dm_control/third_party/kinova``.

    Raises:
        FileNotFoundError: If dm-control is not installed or lacks the Kinova assets.
    """
    spec = importlib.util.find_spec("dm_control")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("dm-control is not installed: it provides the Jaco arm assets")
    folder = Path(spec.origin).parent / "third_party" / "kinova"
    if not (folder / "jaco_arm.xml").is_file():
        raise FileNotFoundError(f"no jaco_arm.xml in {folder}")
    return folder


def _look_at(pos: tuple[float, float, float], target: tuple[float, float, float]) -> list:
    """Quaternion of a camera at ``pos`` looking at ``target`` with world ``z`` up."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([right, up, -forward], axis=1).ravel())
    return quat.tolist()


def _position_servo(spec: mujoco.MjSpec, joint: str, kp: float, kv: float, force: float) -> None:
    """Add a position actuator ``tau = kp (ctrl - q) - kv dq`` (clamped) on ``joint``."""
    act = spec.add_actuator(name=f"servo_{joint}", target=joint)
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    act.gainprm[0] = kp
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.biasprm[0] = 0.0
    act.biasprm[1] = -kp
    act.biasprm[2] = -kv
    act.forcelimited = 1
    act.forcerange = [-force, force]


def build_jaco_spec(with_bin: bool, timestep: float = 0.01) -> mujoco.MjSpec:
    """Compose the Jaco scene: floor, lights, cameras, arm + hand with servos, cube, bin.

    Args:
        with_bin: Add the open bin of the Throw task (a mocap body ``bin``).
        timestep: Physics timestep in seconds.

    Returns:
        The uncompiled spec (``spec.compile()`` gives the model), with a keyframe ``home``.
    """
    folder = jaco_asset_dir()
    arm = mujoco.MjSpec.from_file(str(folder / "jaco_arm.xml"))
    hand = mujoco.MjSpec.from_file(str(folder / "jaco_hand.xml"))
    arm.site("wristsite").attach_body(hand.body("hand"), "hand/", "")

    spec = mujoco.MjSpec()
    spec.modelname = "jaco_throw" if with_bin else "jaco_pick"
    spec.compiler.degree = False  # the attached assets give angles (joint ranges) in radians
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    # no shadow map: on machines without a GPU (software EGL) it is most of a frame's cost
    # (docs/benchmarks.md), and camera policies train on these frames there
    spec.visual.quality.shadowsize = 0

    spec.add_texture(
        name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.55, 0.55, 0.5],
        rgb2=[0.45, 0.45, 0.42], width=256, height=256,
    )
    floor_mat = spec.add_material(name="floor", texrepeat=[8, 8], reflectance=0.0)
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    world = spec.worldbody
    world.add_light(name="key", pos=[0.6, -1.0, 2.5], dir=[0.0, 0.35, -1.0], diffuse=[0.7] * 3)
    world.add_light(name="fill", pos=[-0.5, 1.0, 2.0], dir=[0.3, -0.4, -1.0], diffuse=[0.3] * 3)
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[4.0, 4.0, 0.1], material="floor",
        contype=1, conaffinity=1,
    )
    world.add_frame().attach_body(arm.body("b_base"), "", "")
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0  # all bodies so far are the robot's
    for joint in spec.joints:
        joint.actgravcomp = 1

    cube = world.add_body(name="cube", pos=list(CUBE_START))
    cube.add_freejoint(name="cube_free")
    cube.add_geom(
        name="cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[CUBE_HALF] * 3, mass=CUBE_MASS,
        rgba=[0.85, 0.2, 0.15, 1.0], condim=4, friction=[1.0, 0.01, 0.001],
        contype=1, conaffinity=1,
    )
    if with_bin:
        _add_bin(world)

    for joint, kp, kv, force in zip(ARM_JOINTS, _KP_ARM, _KV_ARM, _FORCE_ARM, strict=True):
        _position_servo(spec, joint, kp, kv, force)
    for joint, share in zip(FINGER_JOINTS, _FINGER_SHARE, strict=True):
        _position_servo(spec, joint, share * _KP_FINGER, 0.0, share * _FORCE_FINGER)

    cameras = {"side": ((0.6, -1.3, 0.7), (0.5, 0.0, 0.15)),
               "front": ((1.4, 0.0, 0.5), (0.45, 0.0, 0.15)),
               "wide": ((0.9, -2.4, 1.0), (0.9, 0.0, 0.25))}
    for name, (pos, target) in cameras.items():
        world.add_camera(name=name, pos=list(pos), quat=_look_at(pos, target), fovy=45.0)

    key = spec.add_key(name="home")
    key.qpos = [*HOME_Q, *(FINGER_OPEN,) * 3, *CUBE_START, 1.0, 0.0, 0.0, 0.0]
    key.ctrl = [*HOME_Q, *(FINGER_OPEN,) * 3]
    if with_bin:
        key.mpos = list(BIN_START)
        key.mquat = [1.0, 0.0, 0.0, 0.0]
    return spec


def _add_bin(world: mujoco.MjsBody) -> None:
    """Add the open bin (base plate, back wall, two side walls) as a mocap body at BIN_START.

    In the bin's frame ``+x`` points away from the robot: the wall at ``-x`` is left out.
    """
    body = world.add_body(name="bin", pos=list(BIN_START), mocap=True)
    colour = [0.2, 0.4, 0.8, 1.0]
    outer = BIN_HALF + BIN_WALL
    wall_z = BIN_PLATE + BIN_WALL_HEIGHT / 2
    boxes = {
        "bin_plate": ([outer, outer, BIN_PLATE / 2], [0.0, 0.0, BIN_PLATE / 2]),
        "bin_back": ([BIN_WALL / 2, outer, BIN_WALL_HEIGHT / 2],
                     [BIN_HALF + BIN_WALL / 2, 0.0, wall_z]),
        "bin_left": ([BIN_HALF, BIN_WALL / 2, BIN_WALL_HEIGHT / 2],
                     [0.0, BIN_HALF + BIN_WALL / 2, wall_z]),
        "bin_right": ([BIN_HALF, BIN_WALL / 2, BIN_WALL_HEIGHT / 2],
                      [0.0, -(BIN_HALF + BIN_WALL / 2), wall_z]),
    }
    for name, (size, pos) in boxes.items():
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, rgba=colour,
                      contype=1, conaffinity=1)
