"""Behaviour cloning: the one training loop of every model, digit or robot.

The loop knows no kind of data. Its hooks come from the data module of the dataset's kind
(:class:`ndp_il.training.digit_data.DigitDataModule`,
:class:`ndp_il.training.robot_data.RobotDataModule`):

- data: ``training_data(model)`` gives the samples (``len``, ``batch(index)``);
- targets: the same call runs ``model.prepare_targets`` (CNN-DMP's fitted DMPs);
- evaluator: ``evaluate(model)`` gives the epoch's held-out figures (digits: px^2; robots: the
  validation loss; rollout success is ``ndp-il eval``).

Epochs, seeds, progress bar, ``metrics.jsonl`` and curves are the loop's. The data order of
epoch ``e`` depends only on ``(seed, e)``, so a resumed run continues exactly as an
uninterrupted one; checkpoints (:mod:`ndp_il.training.checkpoint`) change only by whole epochs.

A checkpoint is written after every evaluated epoch, after the last epoch, and otherwise
once ``CHECKPOINT_INTERVAL_S`` seconds have passed since the last one. Writing one after
every epoch cost more than the epoch itself when an epoch is a single batch (100 digits at
the full run's gradient steps: 7,100 epochs); an interruption now loses at most that
interval of training, and a resume still continues exactly.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ndp_il.core.atomic import FOLDER, check_output
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.core.inputs import dataset_record, peek_dataset
from ndp_il.core.processes import is_main_process
from ndp_il.core.progress import progress_bar
from ndp_il.core.provenance import provenance
from ndp_il.core.seeding import seed_everything
from ndp_il.data.robot_dataset import dataset_kind
from ndp_il.models import build_model, model_class
from ndp_il.models.normalizer import Normalizer
from ndp_il.training.checkpoint import (
    STATE_FILE,
    load_model,
    read_checkpoint_config,
    read_metrics,
    read_train_state,
    save_checkpoint,
)
from ndp_il.training.config import TrainConfig, resume_config
from ndp_il.training.distributed import check_processes, launch_processes

__all__ = ["TrainConfig", "check_train", "data_module", "plot_curves", "resolve_device", "train"]

CHECKPOINT_INTERVAL_S = 30.0

HELD_OUT_KEYS = (("test_px2", "test px^2"), ("valid_px2", "validation px^2"),
                 ("train_px2", "train px^2"),
                 ("val_loss", "validation loss"))


def resolve_device(name: str) -> torch.device:
    """``cpu`` or ``cuda[:i]``; a clear error when CUDA is asked for but absent."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise OptionError(f"{param('device', name)} requested but CUDA is not available here")
    if not (name == "cpu" or name.startswith("cuda")):
        raise NdpError(f"unknown device {name!r}; use cpu or cuda")
    return torch.device(name)


def epoch_lr(config: TrainConfig, epoch: int) -> float:
    """The step size of ``epoch`` (0-based) under ``config.lr_schedule``."""
    if config.lr_schedule == "cosine":
        return config.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / config.epochs))
    return config.lr


def data_module(dataset: Path, normalizer: Normalizer | None, config: TrainConfig,
                episodes: int | None = None):
    """The data module of the dataset's kind (digits or robot); robots: the first ``episodes``."""
    kind = dataset_kind(dataset)
    if kind == "digits":
        from ndp_il.training.digit_data import DigitDataModule

        if config.previous_actions != "executed":
            raise OptionError(f"{param('previous_actions')} is for robot datasets (a digit has no "
                              f"actions "
                           "before its frame)")
        if config.camera is not None:
            raise OptionError(f"{param('camera')} is for robot datasets (a digit dataset has one "
                              f"image)")
        return DigitDataModule(dataset, normalizer, eval_train_samples=config.eval_train_samples,
                               validation_fraction=config.validation_fraction,
                               train_limit=config.train_limit)
    if config.validation_fraction or config.train_limit:
        raise OptionError(f"{param('validation_fraction')} and {param('train_limit')} are for "
                          f"digit datasets (a "
                       "robot run holds out a share of its episodes for the validation loss "
                       "already; collect fewer demonstrations for a smaller set)")
    from ndp_il.training.robot_data import RobotDataModule

    return RobotDataModule(dataset, normalizer, max_episodes=episodes,
                           previous_actions=config.previous_actions, camera=config.camera)


def _run_episodes(saved: dict, dataset: Path) -> int | None:
    """The episodes a resumed robot run trains on: those it began with (its split kept).

    A dataset that has grown since (a resumed collection) would otherwise move the run's
    validation episodes into training; the run keeps its first episodes and says so.
    """
    if saved.get("kind") != "robot" or "train_episodes" not in saved:
        return None
    began = int(saved["train_episodes"]) + int(saved.get("val_episodes", 0))
    now = int(peek_dataset(dataset).get("total_episodes", began))
    if now < began:
        raise NdpError(f"cannot resume: {dataset} holds {now} episodes, fewer than the {began} "
                       f"the run began with")
    if now > began and is_main_process():
        print(f"note: {dataset} has grown from {began} to {now} episodes since the run began; "
              f"the resumed run keeps its first {began} (the same train / validation split)",
              file=sys.stderr)
    return began


