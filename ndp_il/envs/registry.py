"""The robot tasks by name: one spec each, a factory and gymnasium registration.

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
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import TYPE_CHECKING, Any  # noqa: E402

if TYPE_CHECKING:  # gymnasium (0.8 s) loads with the first env: the names stay light
    import gymnasium as gym
    import numpy as np

from ndp_il.core.errors import NdpError, param  # noqa: E402

TASKS: tuple[str, ...] = ("throw", "pick", "push", "soccer", "faucet")
"""The paper's five tasks, in the order of its Table 1 (:func:`task_names` adds registered
ones)."""


@dataclass(frozen=True)
class DMPState:
    """What ``y`` is in a task, and the inverse controller from ``y`` targets to actions.

    ``y`` has ``n_delta`` *stepped* coordinates followed by ``n_absolute`` *absolute* ones.
    ``a[:n_delta]`` changes ``n_delta`` coordinates of a target by ``step * a`` (Jaco: the servo
    targets ``q*`` by ``max_delta`` rad; Meta-World: the mocap target by 0.01 m); the entries
    after them are absolute commands (Jaco: the finger closure; Meta-World: the gripper
    effort; a LeRobot dataset's absolute joint or end-effector targets: every entry, see
    :meth:`absolute`). Policies work in *action units* ``u``: ``u = y / step`` for the stepped
    coordinates, the command itself for an absolute one, so the inverse controller is exact
    and task-independent: ``a_j[:n_delta] = u_j - u_{j-1}`` and ``a_j[n_delta:] =
    u_j[n_delta:]``.

    Attributes:
        y_start: ``s[y_start : y_start + n_delta]`` is the stepped part of ``y``. Jaco: ``q*``
            itself. Meta-World: the hand position (the mocap target runs a little ahead of it;
            the DMP is started from the hand, and because a path's actions are its
            differences, the offset does not change them).
        n_delta: Stepped coordinates (``a[:n_delta]``).
        step: One action unit of a stepped coordinate (rad or m).
        command_in_s: Index of ``s`` where the current absolute commands start (Jaco:
            ``s[24]``), or None when ``s`` does not show them (Meta-World, LeRobot data): then
            they are the previous action's ``a[n_delta:]``.
        n_absolute: Absolute entries (``a[n_delta:]``): 1 in the paper's tasks.
        absolute_velocity: Start the absolute entries with their velocity, the previous
            action minus the one before (``du = a_{t-1} - a_{t-2}``, 0 until two actions are
            known), instead of at rest. True for ``y = a`` (a smooth absolute target); False
            for the paper's tasks, whose command is a switch.
    """

    y_start: int
    n_delta: int
    step: float
    command_in_s: int | None
    n_absolute: int = 1
    absolute_velocity: bool = False

    @classmethod
    def absolute(cls, act_dim: int) -> DMPState:
        """``y = a``: every action entry an absolute target, the inverse controller the identity.

        The assumption of LeRobot data (joint or end-effector targets, not steps): the DMP
        starts at the previous action with its velocity.
        """
        return cls(y_start=0, n_delta=0, step=1.0, command_in_s=None, n_absolute=act_dim,
                   absolute_velocity=True)

    @property
    def dim(self) -> int:
        """Length of ``y`` (= the action length)."""
        return self.n_delta + self.n_absolute

    def start(self, s, previous_action, action_before=None):
        """``(u, du)`` in action units from ``s (B, obs)``, ``a_{t-1}`` and ``a_{t-2} (B, act)``.

        ``du`` is the velocity in action units per control step: the previous action's steps
        (the target moved by exactly that much); for the absolute entries 0, or with
        :attr:`absolute_velocity` ``a_{t-1} - a_{t-2}`` (``action_before`` is then required).
        Torch tensors.
        """
        import torch

        n, m = self.n_delta, self.n_absolute
        stepped = s[:, self.y_start:self.y_start + n] / self.step
        if self.command_in_s is None:
            command = previous_action[:, n:n + m]
        else:
            command = s[:, self.command_in_s:self.command_in_s + m]
        if self.absolute_velocity:
            if action_before is None:
                raise ValueError("DMPState.start: absolute_velocity needs the action before")
            moving = previous_action[:, n:n + m] - action_before[:, n:n + m]
        else:
            moving = torch.zeros_like(command)
        du = torch.cat([previous_action[:, :n], moving], dim=1)
        return torch.cat([stepped, command], dim=1), du

    def actions(self, u0, path):
        """The inverse controller: actions ``(B, k, act)`` following ``path (B, k, dim)``.

        The path starts after ``u0 (B, dim)``; torch, differentiable, not clipped.
        """
        import torch

        if self.n_delta == 0:
            return path
        previous = torch.cat([u0[:, None, :self.n_delta], path[:, :-1, :self.n_delta]], dim=1)
        return torch.cat([path[..., :self.n_delta] - previous, path[..., self.n_delta:]], dim=-1)

    def path(self, u0, actions):
        """The commanded path ``(B, n, dim)`` of ``actions (B, n, act)`` from ``u0``.

        The inverse of :meth:`actions` (torch, unclipped).
        """
        import torch

        if self.n_delta == 0:
            return actions
        stepped = u0[:, None, :self.n_delta] + torch.cumsum(actions[..., :self.n_delta], dim=1)
        return torch.cat([stepped, actions[..., self.n_delta:]], dim=-1)


PaperFigures = tuple[tuple[float, float], tuple[float, float]]
"""Table 1 of the paper for a task: ``((NN mean, sd), (NDP mean, sd))`` success rates."""

EnvFactory = Callable[..., "gym.Env"]
"""``make(seed=, render_mode=, noise_scale=, **kwargs) -> env`` (see :func:`make_env`)."""

Teacher = Callable[["gym.Env", "np.ndarray"], "np.ndarray"]
"""A scripted controller: ``teacher(env, s) -> a`` for the env (after ``reset``) in state ``s``."""


@dataclass(frozen=True, kw_only=True)
class TaskSpec:
    """Everything ndp-il knows about a task, in one place.

    A new task is one :class:`TaskSpec` (:func:`register_task`, or an entry of
    :data:`TASK_SPECS`) plus its expert; collection, training, evaluation, the report and the
    command-line help read it from here.

    Attributes:
        name: Short name (the ``--task`` value).
        env_id: Registered gymnasium id.
        family: The robot type written to datasets (``"jaco"``, ``"metaworld"``, ...).
        make: Builds the env (imported only when called; see :data:`EnvFactory`).
        max_steps: Episode length in control steps (truncation).
        control_hz: Control (action) rate, Hz.
        description: Task text for LeRobot datasets (``task`` column).
        obs_dim: Length of the float32 observation ``s``.
        act_dim: Length of the action ``a`` (in ``[-1, 1]``).
        y: The DMP state of the task and its inverse controller (:class:`DMPState`).
        observation_names: A name for every entry of ``s`` (LeRobot's feature ``names``).
        action_names: A name for every entry of ``a``.
        environment_index: The entries of ``s`` that describe objects and goals rather than
            the robot (an image policy gets the robot's entries only and must see the rest).
        success_at_any_step: The success rule: any step's ``is_success`` (Meta-World, as its
            own evaluation) or the last step's (Jaco: the cube must end in the bin or up).
            Such an env also reports ``info["success_once"]`` (success so far).
        binary_command: Whether the absolute command (the action entry after the stepped
            ones) is an open / close switch: the Jaco finger command, which the experts and
            the scripted teachers drive to -1 or +1 (the share in the demonstrations is in
            docs/benchmarks.md). Meta-World's gripper effort is left continuous.
        default_k: NDP's replanning interval when none is given (chosen on validation
            seeds, docs/benchmarks.md).
        stop_after_success: Collection ends an episode this many steps after its first
            success (None: episodes run to ``max_steps``).
        teacher: Builds the task's scripted controller (:data:`Teacher`), used to warm-start
            its PPO expert; None when the task has none.
        warm_episodes: Teacher episodes of that warm start.
        camera_option: The keyword of :attr:`make` (and attribute of the unwrapped env)
            naming the camera it renders from.
        paper: The paper's Table 1 figures (:data:`PaperFigures`); None for a task that is
            not in the paper.
        expert_dir: The folder of the task's expert (None: the one shipped in
            ``ndp_il/experts/shipped/<name>``).

    An episode's success (:meth:`episode_success`) is the one predicate that expert
    evaluation, collection, the DAgger warm start and policy evaluation all use.
    """

    name: str
    env_id: str
    family: str
    make: EnvFactory
    max_steps: int
    control_hz: float
    description: str
    obs_dim: int
    act_dim: int
    y: DMPState
    observation_names: tuple[str, ...]
    action_names: tuple[str, ...]
    environment_index: tuple[int, ...] = ()
    success_at_any_step: bool = False
    binary_command: bool = False
    default_k: int = 1
    stop_after_success: int | None = None
    teacher: Callable[[], Teacher] | None = None
    warm_episodes: int = 20
    camera_option: str = "camera"
    paper: PaperFigures | None = None
    expert_dir: Path | None = None

    def __post_init__(self) -> None:
        problems = []
        if len(self.observation_names) != self.obs_dim:
            problems.append(f"{len(self.observation_names)} observation names for "
                            f"obs_dim {self.obs_dim}")
        if len(self.action_names) != self.act_dim:
            problems.append(f"{len(self.action_names)} action names for act_dim {self.act_dim}")
        if self.y.dim != self.act_dim:
            problems.append(f"y has {self.y.dim} entries for act_dim {self.act_dim}")
        if any(not 0 <= i < self.obs_dim for i in self.environment_index):
            problems.append("environment_index outside s")
        if self.default_k < 1:
            problems.append(f"default_k {self.default_k} < 1")
        if problems:
            raise NdpError(f"task spec {self.name!r}: " + "; ".join(problems))

    @property
    def robot_index(self) -> tuple[int, ...]:
        """The entries of ``s`` about the robot itself (proprioception and the episode time)."""
        hidden = set(self.environment_index)
        return tuple(i for i in range(self.obs_dim) if i not in hidden)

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

def _jaco_factory(task: str) -> EnvFactory:
    def make(**kwargs: Any) -> gym.Env:
        from ndp_il.envs.jaco import JacoPickEnv, JacoThrowEnv

        return (JacoThrowEnv if task == "throw" else JacoPickEnv)(**kwargs)

    return make


def _jaco_teacher(task: str) -> Callable[[], Teacher]:
    def build() -> Teacher:
        from ndp_il.envs.jaco_scripted import scripted_pick_action, scripted_throw_action

        script = scripted_throw_action if task == "throw" else scripted_pick_action
        return lambda env, s: script(env)

    return build


def _metaworld_factory(task: str) -> EnvFactory:
    def make(**kwargs: Any) -> gym.Env:
        from ndp_il.envs.metaworld_tasks import make_metaworld_env

        return make_metaworld_env(task, **kwargs)

    return make


def _metaworld_teacher(task: str) -> Callable[[], Teacher]:
    def build() -> Teacher:
        from ndp_il.envs.metaworld_tasks import scripted_policy

        policy = scripted_policy(task)
        return lambda env, s: policy.get_action(s)

    return build


def _jaco(name: str, description: str, obs_dim: int, y: DMPState,
          environment_index: tuple[int, ...], paper: PaperFigures,
          extra_names: tuple[str, ...] = ()) -> TaskSpec:
    return TaskSpec(
        name=name, env_id=f"ndp_il/{name.capitalize()}-v0", family="jaco",
        make=_jaco_factory(name), max_steps=50, control_hz=20.0, description=description,
        obs_dim=obs_dim, act_dim=7, y=y, observation_names=(*_JACO_NAMES, *extra_names),
        action_names=(*_numbered("arm_target_step", 6), "finger_command"),
        environment_index=environment_index, success_at_any_step=False, binary_command=True,
        default_k=5, stop_after_success=None, teacher=_jaco_teacher(name), warm_episodes=40,
        camera_option="camera", paper=paper)


_HAND = DMPState(0, 3, 0.01, None)  # Meta-World: hand xyz, mocap steps of 1 cm per unit
# Meta-World s: hand 0:3, gripper 3, objects 4:18, the previous frame's 18:36 (hand 18:21,
# gripper 21, objects 22:36), goal 36:39
_OBJECTS = (*range(4, 18), *range(22, 36), *range(36, 39))


def _metaworld(name: str, description: str, default_k: int, paper: PaperFigures) -> TaskSpec:
    return TaskSpec(
        name=name, env_id=f"ndp_il/{name.capitalize()}-v0", family="metaworld",
        make=_metaworld_factory(name), max_steps=500, control_hz=80.0, description=description,
        obs_dim=39, act_dim=4, y=_HAND, observation_names=_METAWORLD_NAMES,
        action_names=(*(f"hand_target_step_{axis}" for axis in "xyz"), "gripper_effort"),
        environment_index=_OBJECTS, success_at_any_step=True, binary_command=False,
        default_k=default_k, stop_after_success=10, teacher=_metaworld_teacher(name),
        warm_episodes=20, camera_option="camera_name", paper=paper)


TASK_SPECS: dict[str, TaskSpec] = {
    "throw": _jaco("throw", "throw the cube into the bin", 35, DMPState(18, 6, 0.2, 24),
                   (28, 29, 30, 32, 33, 34), ((0.528, 0.262), (0.642, 0.246)),
                   ("bin_minus_cube_x", "bin_minus_cube_y", "bin_minus_cube_z")),
    "pick": _jaco("pick", "pick up the cube and hold it up", 32, DMPState(18, 6, 0.1, 24),
                  (28, 29, 30), ((0.672, 0.074), (0.408, 0.058))),
    "push": _metaworld("push", "push the puck to the goal", 1,
                       ((0.002, 0.004), (0.208, 0.049))),
    "soccer": _metaworld("soccer", "push the ball into the goal", 1,
                         ((0.885, 0.016), (0.890, 0.010))),
    "faucet": _metaworld("faucet", "turn the faucet handle to open it", 5,
                         ((0.532, 0.231), (0.790, 0.059))),
}
"""One :class:`TaskSpec` per task name: the paper's five, then any :func:`register_task` added."""


