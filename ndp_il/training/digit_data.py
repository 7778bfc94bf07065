"""The digit data module: digit datasets as training tensors, and the px^2 evaluator hook.

Notation: ``y (E, T + 1, 2)`` pen trajectories in px, normalised per coordinate as
``(y - mean) / std`` with train-split statistics (the normaliser's ``"position"`` feature);
``y0 = y[:, 0]``; images are resized 40x40 -> ``image_side`` (28, the reference CNN's input;
area interpolation) and scaled to [0, 1]. The reported error is the paper's metric in px^2 (per
sample, the squared error averaged over the ``T + 1`` points and 2 coordinates, then averaged
over samples).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.data.digit_dataset import DigitArrays, load_digit_dataset
from ndp_il.models.normalizer import Normalizer

POSITION = "position"
NETWORK_IMAGE_SIDE = 28  # the input side of the reference image CNN (REFERENCE.md section 2)


def fit_position_normalizer(trajectories: np.ndarray) -> Normalizer:
    """Mean and std of every point of ``(E, T + 1, 2)`` px trajectories."""
    return Normalizer.fit(**{POSITION: trajectories})


def network_images(images: np.ndarray, side: int = NETWORK_IMAGE_SIDE) -> torch.Tensor:
    """``(E, 40, 40)`` uint8 -> ``(E, 1, side, side)`` float32 in [0, 1]."""
    resized = np.zeros((len(images), side, side), dtype=np.uint8)
    for i, image in enumerate(images):
        resized[i] = cv2.resize(image, (side, side), interpolation=cv2.INTER_AREA)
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


def to_tensors(arrays: DigitArrays, normalizer: Normalizer) -> DigitTensors:
    """Turn a loaded split into model tensors (on the CPU)."""
    trajectory = normalizer.normalize(POSITION,
                                      torch.from_numpy(arrays.trajectory.astype(np.float32)))
    return DigitTensors(network_images(arrays.image), trajectory, trajectory[:, 0].clone(),
                        torch.from_numpy(arrays.label.astype(np.int64)))


@torch.no_grad()
def predict_px(model, data: DigitTensors, normalizer: Normalizer,
               batch_size: int = 500) -> torch.Tensor:
    """Predicted trajectories in px, ``(E, T + 1, 2)``, on the CPU."""
    was_training = model.training
    model.eval()
    out = []
    for start in range(0, len(data), batch_size):
        index = torch.arange(start, min(start + batch_size, len(data)), device=data.image.device)
        observation = {"image": data.image[index], "y0": data.y0[index]}
        out.append(normalizer.denormalize(POSITION, model.select_action(observation)).cpu())
    model.train(was_training)
    return torch.cat(out) if out else torch.zeros(0)


def per_sample_px2(predicted_px: torch.Tensor, target_px: torch.Tensor) -> torch.Tensor:
    """The paper's per-sample metric: squared error averaged over points and coordinates."""
    return ((predicted_px.double() - target_px.double()) ** 2).mean(dim=(1, 2))


class DigitDataModule:
    """The train / test splits of a digit dataset, the normaliser and the px^2 evaluator.

    Args:
        dataset: a digit dataset (``synth-digits``).
        normalizer: the run's normaliser (a resumed run); None fits it on the train split.
        eval_train_samples: training digits scored by the evaluator (the first ones).
        validation_fraction: hold out the last share of the training split as validation
            (``valid_px2``); the test split is then left alone (tuning runs).
        train_limit: train on the first that many training digits (0: all of them).
    """

    kind = "digits"

    def __init__(self, dataset: str | Path, normalizer: Normalizer | None = None, *,
                 eval_train_samples: int = 2000, validation_fraction: float = 0.0,
                 train_limit: int = 0):
        splits = load_digit_dataset(dataset)
        if "train" not in splits or len(splits["train"]) == 0:
            raise NdpError(f"{dataset} has no training episodes")
        train, held_out, self.held_out_key = splits["train"], splits.get("test"), "test_px2"
        if validation_fraction > 0:
            count = int(round(len(train) * validation_fraction))
            if not 0 < count < len(train):
                raise OptionError(f"{param('validation_fraction')} {validation_fraction} of "
                               f"{len(train)} training digits leaves no validation or no "
                               f"training digit")
            held_out = train.subset(range(len(train) - count, len(train)))
            train = train.subset(range(len(train) - count))
            self.held_out_key = "valid_px2"
        if train_limit:
            if train_limit > len(train):
                raise OptionError(f"{param('train_limit')} {train_limit} exceeds the {len(train)} "
                               f"training digits of {dataset}")
            train = train.subset(range(train_limit))
        self.normalizer = normalizer or fit_position_normalizer(train.trajectory)
        self.train = to_tensors(train, self.normalizer)
        self.test = (to_tensors(held_out, self.normalizer)
                     if held_out is not None and len(held_out) else None)
        self.eval_train_samples = eval_train_samples

    def model_context(self, model_name: str | None = None, model_config=None) -> dict:
        """Digit models need nothing from the data to be built."""
        return {}

    def describe(self) -> dict:
        """What the checkpoint records about the data (nothing beyond the dataset path)."""
        return {}

    def training_data(self, model) -> DigitTensors:
        """The data hook and the target hook (CNN-DMP fits its DMP targets here)."""
        model.prepare_targets(self.train, [self.test] if self.test is not None else [])
        return self.train

    def to(self, device) -> None:
        """Move the splits to ``device``."""
        self.train = self.train.to(device)
        self.test = self.test.to(device) if self.test is not None else None

    def evaluate(self, model) -> dict[str, float]:
        """The evaluator hook: test (or validation) px^2 and px^2 on the first training digits."""
        record = {}
        if self.test is not None:
            test_px = self.normalizer.denormalize(POSITION, self.test.trajectory).cpu()
            record[self.held_out_key] = float(per_sample_px2(
                predict_px(model, self.test, self.normalizer), test_px).mean())
        count = min(self.eval_train_samples, len(self.train))
        if count:
            index = torch.arange(count, device=self.train.image.device)
            subset = DigitTensors(self.train.image[index], self.train.trajectory[index],
                                  self.train.y0[index], self.train.label[index])
            train_px = self.normalizer.denormalize(POSITION, subset.trajectory).cpu()
            record["train_px2"] = float(per_sample_px2(
                predict_px(model, subset, self.normalizer), train_px).mean())
        return record