def plot_curves(metrics: list[dict], path: Path, title: str) -> None:
    """Loss and held-out curves of a run as a PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.8))
    ax_loss, ax_held = fig.subplots(1, 2)
    epochs = [m["epoch"] for m in metrics]
    ax_loss.plot(epochs, [m["train_loss"] for m in metrics], label="train loss")
    ax_loss.set(xlabel="epoch", ylabel="loss (model's own)", yscale="log", title=title)
    for key, label in HELD_OUT_KEYS:
        points = [(m["epoch"], m[key]) for m in metrics if key in m]
        if points:
            ax_held.plot(*zip(*points, strict=True), "o-", label=label)
    ax_held.set(xlabel="epoch", yscale="log", title="held-out evaluation")
    ax_loss.legend()
    if ax_held.lines:
        ax_held.legend()
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=100)


def _resume(out: Path, model_name: str, model_config: dict | None, config: TrainConfig,
            dataset: Path) -> tuple[dict, dict, list[dict]]:
    """The saved run's model config, train state and metrics; contradictions refused."""
    saved = read_checkpoint_config(out)
    if saved["model"] != model_name:
        raise NdpError(f"{out} holds a {saved['model']!r} checkpoint, not {model_name!r}")
    for key, value in (model_config or {}).items():
        old = saved["model_config"].get(key)
        if key not in saved["model_config"] or old != value:
            raise OptionError(f"{param('model_config')} {key}={json.dumps(value)} contradicts the "
                              f"run "
                           f"being resumed ({key}={json.dumps(old)})")
    resume_config(saved, config.to_dict())  # refuses options that contradict the run
    saved_dataset = Path(saved.get("dataset", ""))
    if saved_dataset.resolve() != dataset.resolve():
        raise OptionError(f"{param('dataset')} {dataset} contradicts the run being resumed "
                       f"({saved_dataset})")
    state = read_train_state(out, int(saved.get("epoch", -1)))
    if config.epochs < int(state["epoch"]):
        raise OptionError(f"{param('epochs')} {config.epochs} is fewer than the "
                          f"{int(state['epoch'])} "
                       f"epochs {out} already holds")
    return saved, state, read_metrics(out)[:int(state["epoch"])]


@dataclass
class _Prepared:
    """What :func:`_prepare` checked and built: the run's data, model and where it starts."""

    dataset: Path
    out: Path
    data: Any
    model: Any
    train_data: Any
    optimizer: torch.optim.Optimizer
    start_epoch: int
    metrics: list[dict]
    trained_by: list[dict]


