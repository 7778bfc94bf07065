"""ndp-il's robot tasks as a ``lerobot-eval`` environment: ``--env.type=ndp_il``.

``lerobot-eval --policy.path=DIR --env.type=ndp_il --env.task=pick --eval.n_episodes=N
--eval.batch_size=B --seed=S`` runs any LeRobot policy in throw, pick, push, soccer or faucet
(and in any task a plugin registers with :func:`ndp_il.envs.registry.register_task`).

Notation: ``s`` the task's float32 observation (``TaskSpec.obs_dim`` entries), ``a`` the action
(``act_dim``, in ``[-1, 1]``), ``S`` the seed of ``lerobot-eval --seed`` (lerobot's default is
1000; ``ndp-il eval``'s is 1,000,000), ``j`` the index of an episode in an evaluation.

Observations reach a policy under the names of our datasets (``ndp-il collect``): the env's
observation is the dict ``{"agent_pos": s[robot_index], "environment_state":
s[environment_index]}``, plus ``"pixels": {camera: frame}`` when a camera is set, which
lerobot's ``preprocess_observation`` turns into ``observation.state``,
``observation.environment_state`` and ``observation.images.<camera>`` (uint8 ``(H, W, 3)`` at
the resolution ``collect --video`` records: the env's default, 320 x 240 for Jaco, 480 x 480
for Meta-World). :class:`NdpIlEnvConfig` declares the same names, shapes and the action in its
``features`` / ``features_map``.

Seeds. lerobot-eval 0.4.4 runs batch ``b`` of ``B`` vector envs with
``reset(seed=[S + b B, ..., S + b B + B - 1])``, so episode ``j`` (env ``j mod B`` of batch
``j // B``) resets with seed ``S + j``, for any ``B``; ``ndp-il eval --seed S`` resets episode
``j`` with ``S + j`` too. :meth:`NdpIlTaskEnv.reset` passes the seed unchanged to the env of
:func:`ndp_il.envs.registry.make_env`, whose ``reset(seed=)`` alone fixes the episode (start
noise, goals), so episode ``j`` is the same in both programs, and the same actions give the
same observations. (The vector env also resets an env, unseeded, when its episode ends; the
next batch re-seeds it.)

Decisions, with reasons:

* Success. lerobot-eval reads ``is_success`` only from ``info["final_info"]``, i.e. from the
  step at which an env's episode ends (truncation here), and counts an episode successful if
  that flag is set; earlier steps' flags are never seen. So the wrapper's ``is_success`` is the
  task's episode success so far: the current predicate for the tasks judged at their last step
  (Jaco: the cube must end in the bin or up, ``success_at_any_step=False``) and "held at some
  step" for the others (Meta-World), which at the last step is exactly
  :meth:`~ndp_il.envs.registry.TaskSpec.episode_success` of ``ndp-il eval``.
  ``info["step_success"]`` keeps the task's own per-step predicate.
* Episode length. ``episode_length`` (default: the task's ``max_steps``) truncates in the
  wrapper, which also sets the ``_max_episode_steps`` lerobot-eval reads; the task's env keeps
  its own length, so its observation (Jaco's time fraction ``t / max_steps``) is the one the
  policies were trained on. Longer than the task's ``max_steps`` is refused (the task's env
  ends there). Episodes never terminate early (as in ``ndp-il eval`` by default), so the
  returns are over the whole episode.
* Rendering. lerobot-eval 0.4.4 always records videos of the first 10 episodes (it calls
  ``render()`` after every reset and step), so the env always renders (``rgb_array``): from
  the observation's camera (the frame of the observation is reused) or, without one, from the
  task's default camera.
* One gymnasium id for every task (:data:`GYM_ID`, registered when this module is imported),
  the task passed in ``gym_kwargs``: a task added by a plugin needs no registration here. It
  is registered without gymnasium's ``OrderEnforcing`` wrapper, because lerobot-eval looks
  for ``task_description`` with ``hasattr`` on the env ``gym.make`` returns (a wrapper hides
  it, and the policy would get an empty task string).
* ``fps`` is the task's control rate (20 Hz Jaco, 80 Hz Meta-World): the simulator's step is
  fixed, so another value is refused rather than mislabelled.
* Errors. Bad input (unknown task or camera, an episode length, noise scale or fps out of
  range) raises :class:`~ndp_il.core.errors.NdpError` with one line naming the choices.
  draccus wraps an exception raised while it builds the config (``__post_init__``) in a
  ``DecodingError`` (a ``ValueError`` in a ``ParsingError``) and lerobot's programs catch
  nothing, so Python would print two chained tracebacks; in a ``lerobot-*`` program this
  module therefore installs a ``sys.excepthook`` that prints an uncaught exception caused by
  an ``NdpError`` (through ``raise ... from`` links) as one line, ``lerobot-eval: error:
  <message>``, and exits with status 2 (as ``ndp-il`` and argparse do for bad input); every
  other exception goes to the previous hook. ``NDP_IL_DEBUG=1`` keeps the tracebacks (as for
  ``ndp-il``).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from ndp_il.core.errors import NdpError, OptionError, as_lerobot_flag, message, param
from ndp_il.envs.observation_layout import ObservationLayout
from ndp_il.envs.registry import TaskSpec, make_camera_env, task_names, task_spec

ENV_TYPE = "ndp_il"
"""The ``--env.type`` of ndp-il's tasks."""

