"""What the robot policies share: inputs, the normalisers, the action queue, the policy spec.

Notation: ``s`` observation (raw; normalised inside the policy with the training split's
statistics, which travel in the weights), ``a`` action, ``a_{t-1}`` / ``a_{t-2}`` the previous
actions (after :meth:`RobotPolicy.reset`, the *rest action*: zeros, or the mean action for
``y = a``), ``y`` / ``u`` the DMP state in action units
(:class:`ndp_il.envs.registry.DMPState`). A policy predicts a chunk of ``k`` actions
(:meth:`RobotPolicy.predict_chunk`, in action units), queues them (clipped to ``[-1, 1]``
where the task's env clips) and pops one per step; it replans when the queue is empty: every
step for the MLP (k = 1), every ``k`` steps for NDP, once per episode for CNN-DMP (k = T).

What a policy is built for is a :class:`~ndp_il.envs.policy_spec.PolicySpec`: a task's
(``y`` option ``task``), or a dataset's features with ``y = a`` (option ``action``: any LeRobot
dataset; the policy then predicts normalised actions ``(a - mean_a) / std_a``, which
:meth:`RobotPolicy.to_units` / :meth:`RobotPolicy.from_units` convert); ``auto`` takes the
task where the dataset names one. The resolved choice is written back into the config, so
the checkpoint records it, and the spec itself is recorded beside it.

Inputs (``inputs`` option): ``state`` feeds the whole normalised ``s`` to an MLP trunk;
``image`` feeds the camera frame through :class:`~ndp_il.models.backbones.CameraEncoder` and
only the robot's own entries of ``s`` (``PolicySpec.robot_index``: objects and goals must come
from the image). ``auto`` takes ``image`` when the training dataset has a camera stream. A
batch / observation is a dict with the keys of
:data:`~ndp_il.envs.observation_layout.BATCH_KEYS`: ``state (B, obs)`` (the whole ``s``, not a
dataset's ``observation.state``, which is the robot's part), ``previous_action`` and
``action_before`` ``(B, act)`` and, for image policies, ``image (B, 3, 64, 64)`` in [0, 1].

Gripper (``gripper`` option). ``binary`` sends the sign of the predicted absolute command
(the action entry after the stepped ones: the Jaco finger command) as -1 / +1; ``continuous``
sends it as predicted; ``auto`` is binary where the task's command is an open / close switch
(:attr:`~ndp_il.envs.registry.TaskSpec.binary_command`: Jaco). Why: the demonstrated finger
command is (almost) always -1 or +1, the regressed one is not, and a half-closed hand lets
the cube slip during a throw's swing; the command is also part of ``s`` (Jaco ``s[24]``), so a
continuous command feeds the policy states it never saw. Only acting is affected; the loss is
the MSE on the demonstrated actions either way. Data of no task has no such switch.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn

from ndp_il.core.errors import NdpError, param
from ndp_il.envs.policy_spec import Y_CHOICES, PolicySpec, resolve_policy_spec
from ndp_il.models.backbones import CAMERA_SIDE, CameraEncoder, mlp
from ndp_il.models.normalizer import Normalizer
from ndp_il.models.policy import Policy

INPUTS = ("auto", "state", "image")
GRIPPER_MODES = ("auto", "binary", "continuous")
__all__ = ["GRIPPER_MODES", "INPUTS", "Y_CHOICES", "RobotPolicy", "frame_tensor", "masked_mse",
           "policy_spec_of"]


def policy_spec_of(config, task: str | None = None, spec: PolicySpec | None = None,
                   layout: dict | None = None, *, integrates_actions: bool = True) -> PolicySpec:
    """The spec a policy with ``config`` is built for: ``spec`` (a checkpoint's) or resolved.

    Resolved from the config's ``y`` option, the dataset's task (None: none) and its
    ``layout`` (:attr:`ndp_il.data.robot_dataset.RobotDemos.layout`).
    """
    if spec is not None:
        return spec
    return resolve_policy_spec(getattr(config, "y", "auto"), task, layout,
                               integrates_actions=integrates_actions)


def frame_tensor(frame: np.ndarray) -> torch.Tensor:
    """One rendered ``(H, W, 3)`` uint8 frame -> ``(1, 3, 64, 64)`` float in [0, 1]."""
    from ndp_il.data.robot_dataset import resize_frames

    small = resize_frames(np.asarray(frame)[None, ..., :3], CAMERA_SIDE)
    return torch.from_numpy(small).permute(0, 3, 1, 2).float() / 255.0


class RobotPolicy(Policy):
    """Base of the robot policies: inputs -> chunk of actions, a queue, a normaliser."""

    # "steps": StepChunks; "episodes": EpisodePaths (ndp_il.training.robot_data)
    sample_unit = "steps"
    requires_images = False
    integrates_actions = False  # a DMP over the actions (NDP, CNN-DMP): no actions as steps
    ensemble: float | None = None  # temporal ensembling's coefficient (None: a plan queue)
    image_side = CAMERA_SIDE  # the data module resizes camera frames to this square

    def __init__(self, config, task: str | None = None, normalizer: Normalizer | None = None,
                 camera: str | None = None, *, spec: PolicySpec | None = None,
                 layout: dict | None = None):
        super().__init__()
        self.spec = policy_spec_of(config, task, spec, layout,
                                   integrates_actions=self.integrates_actions)
        if hasattr(config, "y"):  # the checkpoint records the y in effect, not "auto"
            config = dataclasses.replace(config, y=self.spec.y_source)
        self.config = config
        self.task = self.spec.task
        self.camera = camera
        choice = getattr(config, "inputs", "image" if self.requires_images else "state")
        if choice == "auto":
            choice = "image" if camera is not None else "state"
        if choice == "image" and camera is None:
            raise NdpError(f"model {self.model_name!r} with image inputs needs a dataset with a "
                           f"camera stream (collect with {param('video', True)}); this one has "
                           f"state only")
        self.uses_images = choice == "image"
        obs, act = self.spec.obs_dim, self.spec.act_dim
        mean, std = torch.zeros(obs), torch.ones(obs)
        act_mean, act_std = torch.zeros(act), torch.ones(act)
        if normalizer is not None:
            obs_mean, obs_std = normalizer.stats["observation"]
            mean, std = torch.tensor(obs_mean), torch.tensor(obs_std)
            if self.spec.normalize_actions:
                if "action" not in normalizer.stats:
                    raise NdpError("y=action needs the action statistics of the training "
                                   "split, and the normaliser has none")
                act_mean, act_std = (torch.tensor(v) for v in normalizer.stats["action"])
        if len(mean) != obs or len(act_mean) != act:
            raise NdpError(f"the normaliser's statistics ({len(mean)} observation, "
                           f"{len(act_mean)} action entries) do not fit the policy "
                           f"({obs}, {act})")
        self.register_buffer("obs_mean", mean.float())
        self.register_buffer("obs_std", std.float())
        # not in the weights: they come with normalization.json (older checkpoints have none)
        self.register_buffer("act_mean", act_mean.float(), persistent=False)
        self.register_buffer("act_std", act_std.float(), persistent=False)
        index = self.spec.robot_index if self.uses_images else tuple(range(obs))
        self.register_buffer("state_index", torch.tensor(index, dtype=torch.long),
                             persistent=False)
        self.encoder = CameraEncoder() if self.uses_images else None
        self.n_inputs = len(index) + (CameraEncoder.out_features if self.uses_images else 0)
        gripper = getattr(config, "gripper", "auto")
        if gripper == "binary" and self.spec.command_index is None:
            raise NdpError("gripper=binary needs a task's command entry; data of no task has "
                           "none (use gripper=auto or continuous)")
        self.binary_command = gripper == "binary" or (gripper == "auto"
                                                      and self.spec.binary_command)
        self._queue: list[torch.Tensor] = []
        self._plans: list[torch.Tensor] = []  # temporal ensembling: the plans, newest first
        self._previous: torch.Tensor | None = None
        self._before: torch.Tensor | None = None

    def to_units(self, actions: torch.Tensor) -> torch.Tensor:
        """Actions -> the policy's action units (normalised for ``y = a``, else as they are)."""
        if not self.spec.normalize_actions:
            return actions
        return (actions - self.act_mean) / self.act_std

    def from_units(self, units: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`to_units`."""
        if not self.spec.normalize_actions:
            return units
        return units * self.act_std + self.act_mean

    def rest_action(self) -> np.ndarray:
        """``a_{t-1}`` before the first action: 0 in action units (the mean action for y = a)."""
        return self.from_units(torch.zeros_like(self.act_mean)).detach().cpu().numpy()

    def dmp_start(self, inputs: dict[str, torch.Tensor]):
        """``(u, du)``: the DMP state at the inputs' step, in action units."""
        before = inputs.get("action_before")
        return self.spec.y.start(inputs["state"], self.to_units(inputs["previous_action"]),
                                 None if before is None else self.to_units(before))

    @property
    def chunk(self) -> int:
        """Actions per plan ``k``."""
        raise NotImplementedError

    def trunk(self, out_features: int) -> nn.Sequential:
        """The shared MLP shape: ``layers`` hidden ReLU layers of ``hidden``, linear output."""
        c = self.config
        return mlp((self.n_inputs, *([c.hidden] * c.layers), out_features),
                   final_activation=False)

    def features(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The trunk's input: the normalised ``s`` and the camera features.

        With images, only the robot's entries of ``s``.
        """
        state = ((inputs["state"] - self.obs_mean) / self.obs_std)[:, self.state_index]
        if self.encoder is None:
            return state
        return torch.cat([self.encoder(inputs["image"]), state], dim=1)

    def predict_chunk(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Unclipped actions ``(B, k, act)`` for a batch of inputs (see the module docstring)."""
        raise NotImplementedError

    def act_chunk(self, chunk: torch.Tensor) -> torch.Tensor:
        """The actions sent for a predicted chunk (action units): clipped, the switch binary."""
        chunk = self.from_units(chunk)
        if self.spec.clip:
            chunk = chunk.clamp(-1.0, 1.0)
        if self.binary_command:
            command = self.spec.command_index
            chunk = chunk.clone()
            chunk[..., command] = torch.where(chunk[..., command] > 0, 1.0, -1.0)
        return chunk

    def reset(self) -> None:
        """Empty the action queue and forget the previous actions."""
        self._queue = []
        self._plans = []
        self._previous = None
        self._before = None

    @torch.no_grad()
    def select_action(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """The next action ``(B, act)`` for ``observation["state"] (B, obs)``, the whole ``s``.

        Image policies also read ``observation["image"] (B, 3, 64, 64)`` (the keys are
        :data:`~ndp_il.envs.observation_layout.BATCH_KEYS`).
        """
        if self.ensemble is not None:
            action = self._ensembled_action(observation)
        else:
            if not self._queue:
                plan = self.act_chunk(self.predict_chunk(self._plan_inputs(observation)))
                self._queue = list(plan.unbind(1))
            action = self._queue.pop(0)
        # a_{t-2}: the action before the previous one, or the previous one while only one
        # is known (the velocity is 0 until two actions are)
        self._before = action if self._previous is None else self._previous
        self._previous = action
        return action

    def _plan_inputs(self, observation: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A plan's inputs: the observation and the two previous actions (rest at the start)."""
        state = observation["state"]
        previous, before = self._previous, self._before
        if previous is None or previous.shape[0] != state.shape[0]:
            rest = torch.as_tensor(self.rest_action(), device=state.device)
            previous = before = rest.expand(state.shape[0], -1).clone()
        inputs = {"state": state, "previous_action": previous, "action_before": before}
        if self.uses_images:
            inputs["image"] = observation["image"]
        return inputs

    def _ensembled_action(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """ACT's temporal ensembling: a plan every step, the plans covering it averaged.

        The plan made ``j`` steps ago covers this step with its entry ``j`` (``j < k``); with
        ``n`` such plans, the oldest is weighted ``exp(0)`` and each newer one ``exp(-m)``
        times the one before (ACT's ``w_i = exp(-m i)``, ``i = 0`` the oldest). The average is
        taken in action units, then clipped and the switch made binary.
        """
        plan = self.predict_chunk(self._plan_inputs(observation))
        if self._plans and self._plans[0].shape[0] != plan.shape[0]:
            self._plans = []
        self._plans = [plan, *self._plans][:self.chunk]
        covering = torch.stack([p[:, age] for age, p in enumerate(self._plans)])
        ages = torch.arange(len(self._plans) - 1, -1, -1, device=plan.device)
        weights = torch.exp(-self.ensemble * ages.to(plan.dtype))
        mean = (weights[:, None, None] * covering).sum(0) / weights.sum()
        return self.act_chunk(mean[:, None])[:, 0]

    def observe_executed(self, action: torch.Tensor) -> None:
        """Remember ``action (B, act)``, what the robot executed, as ``a_{t-1}``.

        For a step another actor took (DAgger's expert steps). The plan queue is left as it
        is, so NDP still replans every ``k`` steps.
        """
        if self._previous is not None:
            self._previous = action.to(self._previous)

    def env_policy(self, env=None):
        """A numpy ``s -> a`` callable for :func:`ndp_il.envs.rollout.run_episode`.

        Call :meth:`reset` before each episode. Image policies render ``env`` (built with
        :func:`ndp_il.envs.registry.make_camera_env` and the training camera) at every step.
        """
        device = self.obs_mean.device
        if self.uses_images and env is None:
            raise NdpError("an image policy needs the env it acts in, to render its camera")

        def act(obs: np.ndarray) -> np.ndarray:
            state = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=device)[None]
            observation = {"state": state}
            if self.uses_images and (not self._queue or self.ensemble is not None):
                observation["image"] = frame_tensor(env.render()).to(device)
            return self.select_action(observation)[0].cpu().numpy()

        return act


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the unmasked steps of ``(B, k, act)`` chunks (mask ``(B, k)``)."""
    weight = mask[..., None].expand_as(prediction)
    return ((prediction - target) ** 2 * weight).sum() / weight.sum().clamp_min(1.0)
