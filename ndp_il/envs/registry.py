"""The five robot tasks by name: specs, a factory and gymnasium registration.

Notation (as in the NDP paper): ``s`` observation, ``a`` action, ``y`` the robot state a DMP
acts on (Jaco: the joint targets ``q*`` and the finger command; Meta-World: the hand's mocap
target and the gripper command). :class:`DMPState` defines ``y`` once per task, as a slice of
``s`` plus how a path of ``y`` targets becomes actions (the task's inverse controller); the
policies, data modules and docs use it and nothing else.

=======  ====================  =====  =====  =====  ======  ===============================
name     gymnasium id          obs    act    steps  Hz      module
=======  ====================  =====  =====  =====  ======  ===============================
throw    ``ndp_il/Throw-v0``   35     7      50     20      :mod:`ndp_il.envs.jaco`
pick     ``ndp_il/Pick-v0``    32     7      50     20      :mod:`ndp_il.envs.jaco`
push     ``ndp_il/Push-v0``    39     4      500    80      :mod:`ndp_il.envs.metaworld_tasks`
soccer   ``ndp_il/Soccer-v0``  39     4      500    80      :mod:`ndp_il.envs.metaworld_tasks`
faucet   ``ndp_il/Faucet-v0``  39     4      500    80      :mod:`ndp_il.envs.metaworld_tasks`
=======  ====================  =====  =====  =====  ======  ===============================

:func:`make_env` builds an env directly (no gymnasium wrappers); after :func:`register_envs`,
``gym.make(TASK_SPECS[name].env_id, **kwargs)`` builds the same env inside gymnasium's usual
wrappers (order enforcing, passive checker). Every env reports ``info["is_success"]``.

Importing this module sets ``MUJOCO_GL=egl`` (and ``PYOPENGL_PLATFORM``) unless already set,
so offscreen rendering works when it is imported before ``mujoco``; the env modules are only
imported when an env is made.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import TYPE_CHECKING, Any  # noqa: E402

if TYPE_CHECKING:  # gymnasium (0.8 s) loads with the first env: the names stay light
    import gymnasium as gym

from ndp_il.core.errors import NdpError  # noqa: E402

TASKS: tuple[str, ...] = ("throw", "pick", "push", "soccer", "faucet")
"""The task names, in the order of the paper's Table 1."""


@dataclass(frozen=True)
class DMPState:
    """What ``y`` is in a task, and the inverse controller from ``y`` targets to actions.

    Both task families move a position target by bounded steps: ``a[:n_delta]`` changes
    ``n_delta`` coordinates of a target by ``step * a`` (Jaco: the servo targets ``q*`` by
    ``max_delta`` rad; Meta-World: the mocap target by 0.01 m), and ``a[n_delta]`` is an
    absolute command (Jaco: the finger closure; Meta-World: the gripper effort). Policies work
    in *action units* ``u``: ``u = y / step`` for the stepped coordinates, the command itself
    for the absolute one, so the inverse controller is exact and task-independent:
    ``a_j[:n_delta] = u_j - u_{j-1}`` and ``a_j[n_delta] = u_j[n_delta]``.

    Attributes:
        y_start: ``s[y_start : y_start + n_delta]`` is the stepped part of ``y``. Jaco: ``q*``
            itself. Meta-World: the hand position (the mocap target runs a little ahead of it;
            the DMP is started from the hand, and because a path's actions are its
            differences, the offset does not change them).
        n_delta: Stepped coordinates (``a[:n_delta]``).
        step: One action unit of a stepped coordinate (rad or m).
        command_in_s: Index of ``s`` holding the current absolute command (Jaco: ``s[24]``),
            or None when ``s`` does not show it (Meta-World): then it is the previous action's
            ``a[n_delta]`` (0 before the first action).
    """

    y_start: int
    n_delta: int
    step: float
    command_in_s: int | None

    @property
    def dim(self) -> int:
        """Length of ``y`` (= the action length)."""
        return self.n_delta + 1

    def start(self, s, previous_action):
        """``(u, du)`` in action units from ``s (B, obs)`` and ``a_{t-1} (B, act)`` (torch).

        ``du`` is the velocity in action units per control step: the previous action's steps
        (the target moved by exactly that much), 0 for the absolute command.
        """
        import torch

        stepped = s[:, self.y_start:self.y_start + self.n_delta] / self.step
        if self.command_in_s is None:
            command = previous_action[:, self.n_delta:self.n_delta + 1]
        else:
            command = s[:, self.command_in_s:self.command_in_s + 1]
        du = torch.cat([previous_action[:, :self.n_delta], torch.zeros_like(command)], dim=1)
        return torch.cat([stepped, command], dim=1), du

    def actions(self, u0, path):
        """The inverse controller: actions ``(B, k, act)`` following ``path (B, k, dim)``.

        The path starts after ``u0 (B, dim)``; torch, differentiable, not clipped.
        """
        import torch

        previous = torch.cat([u0[:, None, :self.n_delta], path[:, :-1, :self.n_delta]], dim=1)
        return torch.cat([path[..., :self.n_delta] - previous, path[..., self.n_delta:]], dim=-1)

    def path(self, u0, actions):
        """The commanded path ``(B, n, dim)`` of ``actions (B, n, act)`` from ``u0``.

        The inverse of :meth:`actions` (torch, unclipped).
        """
        import torch

        stepped = u0[:, None, :self.n_delta] + torch.cumsum(actions[..., :self.n_delta], dim=1)
        return torch.cat([stepped, actions[..., self.n_delta:]], dim=-1)