TASK_ENTRY_POINTS = "ndp_il.tasks"
"""The entry-point group of task plugins: each entry is a :class:`TaskSpec` (or a function
returning one) in an installed distribution, for example in its ``pyproject.toml``::

    [project.entry-points."ndp_il.tasks"]
    reach = "my_tasks.reach:SPEC"

Plugins are loaded the first time a task is looked up, in every process (the report's and
the evaluation's workers too), so a new task needs no edit of ndp-il."""

_plugins_loaded = False


def load_task_plugins() -> list[str]:
    """Register the tasks of the :data:`TASK_ENTRY_POINTS` plugins (once per process).

    Returns:
        The names registered by this call (empty after the first).

    Raises:
        NdpError: A plugin that does not load or does not give a :class:`TaskSpec` (one line
            naming it).
    """
    global _plugins_loaded
    if _plugins_loaded:
        return []
    _plugins_loaded = True
    from importlib.metadata import entry_points

    added = []
    for entry in sorted(entry_points(group=TASK_ENTRY_POINTS), key=lambda e: e.name):
        try:
            spec = entry.load()
            if callable(spec) and not isinstance(spec, TaskSpec):
                spec = spec()
        except Exception as err:  # noqa: BLE001 - a plugin's failure, named in one line
            raise NdpError(f"task plugin {entry.name!r} ({entry.value}) failed to load: "
                           f"{type(err).__name__}: {err}") from None
        if not isinstance(spec, TaskSpec):
            raise NdpError(f"task plugin {entry.name!r} ({entry.value}) gives a "
                           f"{type(spec).__name__}, not a TaskSpec")
        if spec.name in TASK_SPECS and TASK_SPECS[spec.name] == spec:
            continue  # registered by hand already
        register_task(spec)
        added.append(spec.name)
    return added


