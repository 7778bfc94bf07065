"""What the robot policies share: the observation normaliser, the action queue, the env hook.

Notation: ``s`` observation (raw; normalised inside the policy with the training split's
statistics, which travel in the weights), ``a`` action in ``[-1, 1]``, ``a_{t-1}`` the previous
action (zeros after :meth:`RobotPolicy.reset`), ``y`` / ``u`` the task's DMP state in action units
(:class:`ndp_il.envs.registry.DMPState`). A policy predicts a chunk of ``k`` actions
(:meth:`RobotPolicy.predict_chunk`), queues them (clipped to ``[-1, 1]``, as the env clips) and
pops one per step; it replans when the queue is empty: every step for the MLP (k = 1), every
``k`` steps for NDP, once per episode for CNN-DMP (k = T).
"""

from __future__ import annotations

import numpy as np
import torch

from ndp_il.envs.registry import task_spec
from ndp_il.models.backbones import mlp
from ndp_il.models.policy import Policy
from ndp_il.normalizer import Normalizer


class RobotPolicy(Policy):
    """Base of the robot policies: ``s -> chunk of actions``, a queue, a normaliser."""

    sample_unit = "steps"  # "steps": StepChunks; "episodes": EpisodePaths (ndp_il.robot_data)

    def __init__(self, config, task: str, normalizer: Normalizer | None = None):
        super().__init__()
        self.config = config
        self.task = task
        self.spec = task_spec(task)
        mean = torch.zeros(self.spec.obs_dim)
        std = torch.ones(self.spec.obs_dim)
        if normalizer is not None:
            obs_mean, obs_std = normalizer.stats["observation"]
            mean, std = torch.tensor(obs_mean), torch.tensor(obs_std)
        self.register_buffer("obs_mean", mean.float())
        self.register_buffer("obs_std", std.float())
        self._queue: list[torch.Tensor] = []
        self._previous: torch.Tensor | None = None

    @property
    def chunk(self) -> int:
        """Actions per plan ``k``."""
        raise NotImplementedError

    def trunk(self, out_features: int) -> torch.nn.Sequential:
        """The shared MLP shape: ``layers`` hidden ReLU layers of ``hidden``, linear output."""
        c = self.config
        return mlp((self.spec.obs_dim, *([c.hidden] * c.layers), out_features),
                   final_activation=False)

    def normalize(self, state: torch.Tensor) -> torch.Tensor:
        """``(s - mean) / std`` with the training statistics."""
        return (state - self.obs_mean) / self.obs_std

    def predict_chunk(self, state: torch.Tensor, previous_action: torch.Tensor) -> torch.Tensor:
        """Unclipped actions ``(B, k, act)`` for ``s (B, obs)`` and ``a_{t-1} (B, act)``."""
        raise NotImplementedError

    def reset(self) -> None:
        """Empty the action queue and forget the previous action."""
        self._queue = []
        self._previous = None

    @torch.no_grad()
    def select_action(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """The next action ``(B, act)`` for ``observation["observation.state"] (B, obs)``."""
        state = observation["observation.state"]
        if not self._queue:
            previous = self._previous
            if previous is None or previous.shape[0] != state.shape[0]:
                previous = state.new_zeros(state.shape[0], self.spec.act_dim)
            chunk = self.predict_chunk(state, previous).clamp(-1.0, 1.0)
            self._queue = list(chunk.unbind(1))
        action = self._queue.pop(0)
        self._previous = action
        return action

    def env_policy(self):
        """A numpy ``s -> a`` callable for :func:`ndp_il.envs.rollout.run_episode`.

        Call :meth:`reset` before each episode.
        """
        device = self.obs_mean.device

        def act(obs: np.ndarray) -> np.ndarray:
            state = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=device)[None]
            return self.select_action({"observation.state": state})[0].cpu().numpy()

        return act


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the unmasked steps of ``(B, k, act)`` chunks (mask ``(B, k)``)."""
    weight = mask[..., None].expand_as(prediction)
    return ((prediction - target) ** 2 * weight).sum() / weight.sum().clamp_min(1.0)