@dataclass(frozen=True)
class TaskSpec:
    """What a trainer or a dataset writer needs to know about a task.

    Attributes:
        name: Short name (one of :data:`TASKS`).
        env_id: Registered gymnasium id.
        family: ``"jaco"`` (our MuJoCo tasks) or ``"metaworld"``.
        max_steps: Episode length in control steps (truncation).
        control_hz: Control (action) rate, Hz.
        description: Task text for LeRobot datasets (``task`` column).
        obs_dim: Length of the float32 observation ``s``.
        act_dim: Length of the action ``a`` (in ``[-1, 1]``).
        y: The DMP state of the task and its inverse controller (:class:`DMPState`).
        environment_index: The entries of ``s`` that describe objects and goals rather than
            the robot (an image policy gets the robot's entries only and must see the rest).
        binary_command: Whether the absolute command (the action entry after the stepped
            ones) is an open / close switch: the Jaco finger command, which the experts and
            the scripted teachers drive to -1 or +1 (the share in the demonstrations is in
            docs/benchmarks.md). Meta-World's gripper effort is left continuous.

    An episode's success (:meth:`episode_success`) is the one predicate that expert
    evaluation, collection, the DAgger warm start and policy evaluation all use: Jaco tasks
    judge ``is_success`` at the last step (the cube must end in the bin or up), Meta-World
    tasks at any step (as Meta-World's own evaluation).
    """

    name: str
    env_id: str
    family: str
    max_steps: int
    control_hz: float
    description: str
    obs_dim: int
    act_dim: int
    y: DMPState
    environment_index: tuple[int, ...] = ()

    @property
    def binary_command(self) -> bool:  # noqa: D102 - documented in the class docstring
        return self.family == "jaco"

    @property
    def action_names(self) -> tuple[str, ...]:
        """A name for every entry of ``a``: the stepped targets, then the absolute command."""
        if self.family == "jaco":
            return (*_numbered("arm_target_step", 6), "finger_command")
        return (*(f"hand_target_step_{axis}" for axis in "xyz"), "gripper_effort")

    @property
    def observation_names(self) -> tuple[str, ...]:
        """A name for every entry of ``s`` (LeRobot's feature ``names``), in order."""
        names = _JACO_NAMES if self.family == "jaco" else _METAWORLD_NAMES
        if self.name == "throw":
            names = (*names, "bin_minus_cube_x", "bin_minus_cube_y", "bin_minus_cube_z")
        if len(names) != self.obs_dim:  # a spec and its name table disagree: a bug
            raise AssertionError(f"{self.name}: {len(names)} names for {self.obs_dim} entries")
        return names

    @property
    def robot_index(self) -> tuple[int, ...]:
        """The entries of ``s`` about the robot itself (proprioception and the episode time)."""
        hidden = set(self.environment_index)
        return tuple(i for i in range(self.obs_dim) if i not in hidden)

    @property
    def success_at_any_step(self) -> bool:
        """Meta-World: success at any step; Jaco: at the last step."""
        return self.family == "metaworld"

    def episode_success(self, step_successes: Sequence[bool]) -> bool:
        """Whether an episode with these per-step ``is_success`` flags succeeded."""
        return judge_success(step_successes, self.success_at_any_step)