GYM_ID = "ndp_il/LeRobotTask-v0"
"""The gymnasium id lerobot's ``make_env`` builds (:class:`NdpIlTaskEnv`, any task)."""


def _camera_or_none(camera: str | None) -> str | None:
    """None for no camera (None or the empty string), else the name."""
    return camera if camera else None


def _check_episode_length(spec: TaskSpec, episode_length: int | None) -> int:
    """The episode length to run: the task's ``max_steps`` for None, else checked.

    Raises:
        NdpError: Not an integer in ``1 .. max_steps``.
    """
    if episode_length is None:
        return spec.max_steps
    if isinstance(episode_length, bool) or not isinstance(episode_length, int) \
            or not 1 <= episode_length <= spec.max_steps:
        raise NdpError(f"episode_length must be an integer from 1 to {spec.max_steps} (the "
                       f"{spec.name} task's episode length), got {episode_length!r}")
    return episode_length


def _check_noise_scale(noise_scale: float) -> float:
    """``noise_scale`` as a float, refused unless finite and ``>= 0`` (:class:`NdpError`)."""
    try:
        value = float(noise_scale)
    except (TypeError, ValueError):
        value = math.nan
    if not 0 <= value < math.inf:
        raise NdpError(f"noise_scale must be a finite number >= 0, got {noise_scale!r}")
    return value


def _known_task(task: str | None) -> TaskSpec:
    """The spec of ``task``; an unknown name is one line naming the choices (:class:`NdpError`)."""
    if task not in task_names():
        raise OptionError(f"unknown {param('env.task')} {task!r} for "
                          f"{param('env.type', ENV_TYPE)}; choose from "
                       f"{', '.join(task_names())}")
    return task_spec(task)


