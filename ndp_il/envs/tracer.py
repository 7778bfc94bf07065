"""A planar pen robot in MuJoCo that traces predicted digit trajectories.

Notation. A trajectory ``y`` has ``T + 1`` points ``y_0 .. y_T`` (``y0`` is the first point),
shape ``(T + 1, 2)``, in the pixel frame of a 40 x 40 digit image: ``(x, y)`` with ``x`` the
column and ``y`` the row, ``y`` pointing DOWN, values roughly in ``[5, 35]``.

Pixels to metres. The 40 x 40 px frame lies on a table as a 0.2 m x 0.2 m square
(``PX_TO_M = 0.005``, 1 px = 5 mm) centred on ``(0, 0.30)`` m in the robot's base frame::

    X = (x - 20) * PX_TO_M            (image right  -> world +X)
    Y = 0.30 - (y - 20) * PX_TO_M     (image down   -> world -Y, towards the robot)

so the image is seen from above with its top edge far from the robot (:func:`px_to_world`,
:func:`world_to_px`). Commanded points are clipped to the box ``WORKSPACE_PX`` (the frame plus
5 px on every side) before inverse kinematics; the clipped points are counted.

Robot (MJCF :func:`tracer_mjcf`). A two-link planar arm on a table, hinges about ``z`` at the
base (shoulder, world origin) and the elbow, links ``L1 = 0.25`` m and ``L2 = 0.22`` m
(aluminium capsules of 0.35 kg and 0.20 kg, a 0.15 kg elbow motor and a 0.02 kg pen), joint
damping 0.05 N m s/rad and rotor armature 0.005 kg m^2. ``q = (0, 0)`` stretches the arm along
``+X``; the pen tip is a site at the end of link 2 whose ``(X, Y)`` is
:func:`forward_kinematics`. Over ``WORKSPACE_PX`` the elbow stays within about 39..137 degrees
(never straight, never folded). Gravity is ``-z``, so it does not load the hinges. Contacts are
off (the pen hovers on the paper); the joint limits are physical stops outside the workspace.

Controller. Each point is mapped to joint targets by analytic inverse kinematics on the fixed
elbow branch ``q2 > 0`` (:func:`inverse_kinematics`). The ``T + 1`` targets are played over
``duration_s`` (command period ``dt = duration_s / T``, 10 ms = 100 Hz by default) by MuJoCo
position servos, ``tau = kp (q_target - q) - kv dq``, clamped to ``TORQUE_LIMITS_NM``, stepped
at ``timestep_s`` (2 ms, implicit-in-velocity integrator). The pen first holds ``y_0`` for
``settle_s`` (it starts at rest on ``y_0``); then, by default, the joint target moves linearly
from ``q(y_{i-1})`` to ``q(y_i)`` during command period ``i`` (a first-order hold; with
``interpolate=False`` it jumps to ``q(y_i)`` at the start of the period). The pen tip is
sampled at the end of every command period, i.e. ``traced[i]`` is the pen at ``t_i = i * dt``
after the settle, when the target has just reached ``y_i``. A PD servo lags a ramp by about
``kv / kp`` (15 ms with the default gains), which :attr:`TraceResult.lag_s` measures (figures
in ``docs/benchmarks.md``).

Metric. :func:`traced_error_px2` is the squared error in px^2 averaged over the ``T + 1``
points and the 2 coordinates; evaluations compare the traced path with the demonstration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

PX_TO_M: float = 0.005
"""Metres per pixel: the 40 px frame spans 0.2 m."""
FRAME_PX: float = 40.0
"""Width and height of the image frame in pixels."""
FRAME_CENTRE_M: tuple[float, float] = (0.0, 0.30)
"""World ``(X, Y)`` of the frame centre (pixel ``(20, 20)``), base frame, metres."""
WORKSPACE_PX: tuple[float, float] = (-5.0, 45.0)
"""Allowed ``[low, high]`` for both pixel coordinates; commands outside are clipped."""
LINK_LENGTHS_M: tuple[float, float] = (0.25, 0.22)
"""``L1`` (shoulder to elbow) and ``L2`` (elbow to pen tip)."""
TORQUE_LIMITS_NM: tuple[float, float] = (12.0, 6.0)
"""Servo torque limits of the shoulder and the elbow (generous: the demonstrations never
reach them)."""
ROBOT_LIMITS_NM: tuple[float, float] = (1.5, 0.75)
"""Realistic torque limits (``--robot-limits``): a desk-size pen arm driven by small smart
servos (the Dynamixel XL430-W250 class stalls at about 1.4 N m, its bigger XM430 at about
4 N m): 1.5 N m at the shoulder, half that at the elbow, which carries only link 2 and the pen.
With the arm's inertia about the shoulder (about 0.05 kg m^2 stretched out) this caps the
shoulder's angular acceleration near 30 rad/s^2, so the torque limit is also the arm's
acceleration limit."""
SATURATION_FRACTION = 0.999  # |tau| at or above this share of a limit counts as saturated
JOINT_DAMPING: float = 0.05
JOINT_ARMATURE: float = 0.005
_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class TracerConfig:
    """Timing and servo gains of :class:`PenTracer`.

    Attributes:
        duration_s: Time over which the ``T + 1`` points are played (command period
            ``duration_s / T``).
        timestep_s: Physics timestep; must not exceed the command period.
        kp: Servo stiffness, N m/rad (both joints).
        kv: Servo damping, N m s/rad (both joints); the ramp lag is about ``kv / kp``.
        settle_s: Time the pen holds ``y_0`` before the trajectory starts.
        interpolate: Ramp the joint targets linearly within a command period (True) or hold
            each one for the whole period (False).
        lag_max_s: Upper end of the lag search.
        lag_resolution_s: Grid step of the lag search (refined by a parabola).
        torque_limits_nm: Servo torque limits (shoulder, elbow): the generous
            :data:`TORQUE_LIMITS_NM` or the realistic :data:`ROBOT_LIMITS_NM`.
    """

    duration_s: float = 3.0
    timestep_s: float = 0.002
    kp: float = 400.0
    kv: float = 6.0
    settle_s: float = 0.3
    interpolate: bool = True
    lag_max_s: float = 0.2
    lag_resolution_s: float = 0.0005
    torque_limits_nm: tuple[float, float] = TORQUE_LIMITS_NM

    def __post_init__(self) -> None:
        if len(self.torque_limits_nm) != 2 or not all(t > 0 for t in self.torque_limits_nm):
            raise ValueError(f"TracerConfig.torque_limits_nm must be two positive torques, got "
                             f"{self.torque_limits_nm}")
        for name in ("duration_s", "timestep_s", "kp", "lag_max_s", "lag_resolution_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TracerConfig.{name} must be positive, got {getattr(self, name)}")
        for name in ("kv", "settle_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"TracerConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class TraceResult:
    """One traced trajectory.

    Attributes:
        commanded_px: ``(T + 1, 2)`` the trajectory as asked (before clipping).
        traced_px: ``(T + 1, 2)`` pen tip in px at the end of each command period.
        joint_targets: ``(T + 1, 2)`` servo targets (radians) from the clipped points.
        lag_s: Time shift in ``[0, lag_max_s]`` minimising the mean squared distance between
            ``traced_px`` and the (clipped) command shifted later by it.
        error_px2: :func:`traced_error_px2` of ``traced_px`` against ``commanded_px``.
        clipped: Number of points with a coordinate outside ``WORKSPACE_PX``.
        target_px: ``(T + 1, 2)`` the clipped points the robot was steered to.
        times_s: ``(T + 1,)`` sample instants ``t_i`` after the settle phase.
        peak_torque_nm: ``(2,)`` largest absolute servo torque (shoulder, elbow); equal to
            the config's ``torque_limits_nm`` where a servo saturated.
        saturated_fraction: Share of the physics steps after the settle in which a servo
            was at its torque limit (either joint).
    """

    commanded_px: np.ndarray
    traced_px: np.ndarray
    joint_targets: np.ndarray
    lag_s: float
    error_px2: float
    clipped: int
    target_px: np.ndarray
    times_s: np.ndarray
    peak_torque_nm: np.ndarray
    saturated_fraction: float = 0.0


# ------------------------------------------------------------------------------------ geometry
def px_to_world(points_px: np.ndarray) -> np.ndarray:
    """Map pixel points ``(..., 2)`` (x column, y row down) to world ``(X, Y)`` metres."""
    p = np.asarray(points_px, dtype=np.float64)
    centre = FRAME_PX / 2
    world = np.empty_like(p)
    world[..., 0] = FRAME_CENTRE_M[0] + (p[..., 0] - centre) * PX_TO_M
    world[..., 1] = FRAME_CENTRE_M[1] - (p[..., 1] - centre) * PX_TO_M
    return world


def world_to_px(points_m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`px_to_world`: world ``(..., 2)`` metres to pixel ``(x, y)``."""
    w = np.asarray(points_m, dtype=np.float64)
    centre = FRAME_PX / 2
    px = np.empty_like(w)
    px[..., 0] = centre + (w[..., 0] - FRAME_CENTRE_M[0]) / PX_TO_M
    px[..., 1] = centre - (w[..., 1] - FRAME_CENTRE_M[1]) / PX_TO_M
    return px


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Pen-tip ``(X, Y)`` in metres of joint angles ``q`` ``(..., 2)`` (shoulder, elbow)."""
    q = np.asarray(q, dtype=np.float64)
    l1, l2 = LINK_LENGTHS_M
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([l1 * np.cos(q1) + l2 * np.cos(q12), l1 * np.sin(q1) + l2 * np.sin(q12)], -1)


def inverse_kinematics(points_m: np.ndarray) -> np.ndarray:
    """Joint angles ``(..., 2)`` that put the pen tip on ``points_m`` ``(..., 2)`` (metres).

    Analytic solution on the elbow branch ``q2 in [0, pi]``. Points beyond reach get the
    nearest reachable configuration (the cosine of the elbow angle is clipped to [-1, 1]);
    points inside ``WORKSPACE_PX`` are always reachable.
    """
    p = np.asarray(points_m, dtype=np.float64)
    l1, l2 = LINK_LENGTHS_M
    px, py = p[..., 0], p[..., 1]
    cos_q2 = np.clip((px * px + py * py - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    q2 = np.arccos(cos_q2)
    q1 = np.arctan2(py, px) - np.arctan2(l2 * np.sin(q2), l1 + l2 * cos_q2)
    return np.stack([q1, q2], -1)


def clip_to_workspace(points_px: np.ndarray) -> tuple[np.ndarray, int]:
    """Clip pixel points ``(..., 2)`` to ``WORKSPACE_PX``; also return how many were outside."""
    p = np.asarray(points_px, dtype=np.float64)
    low, high = WORKSPACE_PX
    outside = np.any((p < low) | (p > high), axis=-1)
    return np.clip(p, low, high), int(outside.sum())


# -------------------------------------------------------------------------------------- metrics
def traced_error_px2(traced_px: np.ndarray, reference_px: np.ndarray) -> float | np.ndarray:
    """Squared error in px^2 averaged over the points and the 2 coordinates.

    Args:
        traced_px: ``(T + 1, 2)`` or ``(B, T + 1, 2)``.
        reference_px: Same shape (e.g. the demonstration).

    Returns:
        A float for one trajectory, a ``(B,)`` array for a batch.
    """
    a = np.asarray(traced_px, dtype=np.float64)
    b = np.asarray(reference_px, dtype=np.float64)
    if a.shape != b.shape or a.ndim not in (2, 3) or a.shape[-1] != 2:
        raise ValueError(f"expected matching (T+1, 2) or (B, T+1, 2) arrays, got {a.shape} "
                         f"and {b.shape}")
    err = np.mean((a - b) ** 2, axis=(-2, -1))
    return float(err) if a.ndim == 2 else err


def estimate_lag_s(traced_px: np.ndarray, commanded_px: np.ndarray, times_s: np.ndarray,
                   max_lag_s: float = 0.2, resolution_s: float = 0.0005) -> float:
    """Time shift ``s`` in ``[0, max_lag_s]`` minimising ``mean |traced(t) - commanded(t - s)|^2``.

    The command is linearly interpolated in time (and held at ``commanded[0]`` before ``t_0``);
    the grid minimum is refined with a parabola through its neighbours. A motionless command
    gives 0.

    Args:
        traced_px: ``(T + 1, 2)`` traced points at ``times_s``.
        commanded_px: ``(T + 1, 2)`` commanded points at ``times_s``.
        times_s: ``(T + 1,)`` increasing sample times.
        max_lag_s: Largest shift searched.
        resolution_s: Grid step.

    Returns:
        The lag in seconds.
    """
    shifts = np.arange(0.0, max_lag_s + 0.5 * resolution_s, resolution_s)
    query = times_s[None, :] - shifts[:, None]
    cost = np.zeros(len(shifts))
    for c in range(2):
        shifted = np.interp(query, times_s, commanded_px[:, c])
        cost += np.mean((traced_px[None, :, c] - shifted) ** 2, axis=1)
    best = int(np.argmin(cost))
    lag = shifts[best]
    if 0 < best < len(shifts) - 1:
        curvature = cost[best - 1] - 2 * cost[best] + cost[best + 1]
        if curvature > 0:
            lag += 0.5 * (cost[best - 1] - cost[best + 1]) / curvature * resolution_s
    return float(np.clip(lag, 0.0, max_lag_s))


# ------------------------------------------------------------------------------------- the robot
def tracer_mjcf(config: TracerConfig = TracerConfig()) -> str:
    """The MJCF of the pen robot with the servo gains and timestep of ``config``."""
    l1, l2 = LINK_LENGTHS_M
    t1, t2 = config.torque_limits_nm
    cx, cy = FRAME_CENTRE_M
    half = FRAME_PX * PX_TO_M / 2
    return f"""