def judge_success(step_successes: Sequence[bool], at_any_step: bool) -> bool:
    """The success predicate: any step's ``is_success`` (Meta-World) or the last one's (Jaco)."""
    if len(step_successes) == 0:
        return False
    return bool(any(step_successes)) if at_any_step else bool(step_successes[-1])


def _xyz(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{axis}" for axis in "xyz")


def _numbered(prefix: str, count: int) -> tuple[str, ...]:
    return tuple(f"{prefix}{i}" for i in range(count))


# Jaco s (:meth:`ndp_il.envs.jaco.JacoEnv._obs`): joint angles and velocities of the 6 arm
# joints and 3 fingers, the servo targets q*, the finger command, the pinch point, the cube,
# the episode time t / T (Throw adds the bin minus the cube)
_JACO_NAMES = (*_numbered("arm_q", 6), *_numbered("finger_q", 3), *_numbered("arm_qd", 6),
               *_numbered("finger_qd", 3), *_numbered("arm_target", 6), "finger_command",
               *_xyz("pinch"), *_xyz("cube"), "time_fraction")
_METAWORLD_FRAME = (*_xyz("hand"), "gripper_distance", *_xyz("obj0"), *_numbered("obj0_quat", 4),
                    *_xyz("obj1"), *_numbered("obj1_quat", 4))
_METAWORLD_NAMES = (*_METAWORLD_FRAME, *(f"prev_{name}" for name in _METAWORLD_FRAME),
                    *_xyz("goal"))

_HAND = DMPState(0, 3, 0.01, None)  # Meta-World: hand xyz, mocap steps of 1 cm per unit
# Meta-World s: hand 0:3, gripper 3, objects 4:18, the previous frame's 18:36 (hand 18:21,
# gripper 21, objects 22:36), goal 36:39
_OBJECTS = (*range(4, 18), *range(22, 36), *range(36, 39))

TASK_SPECS: dict[str, TaskSpec] = {
    "throw": TaskSpec("throw", "ndp_il/Throw-v0", "jaco", 50, 20.0,
                      "throw the cube into the bin", 35, 7, DMPState(18, 6, 0.2, 24),
                      (28, 29, 30, 32, 33, 34)),
    "pick": TaskSpec("pick", "ndp_il/Pick-v0", "jaco", 50, 20.0,
                     "pick up the cube and hold it up", 32, 7, DMPState(18, 6, 0.1, 24),
                     (28, 29, 30)),
    "push": TaskSpec("push", "ndp_il/Push-v0", "metaworld", 500, 80.0,
                     "push the puck to the goal", 39, 4, _HAND, _OBJECTS),
    "soccer": TaskSpec("soccer", "ndp_il/Soccer-v0", "metaworld", 500, 80.0,
                       "push the ball into the goal", 39, 4, _HAND, _OBJECTS),
    "faucet": TaskSpec("faucet", "ndp_il/Faucet-v0", "metaworld", 500, 80.0,
                       "turn the faucet handle to open it", 39, 4, _HAND, _OBJECTS),
}
"""One :class:`TaskSpec` per task name."""


def task_spec(task: str) -> TaskSpec:
    """The spec of ``task``.

    Args:
        task: One of :data:`TASKS`.

    Returns:
        Its :class:`TaskSpec`.

    Raises:
        NdpError: For an unknown name (one line listing the choices).
    """
    try:
        return TASK_SPECS[task]
    except (KeyError, TypeError):
        raise NdpError(f"unknown task {task!r}; choose from {', '.join(TASKS)}") from None


def make_env(
    task: str, seed: int | None = None, render_mode: str | None = None,
    noise_scale: float = 1.0, **kwargs: Any
) -> gym.Env:
    """Build the env of ``task``.

    Args:
        task: One of :data:`TASKS`.
        seed: Seeds the first ``reset()`` and the action space (None: unseeded).
        render_mode: None or ``"rgb_array"``.
        noise_scale: Scale of the start-position noise (cube, bin, object and goal ranges):
            1 is the task; 2 the robustness study's harder start distribution.
        **kwargs: Passed to :class:`ndp_il.envs.jaco.JacoPickEnv` /
            :class:`~ndp_il.envs.jaco.JacoThrowEnv` or
            :func:`ndp_il.envs.metaworld_tasks.make_metaworld_env` (e.g. ``max_steps``).

    Returns:
        The environment (gymnasium API).

    Raises:
        NdpError: For an unknown task name.
    """
    spec = task_spec(task)
    kwargs["noise_scale"] = float(noise_scale)
    if not 0 <= kwargs["noise_scale"] < float("inf"):
        raise NdpError(f"noise scale must be a finite number >= 0, got {noise_scale!r}")
    if spec.family == "jaco":
        from ndp_il.envs.jaco import JacoPickEnv, JacoThrowEnv

        cls = JacoThrowEnv if task == "throw" else JacoPickEnv
        env: gym.Env = cls(render_mode=render_mode, seed=seed, **kwargs)
    else:
        from ndp_il.envs.metaworld_tasks import make_metaworld_env

        env = make_metaworld_env(task, seed=seed, render_mode=render_mode, **kwargs)
    if seed is not None:
        env.action_space.seed(int(seed))
    return env


def camera_names(env, family: str) -> tuple[list[str], str]:
    """The camera names of ``env``'s MuJoCo model and the one it renders with."""
    base = env.unwrapped
    names = [base.model.camera(i).name for i in range(base.model.ncam)]
    current = base.camera if family == "jaco" else base.camera_name
    return names, current


def make_camera_env(task: str, seed: int, camera: str | None, *, legacy: bool = False,
                    noise_scale: float = 1.0):
    """The env of ``task`` rendering from ``camera`` (None: its default) and that camera.

    Args:
        task: the task.
        seed: seed of the env.
        camera: the camera; an unknown name is refused (one line naming the choices).
        legacy: an unknown name is the stream name of a collection made before cameras were
            recorded (``main``), which rendered from the default camera: use that one.
        noise_scale: as :func:`make_env`.
    """
    family = task_spec(task).family
    env = make_env(task, seed=seed, render_mode="rgb_array", noise_scale=noise_scale)
    names, current = camera_names(env, family)
    if camera is None or camera == current or (legacy and camera not in names):
        return env, current
    env.close()
    if camera not in names:
        raise NdpError(f"unknown camera {camera!r}; choose one of {', '.join(names)}")
    kwargs = {"camera": camera} if family == "jaco" else {"camera_name": camera}
    return make_env(task, seed=seed, render_mode="rgb_array", noise_scale=noise_scale,
                    **kwargs), camera


def _entry_point(task: str, **kwargs: Any) -> gym.Env:
    """Gymnasium entry point: :func:`make_env` with the task fixed by the registration."""
    return make_env(task, **kwargs)


def register_envs() -> list[str]:
    """Register the five tasks with gymnasium (idempotent).

    Returns:
        The gymnasium ids, in the order of :data:`TASKS`.
    """
    import gymnasium as gym

    ids = []
    for name in TASKS:
        spec = TASK_SPECS[name]
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point=_entry_point, kwargs={"task": name})
        ids.append(spec.env_id)
    return ids
