"""Behaviour cloning of the digit-writing models: the training loop and checkpoints.

Notation: trajectories ``y (B, T + 1, 2)`` in normalised coordinates (see
:mod:`ndp_il.digit_data`); the reported error is the paper's metric in px^2 (per sample, the
squared error averaged over the ``T + 1`` points and 2 coordinates, then averaged over samples).

A checkpoint is a folder:

- ``config.json``: model name and config, training config, dataset path, the epoch reached;
- ``model.safetensors``: weights (and the CNN-DMP parameter bounds);
- ``normalization.json``: the position normalisation of the training split;
- ``train_state.pt``: optimiser state and epoch, for ``--resume``;
- ``metrics.jsonl``: one JSON line per epoch (train loss; test/train px^2 when evaluated);
- ``loss_curve.png``: the curves.

Each epoch's checkpoint is written whole into a temporary folder and swapped in
(:func:`ndp_il.atomic.atomic_output`): a kill or a full disk leaves the previous epoch's
checkpoint intact, and a failed first epoch leaves no folder. The data order of epoch ``e``
depends only on ``(seed, e)``, so a resumed run continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm.auto import tqdm

from ndp_il.atomic import (
    FOLDER,
    OutputWriteError,
    atomic_output,
    check_output,
    describe_write_failure,
)
from ndp_il.data.digit_dataset import load_digit_dataset
from ndp_il.digit_data import DigitTensors, PositionNormalizer, to_tensors
from ndp_il.errors import NdpError
from ndp_il.models import build_model, model_class
from ndp_il.seeding import seed_everything
from ndp_il.train_config import TrainConfig, resume_config

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
STATE_FILE = "train_state.pt"
METRICS_FILE = "metrics.jsonl"
CURVE_FILE = "loss_curve.png"


def resolve_device(name: str) -> torch.device:
    """``cpu`` or ``cuda[:i]``; a clear error when CUDA is asked for but absent."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise NdpError(f"--device {name} requested but CUDA is not available here")
    if not (name == "cpu" or name.startswith("cuda")):
        raise NdpError(f"unknown device {name!r}; use cpu or cuda")
    return torch.device(name)


@torch.no_grad()
def predict_px(model, data: DigitTensors, normalizer: PositionNormalizer,
               batch_size: int = 500) -> torch.Tensor:
    """Predicted trajectories in px, ``(E, T + 1, 2)``, on the CPU."""
    model.eval()
    out = []
    for start in range(0, len(data), batch_size):
        index = torch.arange(start, min(start + batch_size, len(data)), device=data.image.device)
        out.append(normalizer.denormalize(model(data.image[index], data.y0[index])).cpu())
    model.train()
    return torch.cat(out) if out else torch.zeros(0)


def per_sample_px2(predicted_px: torch.Tensor, target_px: torch.Tensor) -> torch.Tensor:
    """The paper's per-sample metric: squared error averaged over points and coordinates."""
    return ((predicted_px.double() - target_px.double()) ** 2).mean(dim=(1, 2))


def prepare_targets(model, train: DigitTensors, others: list[DigitTensors]) -> None:
    """CNN-DMP only: fit DMP parameters to every demonstration and set the scaling bounds."""
    if not getattr(model, "needs_dmp_targets", False):
        return
    train_raw = model.fit_targets(train.trajectory)
    model.set_bounds(train_raw)
    train.dmp_target = model.scale(train_raw)
    for split in others:
        split.dmp_target = model.scale(model.fit_targets(split.trajectory))


