"""How the observation ``s`` is stored as LeRobot features, and read back: one layout for all.

Notation: ``s`` the observation of a task (``obs_dim`` entries, the task's order), split into
the robot's entries ``s[robot_index]`` (proprioception, targets, the episode time) and the
environment's ``s[environment_index]`` (objects and goals). A dataset stores them as the
features :data:`STATE_KEY` and :data:`ENVIRONMENT_KEY`, LeRobot's convention; the action
``a`` is :data:`ACTION_KEY`, a camera ``observation.images.<name>`` (:data:`CAMERA_PREFIX`).

Three layouts, all one :class:`ObservationLayout`:

- a task's split layout (what ``ndp-il collect`` writes): ``observation.state = s[robot]``,
  ``observation.environment_state = s[environment]``;
- a task's whole layout (datasets collected before ``s`` was split):
  ``observation.state = s``, no environment feature;
- the layout of a dataset of no task: ``s = [observation.state,
  observation.environment_state]`` (the environment part may be absent).

Every face asks this module: collection writes with :meth:`ObservationLayout.split`, the
dataset reader and the LeRobot plugin join with :meth:`ObservationLayout.join`, evaluation
of a policy of no task in a task reorders with :meth:`ObservationLayout.order`, and the
LeRobot env gives ``agent_pos`` / ``environment_state`` from :meth:`ObservationLayout.split`.

The batch keys the robot policies read (:mod:`ndp_il.models.robot_base`) are
:data:`BATCH_KEYS`: ``state (B, obs)`` is the whole ``s`` in the policy's order (never a
dataset's ``observation.state``, which is the robot's part only).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ndp_il.core.errors import NdpError

STATE_KEY = "observation.state"
ENVIRONMENT_KEY = "observation.environment_state"
ACTION_KEY = "action"
CAMERA_PREFIX = "observation.images."
AGENT_KEYS = {STATE_KEY: "agent_pos", ENVIRONMENT_KEY: "environment_state"}
"""The keys of a LeRobot gym env's observation dict, which ``preprocess_observation`` maps
onto the features."""

BATCH_KEYS = {
    "state": "(B, obs) float: the whole s, in the policy's order",
    "image": "(B, 3, 64, 64) float in [0, 1]: the camera frame (image policies)",
    "previous_action": "(B, act): a_{t-1}, what the robot executed (rest after reset)",
    "action_before": "(B, act): a_{t-2}",
    "actions": "(B, k, act): the demonstrated a_t .. a_{t+k-1} (training)",
    "mask": "(B, k): 1 for steps inside the episode (training)",
    "path": "(B, T + 1, dim): the commanded path u_0 .. u_T (CNN-DMP's training)",
}
"""The keys of a robot policy's batch and observation dicts, and what each holds."""


