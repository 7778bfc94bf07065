"""What the robot policies share: inputs, the observation normaliser, the action queue.

Notation: ``s`` observation (raw; normalised inside the policy with the training split's
statistics, which travel in the weights), ``a`` action in ``[-1, 1]``, ``a_{t-1}`` the previous
action (zeros after :meth:`RobotPolicy.reset`), ``y`` / ``u`` the task's DMP state in action units
(:class:`ndp_il.envs.registry.DMPState`). A policy predicts a chunk of ``k`` actions
(:meth:`RobotPolicy.predict_chunk`), queues them (clipped to ``[-1, 1]``, as the env clips) and
pops one per step; it replans when the queue is empty: every step for the MLP (k = 1), every
``k`` steps for NDP, once per episode for CNN-DMP (k = T).

Inputs (``inputs`` option): ``state`` feeds the whole normalised ``s`` to an MLP trunk;
``image`` feeds the camera frame through :class:`~ndp_il.models.backbones.CameraEncoder` and
only the robot's own entries of ``s`` (``TaskSpec.robot_index``: objects and goals must come
from the image). ``auto`` takes ``image`` when the training dataset has a camera stream. A
batch / observation is a dict: ``state (B, obs)``, ``previous_action (B, act)`` and, for image
policies, ``image (B, 3, 64, 64)`` in [0, 1].

Gripper (``gripper`` option). ``binary`` sends the sign of the predicted absolute command
(the action entry after the stepped ones: the Jaco finger command) as -1 / +1; ``continuous``
sends it as predicted; ``auto`` is binary where the task's command is an open / close switch
(:attr:`~ndp_il.envs.registry.TaskSpec.binary_command`: Jaco). Why: the demonstrated finger
command is (almost) always -1 or +1, the regressed one is not, and a half-closed hand lets
the cube slip during a throw's swing; the command is also part of ``s`` (Jaco ``s[24]``), so a
continuous command feeds the policy states it never saw. Only acting is affected; the loss is
the MSE on the demonstrated actions either way.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import task_spec
from ndp_il.models.backbones import CAMERA_SIDE, CameraEncoder, mlp
from ndp_il.models.normalizer import Normalizer
from ndp_il.models.policy import Policy

INPUTS = ("auto", "state", "image")
GRIPPER_MODES = ("auto", "binary", "continuous")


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
    image_side = CAMERA_SIDE  # the data module resizes camera frames to this square

    def __init__(self, config, task: str, normalizer: Normalizer | None = None,
                 camera: str | None = None):
        super().__init__()
        self.config = config
        self.task = task
        self.spec = task_spec(task)
        self.camera = camera
        choice = getattr(config, "inputs", "image" if self.requires_images else "state")
        if choice == "auto":
            choice = "image" if camera is not None else "state"
        if choice == "image" and camera is None:
            raise NdpError(f"model {self.model_name!r} with image inputs needs a dataset with a "
                           f"camera stream (collect --video); this one has state only")
        self.uses_images = choice == "image"
        mean = torch.zeros(self.spec.obs_dim)
        std = torch.ones(self.spec.obs_dim)
        if normalizer is not None:
            obs_mean, obs_std = normalizer.stats["observation"]
            mean, std = torch.tensor(obs_mean), torch.tensor(obs_std)
        self.register_buffer("obs_mean", mean.float())
        self.register_buffer("obs_std", std.float())
        index = self.spec.robot_index if self.uses_images else tuple(range(self.spec.obs_dim))
        self.register_buffer("state_index", torch.tensor(index, dtype=torch.long),
                             persistent=False)
        self.encoder = CameraEncoder() if self.uses_images else None
        self.n_inputs = len(index) + (CameraEncoder.out_features if self.uses_images else 0)
        gripper = getattr(config, "gripper", "auto")
        self.binary_command = gripper == "binary" or (gripper == "auto"
                                                      and self.spec.binary_command)
        self._queue: list[torch.Tensor] = []
        self._previous: torch.Tensor | None = None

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
        """The actions sent for a predicted chunk: clipped, the command binary if so set."""
        chunk = chunk.clamp(-1.0, 1.0)
        if self.binary_command:
            command = self.spec.y.n_delta
            chunk = chunk.clone()
            chunk[..., command] = torch.where(chunk[..., command] > 0, 1.0, -1.0)
        return chunk

    def reset(self) -> None:
        """Empty the action queue and forget the previous action."""
        self._queue = []
        self._previous = None

    @torch.no_grad()
    def select_action(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """The next action ``(B, act)`` for ``observation["observation.state"] (B, obs)``.

        Image policies also read ``observation["observation.image"] (B, 3, 64, 64)``.
        """
        state = observation["observation.state"]
        if not self._queue:
            previous = self._previous
            if previous is None or previous.shape[0] != state.shape[0]:
                previous = state.new_zeros(state.shape[0], self.spec.act_dim)
            inputs = {"state": state, "previous_action": previous}
            if self.uses_images:
                inputs["image"] = observation["observation.image"]
            self._queue = list(self.act_chunk(self.predict_chunk(inputs)).unbind(1))
        action = self._queue.pop(0)
        self._previous = action
        return action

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
            observation = {"observation.state": state}
            if self.uses_images and not self._queue:
                observation["observation.image"] = frame_tensor(env.render()).to(device)
            return self.select_action(observation)[0].cpu().numpy()

        return act


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the unmasked steps of ``(B, k, act)`` chunks (mask ``(B, k)``)."""
    weight = mask[..., None].expand_as(prediction)
    return ((prediction - target) ** 2 * weight).sum() / weight.sum().clamp_min(1.0)