def plot_curves(metrics: list[dict], path: Path, title: str) -> None:
    """Loss and px^2 curves of a run as a PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.8))
    ax_loss, ax_err = fig.subplots(1, 2)
    epochs = [m["epoch"] for m in metrics]
    ax_loss.plot(epochs, [m["train_loss"] for m in metrics], label="train loss")
    ax_loss.set(xlabel="epoch", ylabel="loss (model's own)", yscale="log", title=title)
    for key, label in (("test_px2", "test"), ("train_px2", "train")):
        points = [(m["epoch"], m[key]) for m in metrics if key in m]
        if points:
            ax_err.plot(*zip(*points, strict=True), "o-", label=label)
    ax_err.set(xlabel="epoch", ylabel="trajectory error (px^2)", yscale="log",
               title="paper's metric")
    ax_loss.legend()
    if ax_err.lines:
        ax_err.legend()
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=100)


def save_checkpoint(out: Path, model_name: str, model, optimizer, config: TrainConfig,
                    dataset: Path, epoch: int, metrics: list[dict],
                    normalizer: PositionNormalizer) -> None:
    """Write the whole checkpoint of ``epoch`` into a temporary folder, then swap it in.

    The folder changes only by whole, consistent epochs: a failure (a full disk, a kill)
    leaves the previous epoch's checkpoint, or nothing on a first epoch.
    """
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    payload = {"model": model_name, "model_config": model.config.to_dict(),
               "train_config": config.to_dict(), "dataset": str(dataset), "epoch": epoch,
               "kind": "digits"}
    try:
        with atomic_output(out, overwrite=True, kind=FOLDER, inputs=[dataset]) as tmp:
            tmp.mkdir()
            save_file(state, str(tmp / WEIGHTS_FILE))
            torch.save({"optimizer": optimizer.state_dict(), "epoch": epoch}, tmp / STATE_FILE)
            (tmp / METRICS_FILE).write_text("".join(json.dumps(m) + "\n" for m in metrics))
            normalizer.save(tmp)
            plot_curves(metrics, tmp / CURVE_FILE, f"{model_name}, seed {config.seed}")
            (tmp / CONFIG_FILE).write_text(json.dumps(payload, indent=2))
    except Exception as err:  # noqa: BLE001 - OSError, torch's and safetensors' write errors
        if isinstance(err, NdpError) and not isinstance(err, OutputWriteError):
            raise
        reason = err.reason if isinstance(err, OutputWriteError) else \
            describe_write_failure(err, out)
        kept = f"epoch {epoch - 1} is kept" if epoch > 1 else "nothing was written"
        raise NdpError(f"cannot write the checkpoint of epoch {epoch} to {out} ({reason}); "
                       f"{kept}") from None


def read_checkpoint_config(folder: str | Path) -> dict:
    """``config.json`` of a checkpoint, validated; :class:`NdpError` when it is not one."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NdpError(f"checkpoint {folder} does not exist or is not a folder")
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (folder / name).is_file():
            raise NdpError(f"{folder} is not an ndp-il checkpoint (no {name})")
    try:
        config = json.loads((folder / CONFIG_FILE).read_text())
    except json.JSONDecodeError as err:
        raise NdpError(f"{folder / CONFIG_FILE} is not valid JSON: {err}") from None
    if not isinstance(config, dict) or "model" not in config or "model_config" not in config:
        raise NdpError(f"{folder / CONFIG_FILE} lacks 'model'/'model_config'")
    model_class(config["model"])  # unknown names fail here
    return config