def _prepare(model_name: str, dataset: str | Path, out: str | Path, config: TrainConfig,
             model_config: dict | None, resume: bool, overwrite: bool) -> _Prepared:
    """Every check :func:`train` makes before its first step, and what they build.

    Nothing is written and no process group is made, so a launcher can run it before it
    starts the ranks (:func:`check_train`).
    """
    check_processes(str(resolve_device(config.device)), config.mixed_precision)
    dataset, out = Path(dataset), Path(out)
    model_class(model_name)
    if resume and overwrite:
        raise OptionError(f"{param('resume', True)} and {param('overwrite', True)} contradict "
                          f"each other: {param('resume')} continues the run in {param('out')}, "
                          f"{param('overwrite')} starts it over")
    check_output(out, overwrite=overwrite, kind=FOLDER, inputs=[dataset], resume=resume)
    kind = dataset_kind(dataset)
    model_class(model_name, kind)  # a model that cannot use this dataset: one line
    start_epoch, metrics, saved_state, normalizer, episodes = 0, [], None, None, None
    trained_by: list[dict] = []
    if resume:
        saved, saved_state, metrics = _resume(out, model_name, model_config, config, dataset)
        trained_by = list(saved.get("trained_by") or [])
        if saved["kind"] != kind:
            raise NdpError(f"{out} is a {saved['kind']} checkpoint but {dataset} is a {kind} "
                           f"dataset")
        model_config, start_epoch = saved["model_config"], int(saved_state["epoch"])
        normalizer = Normalizer.load(out)
        episodes = _run_episodes(saved, dataset)

    data = data_module(dataset, normalizer, config, episodes)
    seed_everything(config.seed)
    model = build_model(model_name, model_config, kind,
                        **data.model_context(model_name, model_config))
    train_data = data.training_data(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    if saved_state is not None:
        loaded, _, _ = load_model(out)
        model.load_state_dict(loaded.state_dict())
        try:
            optimizer.load_state_dict(saved_state["optimizer"])
        except (KeyError, ValueError) as err:
            raise NdpError(f"{out / STATE_FILE} does not fit the model ({err})") from None
    return _Prepared(dataset, out, data, model, train_data, optimizer, start_epoch, metrics,
                     trained_by)


def check_train(model_name: str, dataset: str | Path, out: str | Path, config: TrainConfig,
                model_config: dict | None = None, *, resume: bool = False,
                overwrite: bool = False) -> None:
    """Make every check :func:`train` makes before its first step, and train nothing.

    ``ndp-il train --processes N`` runs it in the launching process, so that an input error
    is one line before any rank starts (the arguments are :func:`train`'s).

    Raises:
        NdpError: The first problem :func:`train` would refuse.
    """
    _prepare(model_name, dataset, out, config, model_config, resume, overwrite)


def train(model_name: str, dataset: str | Path, out: str | Path, config: TrainConfig,
          model_config: dict | None = None, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True) -> list[dict]:
    """Train ``model_name`` on a digit or robot dataset; return the metrics of every epoch.

    Args:
        model_name: a registered model (digits: ``ndp``, ``cnn``, ``cnn-dmp``; robots:
            ``mlp``, ``ndp``, ``cnn-dmp``); the dataset's kind picks the class.
        dataset: a digit dataset (``synth-digits``) or a robot dataset (``collect``).
        out: checkpoint folder.
        config: training options.
        model_config: model options (unknown keys refused).
        resume: continue the run in ``out`` from its last epoch.
        overwrite: start over in an existing ``out``.
        progress: show a progress bar.
    """
    device = resolve_device(config.device)
    procs = launch_processes(str(device), config.mixed_precision)
    device = procs.device
    run = _prepare(model_name, dataset, out, config, model_config, resume, overwrite)
    dataset, out, data, model = run.dataset, run.out, run.data, run.model
    train_data, optimizer = run.train_data, run.optimizer
    start_epoch, metrics = run.start_epoch, run.metrics
    model.to(device)
    procs.broadcast_weights(model)
    for group in optimizer.state.values():
        for key, value in group.items():
            if isinstance(value, torch.Tensor) and value.dim() > 0:
                group[key] = value.to(device)
    data.to(device)
    payload = {"train_config": config.to_dict(), **dataset_record(dataset, out),
               "parameters": model.parameter_count(), "processes": procs.world,
               "train_samples": len(train_data),
               **data.describe(),
               # the commit, command and machine of the start and of each resume
               "trained_by": [*run.trained_by, {**provenance(), "from_epoch": start_epoch}]}

    use = getattr(data, "feature_use", None)
    if use is not None and progress and procs.is_main and start_epoch == 0:
        print(f"note: {use.summary(model_name)}", flush=True)
    n_batches = (len(train_data) + config.batch_size - 1) // config.batch_size
    bar = progress_bar(total=(config.epochs - start_epoch) * n_batches,
                       desc=f"train {model_name}", unit="batch",
                       disable=not progress or not procs.is_main)
    model.train()
    last_saved_epoch, last_saved_at = start_epoch, time.perf_counter()
    try:
        for epoch in range(start_epoch, config.epochs):
            began = time.perf_counter()
            for group in optimizer.param_groups:
                group["lr"] = epoch_lr(config, epoch)
            epoch_generator = torch.Generator().manual_seed(config.seed * 100003 + epoch)
            order = torch.randperm(len(train_data), generator=epoch_generator)
            losses = []
            for b in range(n_batches):
                index = order[b * config.batch_size:(b + 1) * config.batch_size]
                local, weight = procs.share(index)  # all of it on one process
                with procs.autocast():
                    loss, _ = model.loss(train_data.batch(local.to(device)))
                optimizer.zero_grad(set_to_none=True)
                if procs.world == 1:
                    value = float(loss.detach())
                    if not math.isfinite(value):
                        raise NdpError(f"training diverged: loss {value} at epoch {epoch + 1}")
                    procs.backward(loss)
                else:  # this rank's share; the gradients (and loss) averaged over the ranks
                    procs.backward(loss * weight)
                    value = procs.average_gradients(model, float(loss.detach()) * weight)
                    if not math.isfinite(value):
                        raise NdpError(f"training diverged: loss {value} at epoch {epoch + 1}")
                optimizer.step()
                losses.append(value)
                bar.update(1)
            record = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)),
                      "epoch_time_s": time.perf_counter() - began}
            evaluated = (epoch + 1) % config.eval_every == 0 or epoch + 1 == config.epochs
            if evaluated:
                record.update(data.evaluate(model))
                bar.set_postfix({k: f"{record[k]:.4g}" for k, _ in HELD_OUT_KEYS if k in record})
            metrics.append(record)
            due = evaluated or time.perf_counter() - last_saved_at >= CHECKPOINT_INTERVAL_S
            if due and procs.is_main:  # rank 0 alone writes (the ranks' weights are equal)
                save_checkpoint(out, model, optimizer, {**payload, "epoch": epoch + 1}, metrics,
                                data.normalizer, [dataset],
                                curves=lambda path: plot_curves(
                                    metrics, path, f"{model_name}, seed {config.seed}"),
                                kept_epoch=last_saved_epoch)
                last_saved_epoch, last_saved_at = epoch + 1, time.perf_counter()
    finally:
        bar.close()
    return metrics
