"""Shared encoders, so that models differ only in their heads (a fair comparison).

``ImageEncoder`` is the reference NDP image network (REFERENCE.md section 2): conv 1->20 5x5,
ReLU, maxpool 2; conv 20->50 5x5, ReLU, maxpool 2 (800 features on a 28x28 input); FC 800->200;
then a ReLU MLP 200-100-200-128-64. ``CameraEncoder`` is the robot policies' camera network
(RGB ``CAMERA_SIDE`` x ``CAMERA_SIDE`` frames, three strided convolutions, 128 features): small
enough to train on a CPU. ``mlp`` builds plain ReLU/tanh MLPs for state inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

IMAGE_SIDE = 28  # network input: the 40x40 digit image resized to 28x28
HIDDEN = (100, 200, 128, 64)
CAMERA_SIDE = 64  # robot camera frames are resized to this square for the network


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU,
        final_activation: bool = True) -> nn.Sequential:
    """Linear layers through ``sizes`` with ``activation`` between (and after, if asked)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if final_activation or i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class ImageEncoder(nn.Module):
    """``(B, 1, 28, 28)`` images in [0, 1] -> ``(B, 64)`` features."""

    out_features = HIDDEN[-1]

    def __init__(self):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(1, 20, 5), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(20, 50, 5), nn.ReLU(), nn.MaxPool2d(2),
            nn.Flatten(),
        )
        self.fc = nn.Linear(800, 200)
        self.mlp = mlp((200, *HIDDEN))

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.mlp(torch.relu(self.fc(self.conv(images))))


class CameraEncoder(nn.Module):
    """``(B, 3, 64, 64)`` RGB frames in [0, 1] -> ``(B, 128)`` features."""

    out_features = 128

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2), nn.ReLU(),   # 64 -> 30
            nn.Conv2d(16, 32, 5, stride=2), nn.ReLU(),  # 30 -> 13
            nn.Conv2d(32, 32, 3, stride=2), nn.ReLU(),  # 13 -> 6
            nn.Flatten(), nn.Linear(32 * 6 * 6, self.out_features), nn.ReLU(),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.net(images)
