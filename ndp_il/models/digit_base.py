"""What the three digit-writing models share: the image encoder, the batch and the loss API.

Notation: images ``(B, 1, 28, 28)`` in [0, 1]; trajectories ``y (B, T + 1, 2)`` with
``T = 300`` in *normalised* coordinates ``(px - mean) / std`` per coordinate (train-split
statistics, stored in the checkpoint); ``y0 = y[:, 0]`` is known at train and test time.

A batch is a dict with ``image``, ``trajectory`` and ``y0`` (and ``dmp_target`` for CNN-DMP).
Every model has ``forward(image, y0) -> y`` and the :class:`~ndp_il.models.policy.Policy`
contract: ``loss(batch) -> (loss, logs)``, ``reset()`` (nothing to forget: one image, one
trajectory) and ``select_action({"image", "y0"}) -> y``, the whole trajectory (k = T).
"""

from __future__ import annotations

import torch
from torch import nn

from ndp_il.models.backbones import ImageEncoder
from ndp_il.models.policy import Policy


class DigitTrajectoryModel(Policy):
    """Image encoder plus a linear head of ``head_size`` outputs; subclasses decode the head."""

    def __init__(self, config, head_size: int):
        super().__init__()
        self.config = config
        self.encoder = ImageEncoder()
        self.head = nn.Linear(ImageEncoder.out_features, head_size)

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """Head outputs ``(B, head_size)`` for images ``(B, 1, 28, 28)``."""
        return self.head(self.encoder(image))

    def forward(self, image: torch.Tensor, y0: torch.Tensor) -> torch.Tensor:
        """Predicted trajectory ``(B, T + 1, 2)`` in normalised coordinates."""
        raise NotImplementedError

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean squared error on the normalised trajectory (all points, both coordinates)."""
        prediction = self(batch["image"], batch["y0"])
        loss = torch.mean((prediction - batch["trajectory"]) ** 2)
        return loss, {"trajectory_mse": float(loss.detach())}

    @torch.no_grad()
    def select_action(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """The whole predicted trajectory ``(B, T + 1, 2)`` (normalised) of one DMP."""
        return self(observation["image"], observation["y0"])