class NdpIlTaskEnv(gym.Env):
    """A task of ndp-il with LeRobot's observation names (see the module docstring).

    Args:
        task: One of :func:`ndp_il.envs.registry.task_names`.
        camera: The camera of the ``pixels`` observation (None or ``""``: state only).
        episode_length: Steps before truncation (None: the task's ``max_steps``).
        noise_scale: Start-position noise scale, as :func:`ndp_il.envs.registry.make_env`.
        render_mode: Only ``"rgb_array"`` (the env always renders; None means the same).

    Raises:
        NdpError: An unknown task or camera, or an episode length or noise scale out of range.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str, camera: str | None = None, episode_length: int | None = None,
                 noise_scale: float = 1.0, render_mode: str | None = "rgb_array") -> None:
        if render_mode not in (None, "rgb_array"):
            raise NdpError(f"render_mode must be 'rgb_array', got {render_mode!r}")
        self.task_spec = _known_task(task)
        self.episode_length = _check_episode_length(self.task_spec, episode_length)
        self._max_episode_steps = self.episode_length  # what lerobot-eval runs at most
        self.pixels_camera = _camera_or_none(camera)
        self.env, self.camera = make_camera_env(task, None, self.pixels_camera,
                                                noise_scale=_check_noise_scale(noise_scale))
        self.render_mode = "rgb_array"
        self.metadata = {**type(self).metadata, "render_fps": self.task_spec.control_hz}
        self.task = self.task_spec.name
        self.task_description = self.task_spec.description  # the datasets' ``task`` string
        self._stored = ObservationLayout.of_task(self.task_spec)
        robot, environment = self._stored.sizes
        spaces: dict[str, gym.Space] = {
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (robot,), np.float32),
            "environment_state": gym.spaces.Box(-np.inf, np.inf, (environment,), np.float32),
        }
        self._frame: np.ndarray | None = None
        if self.pixels_camera is not None:
            self.env.reset(seed=0)
            shape = self.env.render().shape
            spaces["pixels"] = gym.spaces.Dict(
                {self.camera: gym.spaces.Box(0, 255, shape, np.uint8)})
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = self.env.action_space
        self._steps = 0
        self._success_so_far = False

    def _observation(self, s: np.ndarray) -> dict[str, Any]:
        """The dict observation of ``s`` (and, with a camera, of the current frame)."""
        s = np.asarray(s, dtype=np.float32)
        observation: dict[str, Any] = self._stored.agent_observation(s)
        observation.setdefault("environment_state", s[:0])  # a task of no objects
        if self.pixels_camera is not None:
            self._frame = np.asarray(self.env.render(), dtype=np.uint8)
            observation["pixels"] = {self.camera: self._frame}
        return observation

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode: the task env's ``reset(seed=seed)``, so a seed fixes the episode.

        Args:
            seed: The episode's seed (None: the task env's generator continues).
            options: Passed on.

        Returns:
            ``(observation, info)``; ``info["is_success"]`` is False.
        """
        super().reset(seed=seed)
        s, info = self.env.reset(seed=seed, options=options)
        self._steps = 0
        self._success_so_far = False
        info = {**info, "is_success": False, "step_success": False}
        return self._observation(s), info

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool,
                                                 dict[str, Any]]:
        """One step of the task env with ``a = action`` (float32, as ``ndp-il eval``).

        Returns:
            ``(observation, r, terminated, truncated, info)``; truncated after
            ``episode_length`` steps; ``info["is_success"]`` is the episode's success so far by
            the task's rule, ``info["step_success"]`` the task's predicate at this step.

        Raises:
            NdpError: A non-finite action.
        """
        a = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        if not np.isfinite(a).all():
            raise NdpError(f"the policy returned a non-finite action at step {self._steps}")
        s, reward, terminated, truncated, info = self.env.step(a)
        self._steps += 1
        now = bool(info.get("is_success", False))
        self._success_so_far = self._success_so_far or now
        success = self._success_so_far if self.task_spec.success_at_any_step else now
        info = {**info, "is_success": success, "step_success": now}
        truncated = bool(truncated) or self._steps >= self.episode_length
        return self._observation(s), float(reward), bool(terminated), truncated, info

    def render(self) -> np.ndarray:
        """The current frame, ``(H, W, 3)`` uint8 (the observation's, when it has one)."""
        if self._frame is not None:
            return self._frame
        return self.env.render()

    def close(self) -> None:
        """Close the task env."""
        self.env.close()
        super().close()


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class NdpIlEnvConfig(EnvConfig):
    """``--env.type=ndp_il``: one of ndp-il's tasks in lerobot-eval (and lerobot-train's eval).

    Attributes:
        task: The task (``--env.task``), one of :func:`ndp_il.envs.registry.task_names`.
        fps: The task's control rate, Hz (None: that rate; another value is refused).
        episode_length: Steps per episode (None: the task's ``max_steps``; at most that).
        camera: The camera of ``observation.images.<camera>`` (None or ``""``: state only).
        noise_scale: Start-position noise scale (1: the task; 2: the robustness study's).
        features: Filled in from the task (the names and shapes ``ndp-il collect`` writes).
        features_map: The env's observation keys -> LeRobot's feature names.

    Raises:
        NdpError: Unknown task or camera, ``fps`` other than the task's, ``episode_length``
            or ``noise_scale`` out of range (one line each).
    """

    task: str | None = "pick"
    fps: int | None = None
    episode_length: int | None = None
    camera: str | None = None
    noise_scale: float = 1.0
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        spec = _known_task(self.task)
        rate = int(round(spec.control_hz))
        if self.fps is None:
            self.fps = rate
        elif self.fps != rate:
            raise OptionError(f"{param('env.fps')} {self.fps!r} is not the {spec.name} task's "
                              f"control rate; "
                           f"leave it out or give {rate}")
        self.episode_length = _check_episode_length(spec, self.episode_length)
        self.noise_scale = _check_noise_scale(self.noise_scale)
        self.camera = _camera_or_none(self.camera)
        robot, environment = ObservationLayout.of_task(spec).sizes
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(spec.act_dim,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(robot,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(environment,)),
        }
        self.features_map = {ACTION: ACTION, "agent_pos": OBS_STATE,
                             "environment_state": OBS_ENV_STATE}
        if self.camera is not None:
            key = f"pixels/{self.camera}"
            self.features[key] = PolicyFeature(type=FeatureType.VISUAL,
                                               shape=self._frame_shape(spec))
            self.features_map[key] = f"{OBS_IMAGES}.{self.camera}"
        _check_evaluated_policy(spec.name, self.camera)

    def _frame_shape(self, spec: TaskSpec) -> tuple[int, int, int]:
        """``(H, W, 3)`` of the camera's frames, rendered once as ``collect --video`` does.

        Raises:
            NdpError: An unknown camera (one line naming the env's cameras).
        """
        env, _ = make_camera_env(spec.name, 0, self.camera, noise_scale=self.noise_scale)
        try:
            env.reset(seed=0)
            return tuple(int(n) for n in env.render().shape)
        finally:
            env.close()

    @property
    def package_name(self) -> str:
        """The module whose import registers :data:`GYM_ID` (this one)."""
        return __name__

    @property
    def gym_id(self) -> str:
        """:data:`GYM_ID`: one id for every task."""
        return GYM_ID

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        """The arguments of :class:`NdpIlTaskEnv`."""
        return {"task": self.task, "camera": self.camera, "episode_length": self.episode_length,
                "noise_scale": self.noise_scale}


