"""Options of a training run, checked, and how a resumed run's options are settled.

Torch-free (the CLI declares its options from these defaults without importing torch).
"""

from __future__ import annotations

from dataclasses import dataclass

from ndp_il.core.config import StrictConfig, option
from ndp_il.core.errors import NdpError
from ndp_il.core.seeding import MAX_SEED

__all__ = ["PREVIOUS_ACTIONS", "RESUMABLE_CHANGES", "TrainConfig", "resume_config"]

PREVIOUS_ACTIONS = ("executed", "labels")


@dataclass(frozen=True)
class TrainConfig(StrictConfig):
    """Options of a training run (defaults: the paper's digit setting).

    ``lr_schedule``: ``constant`` (the paper's) or ``cosine``, the step size of epoch ``e``
    (0-based) of ``E`` being ``lr * (1 + cos(pi e / E)) / 2``, a function of the epoch alone so
    that a resumed run continues it. ``validation_fraction`` (digits only): hold out the
    last share of the *training* split as a validation set, evaluated as ``valid_px2``; the
    test split is then not used at all (what a tuning run must not see). ``mixed_precision``:
    accelerate's autocast (``bf16`` on CUDA or CPU, ``fp16`` on CUDA), see
    :mod:`ndp_il.training.distributed`. ``train_limit``
    (digits only, 0 = all): train on the first that many digits of the training split (after
    any validation hold-out), for data-efficiency studies on the same test split.
    ``previous_actions`` (robots, per-step samples): where a dataset records the executed
    actions beside the labels (DART's noisy ones, DAgger's learner steps), ``executed`` gives
    the policy ``a_{t-1}, a_{t-2}`` as the robot did them and ``labels`` as the expert would
    have (the labels of the frames before). The choice is an option because neither is right
    a priori: ``executed`` is what the policy sees at rollout, ``labels`` keeps the training
    chunks smooth, and a DMP started with a noisy velocity cannot follow smooth labels at once
    (measured in docs/imitation.md). Data without executed actions is the same either way.
    ``camera`` (robots): the camera an image policy reads, by name or feature key (None: the
    dataset's only one; a dataset of two or more must name one).
    """

    epochs: int = option(71, low=1, high=1_000_000)
    batch_size: int = option(100, low=1, high=1_000_000)
    lr: float = option(1e-3, low=0.0, low_open=True, high=10.0)
    lr_schedule: str = option("constant", choices=("constant", "cosine"))
    validation_fraction: float = option(0.0, low=0.0, high=0.5)
    train_limit: int = option(0, low=0)
    eval_every: int = option(5, low=1)
    eval_train_samples: int = option(2000, low=0)
    seed: int = option(0, low=0, high=MAX_SEED)
    device: str = "cpu"
    mixed_precision: str = option("no", choices=("no", "bf16", "fp16"))
    previous_actions: str = option("executed", choices=PREVIOUS_ACTIONS)
    camera: str | None = None


# Options a resumed run may change: more epochs, another device or precision (how the same
# run is computed). Every other option must match the run being resumed, or the checkpoint
# would mix two runs.
RESUMABLE_CHANGES = ("epochs", "device", "mixed_precision")


def resume_config(saved: dict, given: dict) -> TrainConfig:
    """The config of a resumed run: the saved one with the ``given`` (explicit) options.

    Raises:
        NdpError: naming the first given option that contradicts the saved run.
    """
    base = dict(saved.get("train_config") or {})
    for name, value in given.items():
        if value is None:
            continue
        if name not in RESUMABLE_CHANGES and name in base and base[name] != value:
            raise NdpError(f"--{name.replace('_', '-')} {value} contradicts the run being "
                           f"resumed ({base[name]})")
        base[name] = value
    return TrainConfig.from_dict(base)
