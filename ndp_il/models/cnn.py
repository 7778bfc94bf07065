"""CNN baseline: the image encoder regresses the whole trajectory directly.

Output: ``(T + 1) * 2`` numbers, the normalised trajectory ``y`` (point 0 included, so the
network also has to reproduce ``y0``; it gets no ``y0`` input, as in the paper's baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ndp_il.models.config import MAX_STEPS, StrictConfig, option
from ndp_il.models.digit_base import DigitTrajectoryModel
from ndp_il.models.registry import register_model


@dataclass(frozen=True)
class CNNConfig(StrictConfig):
    """Options of the ``cnn`` model."""

    n_steps: int = option(300, low=1, high=MAX_STEPS)


@register_model("cnn", "digits")
class CNNTrajectoryModel(DigitTrajectoryModel):
    """Image -> trajectory regression."""

    config_class = CNNConfig

    def __init__(self, config: CNNConfig = CNNConfig()):
        super().__init__(config, (config.n_steps + 1) * 2)

    def forward(self, image: torch.Tensor, y0: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.features(image).view(len(image), self.config.n_steps + 1, 2)
