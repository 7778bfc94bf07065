"""The one checkpoint format of every model, digit or robot: writing, reading, rebuilding.

A checkpoint is a folder:

- ``config.json``: ``kind`` (``digits`` | ``robot``), model name and config, training config,
  dataset path, the epoch reached, and what the data module records (robots: the task, None
  for data of no task, the data's layout and the demonstration seeds, which evaluation keeps
  clear of; and the policy spec, :class:`ndp_il.envs.policy_spec.PolicySpec`, that rebuilds
  the policy), and ``trained_by``: the commit, command and machine of the run's start and of
  each resume (``from_epoch``), so a result names the code that trained it;
- ``model.safetensors``: weights and buffers (CNN-DMP's parameter bounds, a robot policy's
  observation statistics);
- ``normalization.json``: the general normaliser of the training split
  (:class:`ndp_il.models.normalizer.Normalizer`);
- ``train_state.pt``: optimiser state and epoch, for ``--resume``;
- ``metrics.jsonl``: one JSON line per epoch; ``loss_curve.png``: the curves.

Each epoch's checkpoint is written whole into a temporary folder and swapped in
(:func:`ndp_il.core.atomic.atomic_output`): a kill or a full disk leaves the previous epoch's
checkpoint intact, and a failed first epoch leaves no folder.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from ndp_il.core.atomic import FOLDER, OutputWriteError, atomic_output, describe_write_failure
from ndp_il.core.errors import NdpError
from ndp_il.core.inputs import peek_checkpoint
from ndp_il.models import build_model, model_class
from ndp_il.models.normalizer import Normalizer

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
STATE_FILE = "train_state.pt"
METRICS_FILE = "metrics.jsonl"
CURVE_FILE = "loss_curve.png"


def save_checkpoint(out: Path, model, optimizer, payload: dict, metrics: list[dict],
                    normalizer: Normalizer, inputs: list[Path],
                    curves: Callable[[Path], None] | None = None,
                    kept_epoch: int | None = None) -> None:
    """Write the whole checkpoint of ``payload["epoch"]`` into a temporary folder, swap it in.

    Args:
        out: checkpoint folder.
        model: the model (its ``model_name``, ``kind``, ``config`` and weights are saved).
        optimizer: its optimiser.
        payload: ``train_config``, ``dataset``, ``epoch`` and the data module's description.
        metrics: every epoch's metrics so far.
        normalizer: the run's normaliser.
        inputs: the run's inputs (the dataset), which the output must not be inside.
        curves: writes the curves PNG to the path it is given.
        kept_epoch: the epoch of the checkpoint already in ``out`` (0: none), named when this
            write fails; ``epoch - 1`` when not given.
    """
    epoch = int(payload["epoch"])
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    config = {"model": model.model_name, "kind": model.kind,
              "model_config": model.config.to_dict(), **payload}
    if getattr(model, "spec", None) is not None:  # a robot policy: the layout it is built for
        config["policy_spec"] = model.spec.to_dict()
    try:
        with atomic_output(out, overwrite=True, kind=FOLDER, inputs=inputs) as tmp:
            tmp.mkdir()
            save_file(state, str(tmp / WEIGHTS_FILE))
            torch.save({"optimizer": optimizer.state_dict(), "epoch": epoch}, tmp / STATE_FILE)
            (tmp / METRICS_FILE).write_text("".join(json.dumps(m) + "\n" for m in metrics))
            normalizer.save(tmp)
            if curves is not None:
                curves(tmp / CURVE_FILE)
            (tmp / CONFIG_FILE).write_text(json.dumps(config, indent=2))
    except Exception as err:  # noqa: BLE001 - OSError, torch's and safetensors' write errors
        if isinstance(err, NdpError) and not isinstance(err, OutputWriteError):
            raise
        reason = err.reason if isinstance(err, OutputWriteError) else \
            describe_write_failure(err, out)
        kept_epoch = epoch - 1 if kept_epoch is None else kept_epoch
        kept = f"epoch {kept_epoch} is kept" if kept_epoch > 0 else "nothing was written"
        raise NdpError(f"cannot write the checkpoint of epoch {epoch} to {out} ({reason}); "
                       f"{kept}") from None


def read_checkpoint_config(folder: str | Path) -> dict:
    """``config.json`` of a checkpoint, validated; :class:`NdpError` when it is not one.

    Checkpoints written before the ``kind`` field are digit checkpoints.
    """
    folder = Path(folder)
    config = peek_checkpoint(folder)  # the checks made before heavy imports
    if config["kind"] == "robot" and not isinstance(config.get("task"), str) \
            and not isinstance(config.get("policy_spec"), dict):
        raise NdpError(f"{folder / CONFIG_FILE}: a robot checkpoint without its task or "
                       f"policy spec")
    model_class(config["model"], config["kind"])  # unknown names fail here
    return config


def read_train_state(folder: Path, epoch: int) -> dict:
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


def read_metrics(folder: Path) -> list[dict]:
    """Every epoch's metrics of a checkpoint."""
    try:
        return [json.loads(line) for line in (folder / METRICS_FILE).read_text().splitlines()
                if line.strip()]
    except (OSError, ValueError) as err:
        raise NdpError(f"cannot resume: {folder / METRICS_FILE} is unreadable ({err})") from None


def model_context(config: dict, normalizer: Normalizer) -> dict:
    """What :func:`ndp_il.models.build_model` needs besides the config (robots: the task)."""
    if config["kind"] == "robot":
        if "policy_spec" in config:
            from ndp_il.envs.policy_spec import PolicySpec

            return {"spec": PolicySpec.from_dict(config["policy_spec"]),
                    "normalizer": normalizer, "camera": config.get("camera")}
        # written before the policy spec was recorded: a policy of its task
        return {"task": config["task"], "normalizer": normalizer,
                "camera": config.get("camera")}
    return {}


def load_model(folder: str | Path, device: str | torch.device = "cpu"):
    """Rebuild a trained model from a checkpoint: ``(model, normalizer, config)``."""
    folder = Path(folder)
    config = read_checkpoint_config(folder)
    normalizer = Normalizer.load(folder)
    model = build_model(config["model"], config["model_config"], config["kind"],
                        **model_context(config, normalizer))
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
    return model.to(device).eval(), normalizer, config