<mujoco model="ndp_pen_tracer">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{config.timestep_s}" gravity="0 0 -9.81" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 0 1" damping="{JOINT_DAMPING}" armature="{JOINT_ARMATURE}"
           limited="true"/>
    <geom contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>
  </default>
  <worldbody>
    <light pos="0 0.3 1.5" dir="0 0 -1"/>
    <geom name="table" type="box" pos="0 0.25 -0.07" size="0.4 0.4 0.02" rgba="0.6 0.45 0.3 1"/>
    <geom name="paper" type="box" pos="{cx} {cy} -0.0505" size="{half} {half} 0.0005"
          rgba="1 1 1 1"/>
    <body name="base">
      <geom name="base" type="cylinder" pos="0 0 -0.03" size="0.045 0.02" mass="1.0"/>
      <body name="link1">
        <joint name="shoulder" range="-1.2 2.6"/>
        <geom name="link1" type="capsule" fromto="0 0 0 {l1} 0 0" size="0.018" mass="0.35"/>
        <geom name="elbow_motor" type="cylinder" pos="{l1} 0 0.03" size="0.025 0.02"
              mass="0.15"/>
        <body name="link2" pos="{l1} 0 0">
          <joint name="elbow" range="0.15 2.8"/>
          <geom name="link2" type="capsule" fromto="0 0 0 {l2} 0 0" size="0.014" mass="0.2"/>
          <geom name="pen" type="cylinder" fromto="{l2} 0 0 {l2} 0 -0.05" size="0.004"
                mass="0.02" rgba="0.1 0.1 0.6 1"/>
          <site name="pen_tip" pos="{l2} 0 -0.05" size="0.005"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="shoulder_servo" joint="shoulder" kp="{config.kp}" kv="{config.kv}"
              forcerange="{-t1} {t1}"/>
    <position name="elbow_servo" joint="elbow" kp="{config.kp}" kv="{config.kv}"
              forcerange="{-t2} {t2}"/>
  </actuator>
  <sensor>
    <actuatorfrc name="shoulder_torque" actuator="shoulder_servo"/>
    <actuatorfrc name="elbow_torque" actuator="elbow_servo"/>
  </sensor>
