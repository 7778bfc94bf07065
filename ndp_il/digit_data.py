"""Digit datasets as training tensors: image resizing, position normalisation, batches.

Notation: ``y (E, T + 1, 2)`` pen trajectories in px, normalised per coordinate as
``(y - mean) / std`` with train-split statistics (:class:`PositionNormalizer`); ``y0 = y[:, 0]``;
images are resized 40x40 -> 28x28 (area interpolation) and scaled to [0, 1].
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ndp_il.data.digit_dataset import DigitArrays
from ndp_il.errors import NdpError
from ndp_il.models.backbones import IMAGE_SIDE

NORMALIZATION_FILE = "normalization.json"


@dataclass(frozen=True)
class PositionNormalizer:
    """Per-coordinate affine map between px and the normalised coordinates models work in."""

    mean: tuple[float, float]
    std: tuple[float, float]

    @classmethod
    def fit(cls, trajectories: np.ndarray) -> PositionNormalizer:
        """Mean and std of every point of ``(E, T + 1, 2)`` px trajectories."""
        flat = trajectories.reshape(-1, 2).astype(np.float64)
        std = flat.std(0)
        return cls(tuple(flat.mean(0).tolist()), tuple(np.maximum(std, 1e-6).tolist()))

    def normalize(self, y: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return (y - y.new_tensor(self.mean)) / y.new_tensor(self.std)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return y * y.new_tensor(self.std) + y.new_tensor(self.mean)

    def save(self, folder: Path) -> None:
        """Write ``normalization.json`` into ``folder``."""
        (folder / NORMALIZATION_FILE).write_text(json.dumps(
            {"position_mean_px": list(self.mean), "position_std_px": list(self.std)}, indent=2))

    @classmethod
    def load(cls, folder: Path) -> PositionNormalizer:
        """Read ``normalization.json`` from ``folder``."""
        try:
            data = json.loads((folder / NORMALIZATION_FILE).read_text())
            return cls(tuple(data["position_mean_px"]), tuple(data["position_std_px"]))
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
            raise NdpError(f"{folder}: unreadable {NORMALIZATION_FILE} ({err})") from None


def network_images(images: np.ndarray) -> torch.Tensor:
    """``(E, 40, 40)`` uint8 -> ``(E, 1, 28, 28)`` float32 in [0, 1]."""
    resized = np.zeros((len(images), IMAGE_SIDE, IMAGE_SIDE), dtype=np.uint8)
    for i, image in enumerate(images):
        resized[i] = cv2.resize(image, (IMAGE_SIDE, IMAGE_SIDE), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(resized.astype(np.float32) / 255.0)[:, None]


@dataclass
class DigitTensors:
    """A split ready for a model: ``image``, normalised ``trajectory`` and ``y0``, ``label``."""

    image: torch.Tensor
    trajectory: torch.Tensor
    y0: torch.Tensor
    label: torch.Tensor
    dmp_target: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.label)

    def batch(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """The rows ``index`` as a model batch."""
        batch = {"image": self.image[index], "trajectory": self.trajectory[index],
                 "y0": self.y0[index]}
        if self.dmp_target is not None:
            batch["dmp_target"] = self.dmp_target[index]
        return batch

    def to(self, device: torch.device | str) -> DigitTensors:
        """All tensors on ``device``."""
        moved = {k: (v.to(device) if v is not None else None) for k, v in vars(self).items()}
        return DigitTensors(**moved)


def to_tensors(arrays: DigitArrays, normalizer: PositionNormalizer) -> DigitTensors:
    """Turn a loaded split into model tensors (on the CPU)."""
    trajectory = normalizer.normalize(torch.from_numpy(arrays.trajectory.astype(np.float32)))
    return DigitTensors(network_images(arrays.image), trajectory, trajectory[:, 0].clone(),
                        torch.from_numpy(arrays.label.astype(np.int64)))
