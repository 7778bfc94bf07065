"""Kinova Jaco Throw and Pick: joint-angle position control tasks in MuJoCo (gymnasium API).

The scene (robot, servos, cube, bin) is built in :mod:`ndp_il.envs.jaco_scene`; the scripted
controllers are in :mod:`ndp_il.envs.jaco_scripted`.

Notation (as in the NDP paper). ``s`` is the observation, ``a`` the action, ``q`` the joint
angles, ``q*`` the joint targets the position servos track, and ``y`` the robot state a
Dynamic Movement Primitive acts on (here ``y = q*``, the servo targets, which a policy moves
by bounded deltas).

Action ``a`` in ``Box(-1, 1, (7,), float32)``:

* ``a[0:6]``: deltas of the arm targets, ``q*_i <- clip(q*_i + max_delta * a_i)`` (clipped to
  the joint limits of ``joint_2`` / ``joint_3`` and to ``home +- pi`` for the continuous
  joints). ``max_delta`` is 0.1 rad per step (2 rad/s) for Pick and 0.2 rad per step (4 rad/s)
  for Throw: a throw of about 1 m needs a hand speed the slower setting cannot reach.
* ``a[6]``: finger command, absolute: -1 fully open (0.15 rad) .. +1 fully closed (1.35 rad),
  the same target for the three fingers.

Observation ``s`` (float32; :data:`OBS_LAYOUT` names the slices):

==========  =====  ======================================================================
slice       size   content
==========  =====  ======================================================================
0:6         6      arm joint angles ``q`` (rad)
6:9         3      finger joint angles (rad)
9:15        6      arm joint velocities (rad/s)
15:18       3      finger joint velocities (rad/s)
18:24       6      arm joint targets ``q*`` (rad), the state ``y`` the actions integrate
24          1      finger command in [-1, 1] (last ``a[6]``)
25:28       3      finger centre of mass (mass-weighted, the 3 proximal + 3 distal links), m
28:31       3      cube centre position, m
31          1      episode time ``t / max_steps`` in [0, 1] (``t`` = steps taken so far)
32:35       3      Throw only: vector from the cube centre to the bin target point, m
==========  =====  ======================================================================

The time entry makes the tasks Markov under their fixed horizon (the scripted throw is timed
by the step count, and a policy must know when the episode ends; without it the behaviour-
cloned throw expert reached 0.10 success).

Pick (:class:`JacoPickEnv`). Reward per step = the cube centre height ``z`` (m) while the cube
centre is within 0.15 m of the finger centre of mass, else 0. Success (``info["is_success"]``,
the predicate on the current state; the episode's success is its value at the last step): the
cube centre within 0.15 m of the finger centre of mass and higher than 0.08 m (the resting
height is 0.04 m), i.e. the cube is held up.

Throw (:class:`JacoThrowEnv`). An open bin (inner footprint 0.25 x 0.25 m on a 1 cm base
plate, 10 cm walls at the back and the sides, the wall facing the robot removed) centred
about 1.5 m in front of the robot (``+-5`` cm noise along ``x``, ``+-10`` cm along ``y``),
turned so that its open side faces the robot base; it is out of the arm's reach (about
0.95 m), so the cube can only get there by being thrown. The bin target point is the centre
of the base plate raised by the cube's half size. Reward per step =
``40 * (1 - min(1, d / d0))`` with ``d`` the cube-to-target distance and ``d0`` its value at
reset, and 40 while the cube is in the bin (centre inside the inner footprint, below the wall
top). Success: in the bin and at rest (speed below 0.25 m/s; from there a cube cannot slide
more than a few mm nor hop over a wall), evaluated on the current state like Pick.

Seeding. ``reset(seed=s)`` seeds the noise generator (gymnasium's ``np_random``); the
constructor's ``seed`` is used by the first ``reset()`` that gets none. The same seed gives
the same first observation, and the same actions then give the same rollout (MuJoCo is
deterministic on one machine).

Rendering. ``render_mode="rgb_array"`` makes :meth:`JacoEnv.render` return an
``(height, width, 3)`` uint8 frame from the fixed camera ``camera`` (Pick ``"side"``, Throw
``"wide"``; also ``"front"``). Offscreen rendering needs an OpenGL backend: this module sets
``MUJOCO_GL=egl`` (and ``PYOPENGL_PLATFORM`` to match) unless already set, which only has an
effect if it is imported before ``mujoco``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import math  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ndp_il.envs.jaco_scene import (  # noqa: E402
    ARM_JOINT_LIMITS,
    ARM_JOINTS,
    BIN_HALF,
    BIN_PLATE,
    BIN_START,
    BIN_WALL_HEIGHT,
    CUBE_HALF,
    CUBE_START,
    FINGER_BODIES,
    FINGER_CLOSED,
    FINGER_JOINTS,
    FINGER_OPEN,
    HOME_Q,
    build_jaco_spec,
)

PICK_NEAR: float = 0.15
"""Pick: the cube counts as near the fingers within this distance of their centre of mass, m."""
PICK_HEIGHT: float = 0.08
"""Pick: success needs the cube centre above this height, m."""
THROW_REST_SPEED: float = 0.25
"""Throw: the cube counts as at rest below this speed, m/s."""
THROW_REWARD: float = 40.0
"""Throw: the reward scale (the reward while the cube is in the bin)."""
OBS_LAYOUT: dict[str, slice] = {
    "arm_q": slice(0, 6),
    "finger_q": slice(6, 9),
    "arm_dq": slice(9, 15),
    "finger_dq": slice(15, 18),
    "arm_target": slice(18, 24),
    "finger_command": slice(24, 25),
    "finger_com": slice(25, 28),
    "cube_pos": slice(28, 31),
    "time": slice(31, 32),
    "cube_to_bin": slice(32, 35),
}
"""Named slices of the observation (``cube_to_bin`` exists for Throw only)."""


class JacoEnv(gym.Env):
    """Shared machinery of the Jaco tasks (see the module docstring for spaces and physics).

    Args:
        render_mode: ``None`` or ``"rgb_array"``.
        seed: Seed for the first ``reset()`` called without one.
        max_steps: Episode length in control steps (truncation).
        max_delta: Largest change of an arm target per step (``|a_i| = 1``), rad.
        timestep: Physics timestep, s.
        substeps: Physics steps per control step (control period ``timestep * substeps``).
        cube_noise: Half-width of the uniform cube position noise in ``x`` and ``y``, m.
        noise_scale: Multiplies every start-position noise (cube, and the bin in Throw): 2
            gives the robustness study's harder start distribution; 1 is the task itself.
        width: Rendered frame width, px.
        height: Rendered frame height, px.
        camera: Name of the rendering camera (``side``, ``front``, ``wide``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    with_bin: bool = False
    default_camera: str = "side"
    default_max_delta: float = 0.1

    def __init__(
        self,
        render_mode: str | None = None,
        seed: int | None = None,
        max_steps: int = 50,
        max_delta: float | None = None,
        timestep: float = 0.01,
        substeps: int = 5,
        cube_noise: float = 0.03,
        noise_scale: float = 1.0,
        width: int = 320,
        height: int = 240,
        camera: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if max_steps < 1 or substeps < 1 or timestep <= 0:
            raise ValueError("max_steps and substeps must be >= 1 and timestep > 0")
        if not noise_scale >= 0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        self.max_delta = float(self.default_max_delta if max_delta is None else max_delta)
        self.substeps = int(substeps)
        self.cube_noise = float(cube_noise)
        self.noise_scale = float(noise_scale)
        self.width, self.height = int(width), int(height)
        self.camera = camera or self.default_camera
        self._init_seed = seed
        self._seeded = False

        self.model = build_jaco_spec(self.with_bin, timestep).compile()
        cameras = [self.model.camera(i).name for i in range(self.model.ncam)]
        if self.camera not in cameras:
            raise ValueError(f"unknown camera {self.camera!r}; choose from {cameras}")
        self.data = mujoco.MjData(self.model)
        self._ik_data = mujoco.MjData(self.model)
        self._key = self.model.key("home").id
        model = self.model
        self._arm_qadr = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._arm_vadr = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._finger_qadr = np.array([model.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self._finger_vadr = np.array([model.joint(j).dofadr[0] for j in FINGER_JOINTS])
        self._arm_act = np.array([model.actuator(f"servo_{j}").id for j in ARM_JOINTS])
        self._finger_act = np.array([model.actuator(f"servo_{j}").id for j in FINGER_JOINTS])
        self._finger_bodies = np.array([model.body(b).id for b in FINGER_BODIES])
        self._finger_mass = model.body_mass[self._finger_bodies]
        self._cube_body = model.body("cube").id
        cube_joint = model.joint("cube_free")
        self._cube_qadr = int(cube_joint.qposadr[0])
        self._cube_vadr = int(cube_joint.dofadr[0])
        self._pinch = model.site("hand/pinchsite").id
        home = np.asarray(HOME_Q)
        self.target_low = home - math.pi
        self.target_high = home + math.pi
        for i, joint in enumerate(ARM_JOINTS):
            if joint in ARM_JOINT_LIMITS:
                self.target_low[i], self.target_high[i] = ARM_JOINT_LIMITS[joint]

        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), dtype=np.float32)
        obs_dim = 35 if self.with_bin else 32
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), dtype=np.float32)
        self.arm_target = home.copy()
        self.finger_command = -1.0
        self.step_count = 0
        self.script_memory: dict[str, Any] = {}
        """Scratch space of the scripted controllers for the current episode."""
        self._renderer: mujoco.Renderer | None = None

    # ------------------------------------------------------------------------ state readers
    @property
    def cube_pos(self) -> np.ndarray:
        """Cube centre, world frame, m (a copy)."""
        return self.data.xpos[self._cube_body].copy()

    @property
    def cube_vel(self) -> np.ndarray:
        """Cube linear velocity, world frame, m/s (a copy)."""
        return self.data.qvel[self._cube_vadr:self._cube_vadr + 3].copy()

    @property
    def finger_com(self) -> np.ndarray:
        """Mass-weighted centre of the six finger links, m."""
        xipos = self.data.xipos[self._finger_bodies]
        return (self._finger_mass @ xipos) / self._finger_mass.sum()

    @property
    def pinch_pos(self) -> np.ndarray:
        """The hand's pinch site (between the finger tips), m (a copy)."""
        return self.data.site_xpos[self._pinch].copy()

    @property
    def arm_q(self) -> np.ndarray:
        """Arm joint angles, rad (a copy)."""
        return self.data.qpos[self._arm_qadr].copy()

    # ------------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at the ``home`` keyframe with fresh cube (and bin) noise.

        Args:
            seed: Seeds ``np_random``; without one, the constructor's seed is used the first
                time and the generator continues afterwards.
            options: Unused.

        Returns:
            ``(s, info)``; ``info["is_success"]`` is False.
        """
        if seed is None and not self._seeded:
            seed = self._init_seed
        super().reset(seed=None if seed is None else int(seed))
        self._seeded = True
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._key)
        rng = self.np_random
        half_width = self.cube_noise * self.noise_scale
        cube_xy = np.asarray(CUBE_START[:2]) + rng.uniform(-1, 1, 2) * half_width
        self.data.qpos[self._cube_qadr:self._cube_qadr + 2] = cube_xy
        self._randomise_extra(rng)
        self.arm_target = np.asarray(HOME_Q, dtype=np.float64).copy()
        self.finger_command = -1.0
        self._apply_ctrl()
        mujoco.mj_forward(self.model, self.data)
        self.step_count = 0
        self.script_memory = {}
        self._on_reset()
        return self._obs(), {"is_success": False, **self._task_info()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the targets by the action, run ``substeps`` physics steps, score the state.

        Args:
            action: ``(7,)`` in ``[-1, 1]`` (clipped): 6 arm target deltas (in units of
                ``max_delta``) and the absolute finger command.

        Returns:
            ``(s, r, terminated, truncated, info)``: never terminated; truncated after
            ``max_steps`` steps; ``info["is_success"]`` is the task's success predicate.
        """
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(7), -1.0, 1.0)
        self.arm_target = np.clip(
            self.arm_target + self.max_delta * a[:6], self.target_low, self.target_high
        )
        self.finger_command = float(a[6])
        self._apply_ctrl()
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        self.step_count += 1
        reward, success = self._score()
        truncated = self.step_count >= self.max_steps
        info = {"is_success": bool(success), **self._task_info()}
        return self._obs(), float(reward), False, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame, ``(height, width, 3)`` uint8, or None without ``rgb_array``."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        """Release the offscreen renderer (its OpenGL context)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------ helpers
    def _apply_ctrl(self) -> None:
        self.data.ctrl[self._arm_act] = self.arm_target
        finger = FINGER_OPEN + (self.finger_command + 1.0) / 2.0 * (FINGER_CLOSED - FINGER_OPEN)
        self.data.ctrl[self._finger_act] = finger

    def _obs(self) -> np.ndarray:
        d = self.data
        parts = [
            d.qpos[self._arm_qadr], d.qpos[self._finger_qadr],
            d.qvel[self._arm_vadr], d.qvel[self._finger_vadr],
            self.arm_target, [self.finger_command], self.finger_com, self.cube_pos,
            [self.step_count / self.max_steps], *self._extra_obs(),
        ]
        return np.concatenate(parts).astype(np.float32)

    def solve_ik(
        self, pos: np.ndarray, yaw: float, q_init: np.ndarray | None = None, iters: int = 60
    ) -> np.ndarray:
        """Arm angles putting the pinch site at ``pos``, pointing down, rotated by ``yaw``.

        Damped least squares on the pinch site's position and orientation (its ``z`` axis to
        world ``-z``, its ``x`` axis to azimuth ``yaw``), on a scratch copy of the state.

        Args:
            pos: ``(3,)`` desired pinch site position, m.
            yaw: Desired azimuth of the site's ``x`` axis, rad.
            q_init: Start of the iteration (default: the current targets ``q*``).
            iters: Iteration cap.

        Returns:
            ``(6,)`` arm joint angles (not clipped to the target range).
        """
        m, d = self.model, self._ik_data
        d.qpos[:] = self.data.qpos
        d.qpos[self._arm_qadr] = self.arm_target if q_init is None else q_init
        x_des = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        z_des = np.array([0.0, 0.0, -1.0])
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        for _ in range(iters):
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            rot = d.site_xmat[self._pinch].reshape(3, 3)
            err = np.concatenate([
                np.asarray(pos) - d.site_xpos[self._pinch],
                0.5 * (np.cross(rot[:, 0], x_des) + np.cross(rot[:, 2], z_des)),
            ])
            if np.linalg.norm(err) < 1e-5:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, self._pinch)
            jac = np.vstack([jacp, jacr])[:, self._arm_vadr]
            step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-3 * np.eye(6), err)
            d.qpos[self._arm_qadr] += step
        return d.qpos[self._arm_qadr].copy()

    def action_towards(self, q_goal: np.ndarray, finger: float) -> np.ndarray:
        """The action moving ``q*`` towards ``q_goal`` as fast as allowed, with ``finger``.

        Args:
            q_goal: ``(6,)`` desired arm targets, rad.
            finger: Finger command in ``[-1, 1]``.

        Returns:
            ``(7,)`` float32 action.
        """
        delta = (np.asarray(q_goal) - self.arm_target) / self.max_delta
        return np.append(np.clip(delta, -1.0, 1.0), finger).astype(np.float32)

    # subclass hooks
    def _randomise_extra(self, rng: np.random.Generator) -> None:
        """Randomise task-specific parts of the scene (before ``mj_forward``)."""

    def _on_reset(self) -> None:
        """Record task-specific quantities of the start state (after ``mj_forward``)."""

    def _extra_obs(self) -> list[np.ndarray]:
        return []

    def _task_info(self) -> dict[str, Any]:
        return {}

    def _score(self) -> tuple[float, bool]:
        raise NotImplementedError