</mujoco>
"""


def _check_trajectories(trajectories_px: np.ndarray) -> np.ndarray:
    """Validate ``(B, T + 1, 2)`` input: finite, at least two points."""
    y = np.asarray(trajectories_px, dtype=np.float64)
    if y.ndim != 3 or y.shape[-1] != 2 or y.shape[1] < 2:
        raise ValueError(f"expected trajectories of shape (T+1, 2) with T >= 1, got "
                         f"{y.shape[1:] if y.ndim == 3 else y.shape}")
    if not np.all(np.isfinite(y)):
        bad = np.argwhere(~np.isfinite(y))[0]
        raise ValueError(f"trajectory contains NaN or inf (first at point {bad[-2]}, coordinate "
                         f"{bad[-1]}); cannot trace it")
    return y


class PenTracer:
    """Traces pixel trajectories with the simulated pen robot.

    The model and data are built once; every trace resets the data, puts the arm at rest on
    the inverse kinematics of ``y_0`` and runs the whole open-loop servo command sequence in C
    (``mujoco.rollout``).

    Args:
        config: Timing and gains.
    """

    def __init__(self, config: TracerConfig = TracerConfig()) -> None:
        self.config = config
        self.model = mujoco.MjModel.from_xml_string(tracer_mjcf(config))
        self.data = mujoco.MjData(self.model)
        self.n_state = mujoco.mj_stateSize(self.model, _STATE_SPEC)
        if self.n_state != 1 + self.model.nq + self.model.nv:
            raise RuntimeError("unexpected MuJoCo state layout")  # time, qpos, qvel only
        self._settle_steps = int(round(config.settle_s / config.timestep_s))

    def _schedule(self, n_points: int) -> tuple[np.ndarray, np.ndarray]:
        """Physics-step index ``k_i`` (after the settle) of each sample, and the sample times."""
        dt = self.config.duration_s / (n_points - 1)
        if self.config.timestep_s > dt * (1 + 1e-9):
            raise ValueError(f"timestep {self.config.timestep_s} s exceeds the command period "
                             f"{dt:.4g} s of {n_points} points over {self.config.duration_s} s")
        knots = np.rint(np.arange(n_points) * dt / self.config.timestep_s).astype(np.int64)
        return knots, knots * self.config.timestep_s

    def _controls(self, q_targets: np.ndarray, knots: np.ndarray) -> np.ndarray:
        """Servo targets ``(B, n_steps, 2)`` for every physics step, settle included."""
        n_steps = self._settle_steps + int(knots[-1])
        # ctrl of step s acts until the end of the step, step-end index e = s + 1 - settle.
        step_end = np.arange(1, n_steps + 1) - self._settle_steps
        if self.config.interpolate:
            ctrl = np.empty((q_targets.shape[0], n_steps, 2))
            for b in range(q_targets.shape[0]):
                for j in range(2):
                    ctrl[b, :, j] = np.interp(step_end, knots, q_targets[b, :, j])
            return ctrl
        idx = np.clip(np.searchsorted(knots, step_end, side="left"), 0, len(knots) - 1)
        return q_targets[:, idx, :]

    def _initial_states(self, q0: np.ndarray) -> np.ndarray:
        """Full physics states ``(B, n_state)``: at rest on the joint angles ``q0``."""
        states = np.empty((q0.shape[0], self.n_state))
        for b in range(q0.shape[0]):
            mujoco.mj_resetData(self.model, self.data)
            self.data.qpos[:] = q0[b]
            self.data.ctrl[:] = q0[b]
            mujoco.mj_forward(self.model, self.data)
            mujoco.mj_getState(self.model, self.data, states[b], _STATE_SPEC)
        return states

    def _run(self, y: np.ndarray) -> list[TraceResult]:
        """Trace a validated batch ``(B, T + 1, 2)``."""
        n_points = y.shape[1]
        knots, times = self._schedule(n_points)
        low, high = WORKSPACE_PX
        target_px = np.clip(y, low, high)
        clipped = np.any((y < low) | (y > high), axis=-1).sum(axis=1)
        q_targets = inverse_kinematics(px_to_world(target_px))
        ctrl = self._controls(q_targets, knots)
        init = self._initial_states(q_targets[:, 0])
        state, torque = mj_rollout.rollout(self.model, self.data, init, ctrl)
        nq = self.model.nq
        # qpos after every step, with the initial one in front: index n = state after n steps.
        qpos = np.concatenate([init[:, None, 1:1 + nq], state[:, :, 1:1 + nq]], axis=1)
        traced_px = world_to_px(forward_kinematics(qpos[:, self._settle_steps + knots]))
        peak = np.abs(torque).max(axis=1)
        limits = SATURATION_FRACTION * np.asarray(self.config.torque_limits_nm)
        saturated = (np.abs(torque[:, self._settle_steps:]) >= limits).any(axis=-1).mean(axis=1)
        results = []
        for b in range(y.shape[0]):
            results.append(TraceResult(
                commanded_px=y[b].copy(),
                traced_px=traced_px[b],
                joint_targets=q_targets[b],
                lag_s=estimate_lag_s(traced_px[b], target_px[b], times, self.config.lag_max_s,
                                     self.config.lag_resolution_s),
                error_px2=traced_error_px2(traced_px[b], y[b]),
                clipped=int(clipped[b]),
                target_px=target_px[b],
                times_s=times.copy(),
                peak_torque_nm=peak[b],
                saturated_fraction=float(saturated[b]),
            ))
        return results

    def trace(self, trajectory_px: np.ndarray) -> TraceResult:
        """Trace one trajectory.

        Args:
            trajectory_px: ``(T + 1, 2)`` pixel points ``(x, y)``.

        Returns:
            The traced path and its errors.

        Raises:
            ValueError: On a wrong shape or NaN/inf values.
        """
        y = np.asarray(trajectory_px, dtype=np.float64)
        if y.ndim != 2:
            raise ValueError(f"expected one trajectory of shape (T+1, 2), got {y.shape}")
        return self._run(_check_trajectories(y[None]))[0]

    def trace_batch(self, trajectories_px: np.ndarray, progress: bool = False,
                    chunk_size: int = 32) -> list[TraceResult]:
        """Trace a batch ``(B, T + 1, 2)``; same results as :meth:`trace` on each one.

        Args:
            trajectories_px: ``(B, T + 1, 2)`` pixel trajectories.
            progress: Show a tqdm progress bar.
            chunk_size: Trajectories simulated per ``mujoco.rollout`` call (bounds memory).

        Returns:
            One :class:`TraceResult` per trajectory, in order.

        Raises:
            ValueError: On a wrong shape or NaN/inf values (checked before any tracing).
        """
        y = _check_trajectories(trajectories_px)
        starts = range(0, y.shape[0], max(1, chunk_size))
        if progress:
            from ndp_il.core.progress import progress_bar

            starts = progress_bar(starts, desc="tracing", unit="chunk")
        results: list[TraceResult] = []
        for s in starts:
            results.extend(self._run(y[s:s + chunk_size]))
        return results


def elbow_range_deg() -> tuple[float, float]:
    """Elbow angle range (degrees) needed over the corners and edges of ``WORKSPACE_PX``."""
    low, high = WORKSPACE_PX
    g = np.linspace(low, high, 101)
    border = np.concatenate([np.stack([g, np.full_like(g, v)], -1) for v in (low, high)]
                            + [np.stack([np.full_like(g, v), g], -1) for v in (low, high)])
    q2 = inverse_kinematics(px_to_world(border))[:, 1]
    return math.degrees(q2.min()), math.degrees(q2.max())