def _check_evaluated_policy(task: str, camera: str | None) -> None:
    """In ``lerobot-eval``, refuse (one line) a ``--policy.path`` that cannot act in ``task``.

    lerobot-eval builds the policy with the env's features and loads the weights into it, so a
    policy of another task fails inside torch (``size mismatch for ...``, ``mat1 and mat2
    shapes cannot be multiplied``) and a camera policy without ``--env.camera`` inside the
    policy (``KeyError``), each a traceback after the renderer started. The env's config is
    built first, before any env or policy: the policy's ``config.json`` is checked here
    against the task (:func:`~ndp_il.lerobot.evaluate.check_policy_features`, as ``ndp-il
    eval`` checks it) and its camera against ``--env.camera``. A path that is not a local
    LeRobot policy folder is left to lerobot.
    """
    program = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    if not program.startswith(("lerobot-eval", "lerobot_eval")):
        return
    from lerobot.configs.parser import get_path_arg

    from ndp_il.lerobot.evaluate import check_policy_features, lerobot_policy_config

    path = get_path_arg("policy", sys.argv[1:])
    config = None if path is None else lerobot_policy_config(path)
    if config is None:
        return
    wanted = check_policy_features(config, task)
    if wanted is not None and camera is None:
        raise NdpError(f"the policy at {path} reads camera {wanted!r}: pass "
                       f"{param('env.camera', wanted)}")
    if wanted is not None and camera != wanted:
        raise NdpError(f"the policy at {path} reads camera {wanted!r}, not {param('env.camera')} "
                       f"{camera!r}")


def _ndp_error_in(error: BaseException | None) -> NdpError | None:
    """The first :class:`NdpError` in ``error``'s chain of explicit causes, else None.

    Only ``raise ... from`` links are followed (draccus wraps with one), not ``__context__``:
    an unrelated error raised while handling an ``NdpError`` keeps its traceback.
    """
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, NdpError):
            return error
        seen.add(id(error))
        error = error.__cause__
    return None


def _install_one_line_errors() -> None:
    """In a ``lerobot-*`` program, print uncaught :class:`NdpError` chains as one line."""
    program = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    if not program.startswith(("lerobot-", "lerobot_")) or os.environ.get("NDP_IL_DEBUG"):
        return
    previous = sys.excepthook
    if getattr(previous, "ndp_il_one_line", False):
        return

    def hook(kind: type[BaseException], error: BaseException, trace: Any) -> None:
        found = _ndp_error_in(error)
        if found is None:
            previous(kind, error, trace)
            return
        text = message(found, as_lerobot_flag).strip().splitlines()
        print(f"{program}: error: {text[0] if text else type(found).__name__}",
              file=sys.stderr, flush=True)
        raise SystemExit(2)  # Python exits with it; 2 as ndp-il's and argparse's input errors

    hook.ndp_il_one_line = True  # type: ignore[attr-defined]
    sys.excepthook = hook


def _register_gym_id() -> None:
    """Register :data:`GYM_ID` with gymnasium (idempotent)."""
    if GYM_ID not in gym.registry:
        # no OrderEnforcing wrapper: lerobot-eval looks up ``task_description`` with ``hasattr``
        # on the env ``gym.make`` returns, which a wrapper would hide
        gym.register(id=GYM_ID, entry_point=f"{__name__}:NdpIlTaskEnv", order_enforce=False)


_register_gym_id()
_install_one_line_errors()