def task_names() -> tuple[str, ...]:
    """Every task name, the paper's five first, then the plugins' (the ``--task`` choices)."""
    load_task_plugins()
    return tuple(TASK_SPECS)


def register_task(spec: TaskSpec) -> None:
    """Add ``spec`` to the registry (and to gymnasium's, when that is loaded).

    Raises:
        NdpError: If a task of that name, or that gymnasium id, is registered already.
    """
    if spec.name in TASK_SPECS or any(s.env_id == spec.env_id for s in TASK_SPECS.values()):
        raise NdpError(f"task {spec.name!r} ({spec.env_id}) is registered already")
    TASK_SPECS[spec.name] = spec
    if "gymnasium" in sys.modules:
        register_envs()


def unregister_task(name: str) -> None:
    """Remove a task added by :func:`register_task` (the paper's five stay)."""
    if name in TASKS:
        raise NdpError(f"task {name!r} is one of the paper's and cannot be removed")
    spec = TASK_SPECS.pop(name, None)
    if spec is not None and "gymnasium" in sys.modules:
        import gymnasium as gym

        gym.registry.pop(spec.env_id, None)


def scripted_teacher(task: str) -> Teacher:
    """The scripted controller of ``task`` as ``teacher(env, s) -> a*`` (float32, in [-1, 1]).

    Raises:
        NdpError: If the task's spec has no :attr:`TaskSpec.teacher`.
    """
    import numpy as np

    spec = task_spec(task)
    if spec.teacher is None:
        raise NdpError(f"task {task!r} has no scripted teacher (its expert trains with "
                       f"{param('warm_start', 'none')})")
    script = spec.teacher()

    def teacher(env: gym.Env, s: np.ndarray) -> np.ndarray:
        return np.clip(script(env, s), -1.0, 1.0).astype(np.float32)

    return teacher