def _read_train_state(folder: Path, epoch: int) -> dict:
    """``train_state.pt`` of a checkpoint, checked against the epoch of its ``config.json``."""
    path = folder / STATE_FILE
    if not path.is_file():
        raise NdpError(f"cannot resume: {folder} has no {STATE_FILE}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - truncated files raise several types
        first = str(err).strip().splitlines()[0][:120] if str(err).strip() else type(err).__name__
        raise NdpError(f"cannot resume: {path} is unreadable (truncated or corrupt: "
                       f"{first})") from None
    if not isinstance(state, dict) or "optimizer" not in state or "epoch" not in state:
        raise NdpError(f"cannot resume: {path} lacks the optimiser state or the epoch")
    if int(state["epoch"]) != epoch:
        raise NdpError(f"cannot resume: {path} is at epoch {int(state['epoch'])} but "
                       f"{folder / CONFIG_FILE} at epoch {epoch}")
    return state


def _read_metrics(folder: Path) -> list[dict]:
    try:
        return [json.loads(line) for line in (folder / METRICS_FILE).read_text().splitlines()
                if line.strip()]
    except (OSError, ValueError) as err:
        raise NdpError(f"cannot resume: {folder / METRICS_FILE} is unreadable ({err})") from None


def load_model(folder: str | Path, device: str | torch.device = "cpu"):
    """Rebuild a trained model from a checkpoint: ``(model, normalizer, config)``."""
    folder = Path(folder)
    config = read_checkpoint_config(folder)
    model = build_model(config["model"], config["model_config"])
    try:
        state = load_file(str(folder / WEIGHTS_FILE))
    except Exception as err:  # noqa: BLE001 - safetensors raises several types
        raise NdpError(f"{folder / WEIGHTS_FILE} is unreadable: {err}") from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    mismatched = [k for k in set(state) & set(expected) if state[k].shape != expected[k].shape]
    if missing or unexpected or mismatched:
        raise NdpError(f"{folder}: weights do not fit model {config['model']!r} "
                       f"({len(missing)} missing, {len(unexpected)} unexpected, "
                       f"{len(mismatched)} mis-shaped tensors)")
    model.load_state_dict(state)
    return model.to(device).eval(), PositionNormalizer.load(folder), config


def train(model_name: str, dataset: str | Path, out: str | Path, config: TrainConfig,
          model_config: dict | None = None, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True) -> list[dict]:
    """Train ``model_name`` on a digit dataset; return the metrics of every epoch.

    Args:
        model_name: a registered model (``ndp``, ``cnn``, ``cnn-dmp``).
        dataset: digit dataset folder with ``train`` (and optionally ``test``) splits.
        out: checkpoint folder.
        config: training options.
        model_config: model options (unknown keys refused).
        resume: continue the run in ``out`` from its last epoch.
        overwrite: start over in an existing ``out``.
        progress: show a progress bar.
    """
    device = resolve_device(config.device)
    dataset, out = Path(dataset), Path(out)
    model_class(model_name)
    if resume and overwrite:
        raise NdpError("--resume and --overwrite contradict each other: --resume continues "
                       "the run in --out, --overwrite starts it over")
    check_output(out, overwrite=overwrite, kind=FOLDER, inputs=[dataset], resume=resume)
    start_epoch, metrics, saved_state = 0, [], None
    if resume:
        saved = read_checkpoint_config(out)
        if saved["model"] != model_name:
            raise NdpError(f"{out} holds a {saved['model']!r} checkpoint, not {model_name!r}")
        for key, value in (model_config or {}).items():
            old = saved["model_config"].get(key)
            if key not in saved["model_config"] or old != value:
                raise NdpError(f"--model-config {key}={json.dumps(value)} contradicts the run "
                               f"being resumed ({key}={json.dumps(old)})")
        model_config = saved["model_config"]
        resume_config(saved, config.to_dict())  # refuses options that contradict the run
        saved_dataset = Path(saved.get("dataset", ""))
        if saved_dataset.resolve() != dataset.resolve():
            raise NdpError(f"--dataset {dataset} contradicts the run being resumed "
                           f"({saved_dataset})")
        saved_state = _read_train_state(out, int(saved.get("epoch", -1)))
        start_epoch = int(saved_state["epoch"])
        if config.epochs < start_epoch:
            raise NdpError(f"--epochs {config.epochs} is fewer than the {start_epoch} epochs "
                           f"{out} already holds")
        metrics = _read_metrics(out)[:start_epoch]

    splits = load_digit_dataset(dataset)
    if "train" not in splits or len(splits["train"]) == 0:
        raise NdpError(f"{dataset} has no training episodes")
    normalizer = (PositionNormalizer.load(out) if resume
                  else PositionNormalizer.fit(splits["train"].trajectory))
    train_data = to_tensors(splits["train"], normalizer)
    test_data = to_tensors(splits["test"], normalizer) if len(splits.get("test", [])) else None

    seed_everything(config.seed)
    model = build_model(model_name, model_config)
    prepare_targets(model, train_data, [test_data] if test_data is not None else [])
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    if saved_state is not None:
        loaded, _, _ = load_model(out)
        model.load_state_dict(loaded.state_dict())
        try:
            optimizer.load_state_dict(saved_state["optimizer"])
        except (KeyError, ValueError) as err:
            raise NdpError(f"{out / STATE_FILE} does not fit the model ({err})") from None
    model.to(device)
    for group in optimizer.state.values():
        for key, value in group.items():
            if isinstance(value, torch.Tensor) and value.dim() > 0:
                group[key] = value.to(device)
    train_data, test_data = train_data.to(device), test_data.to(device) if test_data else None
    train_eval = train_data.batch(torch.arange(min(config.eval_train_samples, len(train_data)),
                                               device=device))
    train_eval_px = normalizer.denormalize(train_eval["trajectory"]).cpu()

    n_batches = (len(train_data) + config.batch_size - 1) // config.batch_size
    bar = tqdm(total=(config.epochs - start_epoch) * n_batches, desc=f"train {model_name}",
               unit="batch", disable=not progress)
    model.train()
    try:
        for epoch in range(start_epoch, config.epochs):
            began = time.perf_counter()
            epoch_generator = torch.Generator().manual_seed(config.seed * 100003 + epoch)
            order = torch.randperm(len(train_data), generator=epoch_generator)
            losses = []
            for b in range(n_batches):
                index = order[b * config.batch_size:(b + 1) * config.batch_size].to(device)
                loss, _ = model.loss(train_data.batch(index))
                if not torch.isfinite(loss):
                    raise NdpError(f"training diverged: loss {float(loss)} at epoch {epoch + 1}")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                losses.append(float(loss.detach()))
                bar.update(1)
            record = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)),
                      "epoch_time_s": time.perf_counter() - began}
            if (epoch + 1) % config.eval_every == 0 or epoch + 1 == config.epochs:
                if test_data is not None:
                    test_px = normalizer.denormalize(test_data.trajectory).cpu()
                    record["test_px2"] = float(per_sample_px2(
                        predict_px(model, test_data, normalizer), test_px).mean())
                subset = DigitTensors(train_eval["image"], train_eval["trajectory"],
                                      train_eval["y0"], train_data.label[:len(train_eval_px)])
                record["train_px2"] = float(per_sample_px2(
                    predict_px(model, subset, normalizer), train_eval_px).mean())
                bar.set_postfix(test_px2=record.get("test_px2"), train_px2=record["train_px2"])
            metrics.append(record)
            save_checkpoint(out, model_name, model, optimizer, config, dataset, epoch + 1, metrics,
                            normalizer)
    finally:
        bar.close()
    return metrics