@dataclass(frozen=True)
class ObservationLayout:
    """Where the entries of ``s`` live in a dataset's features (see the module docstring).

    Attributes:
        obs_dim: Length of ``s``.
        robot_index: The entries of ``s`` stored in ``observation.state``, in that order.
        environment_index: The entries stored in ``observation.environment_state`` (empty:
            the dataset has no such feature).
        task: The task whose ``s`` this is, or None (a dataset of no task).
    """

    obs_dim: int
    robot_index: tuple[int, ...]
    environment_index: tuple[int, ...]
    task: str | None = None

    def __post_init__(self) -> None:
        stored = sorted((*self.robot_index, *self.environment_index))
        if stored != list(range(self.obs_dim)) or not self.robot_index:
            raise NdpError(f"an observation layout must store each of the {self.obs_dim} "
                           f"entries of s once, with at least one in {STATE_KEY}")

    # -- the three layouts ---------------------------------------------------------------
    @classmethod
    def of_task(cls, spec, *, split: bool = True) -> ObservationLayout:
        """A task's layout (a :class:`~ndp_il.envs.registry.TaskSpec` or a policy spec).

        ``split=False``: ``s`` whole in ``observation.state`` (older datasets).
        """
        task = getattr(spec, "task", None) or getattr(spec, "name", None)
        if split and spec.environment_index:
            return cls(spec.obs_dim, tuple(spec.robot_index), tuple(spec.environment_index),
                       task)
        return cls(spec.obs_dim, tuple(range(spec.obs_dim)), (), task)

    @classmethod
    def of_features(cls, state_dim: int, environment_dim: int = 0) -> ObservationLayout:
        """The layout of data of no task: ``s = [observation.state, environment_state]``."""
        return cls(state_dim + environment_dim, tuple(range(state_dim)),
                   tuple(range(state_dim, state_dim + environment_dim)))

    @classmethod
    def of_dataset(cls, features: Mapping[str, Any], spec=None) -> ObservationLayout:
        """The layout of a dataset with these features, of task ``spec`` (None: no task).

        Raises:
            NdpError: When the feature sizes fit neither of the task's layouts.
        """
        state = _length(features, STATE_KEY)
        environment = _length(features, ENVIRONMENT_KEY) if ENVIRONMENT_KEY in features else 0
        if spec is None:
            return cls.of_features(state, environment)
        return cls.for_sizes(spec, state, environment)

    @classmethod
    def for_state_size(cls, spec, state_dim: int) -> ObservationLayout | None:
        """The task's layout whose ``observation.state`` has ``state_dim`` entries, or None.

        For a policy that reads ``observation.state`` and maybe not the environment feature
        (LeRobot's ``--policy.input_features`` may leave it out).
        """
        return next((layout for layout in (cls.of_task(spec), cls.of_task(spec, split=False))
                     if layout.sizes[0] == state_dim), None)

    @classmethod
    def for_sizes(cls, spec, state_dim: int, environment_dim: int) -> ObservationLayout:
        """The task's layout whose feature sizes are these (split or whole), or a refusal."""
        layout = cls.for_state_size(spec, state_dim)
        if layout is not None and layout.sizes == (state_dim, environment_dim):
            return layout
        task = getattr(spec, "task", None) or getattr(spec, "name", None)
        split = cls.of_task(spec)
        raise NdpError(f"{STATE_KEY} {state_dim} and environment_state {environment_dim} "
                       f"entries do not fit {task}: it stores {split.sizes[0]} and "
                       f"{split.sizes[1]} (or {spec.obs_dim} and 0)")

    # -- what it answers -----------------------------------------------------------------
    @property
    def sizes(self) -> tuple[int, int]:
        """``(len(observation.state), len(observation.environment_state))`` (0: absent)."""
        return len(self.robot_index), len(self.environment_index)

    @property
    def has_environment(self) -> bool:
        """Whether the dataset has an ``observation.environment_state`` feature."""
        return bool(self.environment_index)

    @property
    def order(self) -> tuple[int, ...]:
        """The entries of ``s`` in the order ``[observation.state, environment_state]``."""
        return (*self.robot_index, *self.environment_index)

    @property
    def keys(self) -> tuple[str, ...]:
        """The dataset features that hold ``s``."""
        return (STATE_KEY, ENVIRONMENT_KEY) if self.has_environment else (STATE_KEY,)

    def shapes(self) -> dict[str, tuple[int]]:
        """Each feature's shape."""
        shapes = {STATE_KEY: (len(self.robot_index),)}
        if self.has_environment:
            shapes[ENVIRONMENT_KEY] = (len(self.environment_index),)
        return shapes

    def names(self, observation_names) -> dict[str, list[str]]:
        """Each feature's entry names, from a name per entry of ``s``."""
        parts = {STATE_KEY: [str(observation_names[i]) for i in self.robot_index]}
        if self.has_environment:
            parts[ENVIRONMENT_KEY] = [str(observation_names[i]) for i in self.environment_index]
        return parts

    def split(self, s):
        """``s (..., obs_dim)`` (numpy or torch) -> the features' values, a dict by key.

        numpy values are C-contiguous copies (numpy's sums, hence the dataset statistics,
        depend on the memory layout).
        """
        parts = {STATE_KEY: _take(s, self.robot_index)}
        if self.has_environment:
            parts[ENVIRONMENT_KEY] = _take(s, self.environment_index)
        return parts

    def agent_observation(self, s) -> dict[str, Any]:
        """:meth:`split` under a LeRobot gym env's keys (:data:`AGENT_KEYS`)."""
        return {AGENT_KEYS[key]: value for key, value in self.split(s).items()}

    def join(self, parts: Mapping[str, Any]):
        """The inverse of :meth:`split`: the features' values -> ``s (..., obs_dim)``."""
        state = parts[STATE_KEY]
        if not self.has_environment:
            return state
        environment = parts[ENVIRONMENT_KEY]
        if _is_torch(state):
            import torch

            joined = torch.cat([state, environment.to(state.dtype)], dim=-1)
            out = torch.empty_like(joined)
            out[..., torch.tensor(self.order, device=joined.device)] = joined
            return out
        joined = np.concatenate([state, np.asarray(environment, dtype=state.dtype)], axis=-1)
        out = np.empty_like(joined)
        out[..., list(self.order)] = joined
        return out


def _length(features: Mapping[str, Any], key: str) -> int:
    feature = features.get(key)
    shape = feature.get("shape") if isinstance(feature, Mapping) else getattr(feature, "shape",
                                                                              None)
    if shape is None or len(tuple(shape)) != 1:
        raise NdpError(f"{key} must be a vector feature, it has shape {shape}")
    return int(tuple(shape)[0])


def _is_torch(value) -> bool:
    return type(value).__module__.startswith("torch")


def _take(s, index: tuple[int, ...]):
    if _is_torch(s):
        import torch

        return s[..., torch.tensor(index, dtype=torch.long, device=s.device)]
    return np.ascontiguousarray(np.asarray(s)[..., list(index)])
