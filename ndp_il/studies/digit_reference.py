"""Image-free reference predictors for the digit test split: what a model must beat.

Each predictor writes every test trajectory ``y (T + 1, 2)`` without looking at the image,
scored with the paper's metric (px^2 of the 40x40 frame: squared error averaged over the
points and both coordinates, then over samples):

- ``mean trajectory``: the mean training trajectory, the same for every digit;
- ``class mean``: the mean training trajectory of the digit's true class (an oracle
  classifier with no sense of the digit's pose);
- ``class mean from y0``: that mean shifted to start at the known first point ``y0``, which
  every model is given too.

A model that does not beat the last one has not learned more than the class and the start.

Notation: ``y`` a pen trajectory ``(T + 1, 2)`` in px of the 40x40 frame, ``y0`` its first
point; the means are taken over the training split, the errors over the test split (both
splits of ``--dataset`` are needed).

    python tools/digit_reference_predictors.py --dataset datasets/digits
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from ndp_il.core.errors import NdpError
from ndp_il.data.digit_dataset import load_digit_dataset
from ndp_il.training.digit_data import per_sample_px2


def px2(predicted: np.ndarray, target: np.ndarray) -> float:
    """The models' own metric (:func:`ndp_il.training.digit_data.per_sample_px2`), averaged."""
    return float(per_sample_px2(torch.from_numpy(np.ascontiguousarray(predicted)),
                                torch.from_numpy(target)).mean())


def reference_errors(train_trajectory: np.ndarray, train_label: np.ndarray,
                     test_trajectory: np.ndarray, test_label: np.ndarray) -> dict[str, float]:
    """Test px^2 of the three image-free predictors (see the module doc)."""
    mean = train_trajectory.mean(axis=0)
    missing = sorted(set(test_label.tolist()) - set(train_label.tolist()))
    if missing:
        raise NdpError(f"test classes {missing} have no training digits")
    class_mean = {c: train_trajectory[train_label == c].mean(axis=0)
                  for c in np.unique(train_label)}
    by_class = np.stack([class_mean[c] for c in test_label])
    from_y0 = by_class - by_class[:, :1] + test_trajectory[:, :1]
    return {"mean trajectory": px2(np.broadcast_to(mean, test_trajectory.shape),
                                   test_trajectory),
            "class mean": px2(by_class, test_trajectory),
            "class mean from y0": px2(from_y0, test_trajectory)}


def main(argv: list[str] | None = None) -> int:
    """The command line (``tools/digit_reference_predictors.py``): a table, or JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/digits")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    try:
        splits = load_digit_dataset(args.dataset)
        if "test" not in splits or "train" not in splits:
            raise NdpError(f"{args.dataset} has splits {sorted(splits)}; the reference "
                           "predictors need a train and a test split")
        train, test = splits["train"], splits["test"]
        errors = reference_errors(train.trajectory, train.label, test.trajectory, test.label)
    except NdpError as err:
        raise SystemExit(f"error: {err}") from None
    if args.json:
        print(json.dumps(errors, indent=2))
        return 0
    print(f"| image-free predictor ({len(test.label)} test digits) | test px^2 |\n|---|---:|")
    for name, value in errors.items():
        print(f"| {name} | {value:.2f} |")
    return 0