def task_spec(task: str) -> TaskSpec:
    """The spec of ``task``.

    Args:
        task: One of :func:`task_names`.

    Returns:
        Its :class:`TaskSpec`.

    Raises:
        NdpError: For an unknown name (one line listing the choices).
    """
    if task not in TASKS:
        load_task_plugins()
    try:
        return TASK_SPECS[task]
    except (KeyError, TypeError):
        raise NdpError(f"unknown task {task!r}; choose from {', '.join(task_names())}") from None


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
    env = spec.make(seed=seed, render_mode=render_mode, **kwargs)
    if seed is not None:
        env.action_space.seed(int(seed))
    return env


def camera_names(env, task: str) -> tuple[list[str], str]:
    """The camera names of ``env``'s MuJoCo model and the one it renders with."""
    base = env.unwrapped
    names = [base.model.camera(i).name for i in range(base.model.ncam)]
    return names, getattr(base, task_spec(task).camera_option)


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
    env = make_env(task, seed=seed, render_mode="rgb_array", noise_scale=noise_scale)
    names, current = camera_names(env, task)
    if camera is None or camera == current or (legacy and camera not in names):
        return env, current
    env.close()
    if camera not in names:
        raise NdpError(f"unknown camera {camera!r}; choose one of {', '.join(names)}")
    return make_env(task, seed=seed, render_mode="rgb_array", noise_scale=noise_scale,
                    **{task_spec(task).camera_option: camera}), camera


def _entry_point(task: str, **kwargs: Any) -> gym.Env:
    """Gymnasium entry point: :func:`make_env` with the task fixed by the registration."""
    return make_env(task, **kwargs)


def register_envs() -> list[str]:
    """Register every task with gymnasium (idempotent).

    Returns:
        The gymnasium ids, in the order of :func:`task_names`.
    """
    import gymnasium as gym

    ids = []
    for name in task_names():
        spec = TASK_SPECS[name]
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point=_entry_point, kwargs={"task": name})
        ids.append(spec.env_id)
    return ids