class JacoPickEnv(JacoEnv):
    """Jaco Pick: lift the cube off the floor and hold it (32-D observation, 7-D action).

    Reward = cube height while near the fingers; success = held above 0.08 m at the end
    (see the module docstring). Constructor arguments as :class:`JacoEnv`.
    """

    default_camera = "side"
    default_max_delta = 0.1

    def reward_for(self, cube: np.ndarray, finger_com: np.ndarray) -> float:
        """The step reward with the cube centre at ``cube`` and the fingers' at ``finger_com``.

        RL's stale-world reward (:mod:`ndp_il.rl.stale_reward`) passes the cube of a chunk's
        start with the fingers' live centre.
        """
        near = float(np.linalg.norm(np.asarray(cube) - np.asarray(finger_com))) < PICK_NEAR
        return float(cube[2]) if near else 0.0

    def _score(self) -> tuple[float, bool]:
        cube = self.cube_pos
        near = float(np.linalg.norm(cube - self.finger_com)) < PICK_NEAR
        return self.reward_for(cube, self.finger_com), bool(near and cube[2] > PICK_HEIGHT)


class JacoThrowEnv(JacoEnv):
    """Jaco Throw: throw the cube into the open bin 1.5 m away (35-D observation, 7-D action).

    Reward ``40 * (1 - min(1, d / d0))`` (40 in the bin); success = at rest in the bin (see
    the module docstring).

    Args:
        bin_noise: Half-widths of the uniform bin position noise along ``x`` and ``y``, m.
        **kwargs: As :class:`JacoEnv`.
    """

    with_bin = True
    default_camera = "wide"
    default_max_delta = 0.2

    def __init__(self, bin_noise: tuple[float, float] = (0.05, 0.10), **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.bin_noise = (float(bin_noise[0]), float(bin_noise[1]))
        self._bin_mocap = int(self.model.body_mocapid[self.model.body("bin").id])
        self._d0 = 1.0

    @property
    def bin_pos(self) -> np.ndarray:
        """Centre of the bin's base plate bottom (on the floor), m (a copy)."""
        return self.data.mocap_pos[self._bin_mocap].copy()

    @property
    def bin_yaw(self) -> float:
        """Bin rotation about ``z`` (its ``+x`` axis points away from the robot), rad."""
        w, _, _, z = self.data.mocap_quat[self._bin_mocap]
        return 2.0 * math.atan2(z, w)

    @property
    def bin_target(self) -> np.ndarray:
        """Where a cube resting in the bin has its centre: plate centre + half the cube."""
        return self.bin_pos + np.array([0.0, 0.0, BIN_PLATE + CUBE_HALF])

    def cube_in_bin(self, cube: np.ndarray | None = None) -> bool:
        """Whether the cube centre (or ``cube``) is inside the bin's footprint, below its top."""
        rel = (self.cube_pos if cube is None else np.asarray(cube, np.float64)) - self.bin_pos
        c, s = math.cos(self.bin_yaw), math.sin(self.bin_yaw)
        u, v = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]
        return bool(abs(u) < BIN_HALF and abs(v) < BIN_HALF
                    and rel[2] < BIN_PLATE + BIN_WALL_HEIGHT)

    def _randomise_extra(self, rng: np.random.Generator) -> None:
        noise = rng.uniform(-1, 1, 2) * np.asarray(self.bin_noise) * self.noise_scale
        pos = np.asarray(BIN_START) + np.array([noise[0], noise[1], 0.0])
        yaw = math.atan2(pos[1], pos[0])
        self.data.mocap_pos[self._bin_mocap] = pos
        self.data.mocap_quat[self._bin_mocap] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]

    def _on_reset(self) -> None:
        self._d0 = float(np.linalg.norm(self.bin_target - self.cube_pos))

    def _extra_obs(self) -> list[np.ndarray]:
        return [self.bin_target - self.cube_pos]

    def _task_info(self) -> dict[str, Any]:
        return {"cube_in_bin": self.cube_in_bin(),
                "cube_to_bin": float(np.linalg.norm(self.bin_target - self.cube_pos))}

    def reward_for(self, cube: np.ndarray, finger_com: np.ndarray | None = None) -> float:
        """The step reward with the cube centre at ``cube`` (the fingers do not enter it).

        RL's stale-world reward (:mod:`ndp_il.rl.stale_reward`) passes the cube of a chunk's
        start: Throw's reward reads the world only.
        """
        if self.cube_in_bin(cube):
            return THROW_REWARD
        dist = float(np.linalg.norm(self.bin_target - np.asarray(cube, np.float64)))
        return THROW_REWARD * (1.0 - min(1.0, dist / self._d0))

    def _score(self) -> tuple[float, bool]:
        at_rest = float(np.linalg.norm(self.cube_vel)) < THROW_REST_SPEED
        return self.reward_for(self.cube_pos), bool(self.cube_in_bin() and at_rest)
