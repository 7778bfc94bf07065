"""Light checks of a command's inputs, made before torch or lerobot are imported.

A command whose dataset or checkpoint is missing or malformed should say so at once, not after
the 5-20 s that importing torch, lerobot and MuJoCo take. The checks here read only JSON and
the file tree (standard library): a dataset's ``meta/info.json``, a checkpoint's
``config.json``. The heavy readers (:func:`ndp_il.data.reader.read_layout`,
:func:`ndp_il.training.checkpoint.read_checkpoint_config`) repeat them with the same words and go
further (parquet footers, weights).

A checkpoint records the dataset it was trained on as an absolute, resolved path, the path
relative to the checkpoint, and a fingerprint (:func:`dataset_fingerprint`: a hash of the
dataset's ``meta/info.json`` and ``meta/stats.json``, which name its size, features and value
statistics), so that it evaluates from any working folder and after the checkpoint and its
dataset were moved together (:func:`trained_dataset`).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ndp_il.core.errors import NdpError, param

INFO_FILE = "meta/info.json"
STATS_FILE = "meta/stats.json"
CHECKPOINT_CONFIG = "config.json"
CHECKPOINT_WEIGHTS = "model.safetensors"
KINDS = ("digits", "robot")


def _json_object(path: Path, not_object: str) -> dict:
    try:
        value = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise NdpError(f"{path} is not valid JSON: {err}") from None
    except OSError as err:
        raise NdpError(f"cannot read {path}: {err.strerror}") from None
    if not isinstance(value, dict):
        raise NdpError(not_object)
    return value


def peek_dataset(root: str | os.PathLike) -> dict:
    """``meta/info.json`` of a LeRobot dataset, checked as far as JSON allows.

    Raises:
        NdpError: ``root`` is missing, not a folder, has no or an unreadable ``info.json``, or
            one without ``features`` / ``data_path``.
    """
    root = Path(root)
    if not root.exists():
        raise NdpError(f"dataset {root} does not exist")
    if not root.is_dir():
        raise NdpError(f"dataset {root} is not a folder")
    info_path = root / INFO_FILE
    if not info_path.is_file():
        raise NdpError(f"{root} is not a LeRobot dataset (no {INFO_FILE})")
    info = _json_object(info_path, f"{info_path} lacks 'features'/'data_path': not a LeRobot "
                                   f"v3.0 dataset")
    if not isinstance(info.get("features"), dict) or "data_path" not in info:
        raise NdpError(f"{info_path} lacks 'features'/'data_path': not a LeRobot v3.0 dataset")
    return info


def peek_checkpoint(folder: str | os.PathLike) -> dict:
    """``config.json`` of a checkpoint, checked as far as JSON allows (``kind`` filled in).

    Raises:
        NdpError: the folder is missing, lacks ``config.json`` or ``model.safetensors``, or
            its config is not valid JSON or lacks the model.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise NdpError(f"checkpoint {folder} does not exist or is not a folder")
    for name in (CHECKPOINT_CONFIG, CHECKPOINT_WEIGHTS):
        if not (folder / name).is_file():
            raise NdpError(f"{folder} is not an ndp-il checkpoint (no {name})")
    config = _json_object(folder / CHECKPOINT_CONFIG,
                          f"{folder / CHECKPOINT_CONFIG} lacks 'model'/'model_config'")
    if "model" not in config or "model_config" not in config:
        raise NdpError(f"{folder / CHECKPOINT_CONFIG} lacks 'model'/'model_config'")
    config.setdefault("kind", "digits")  # checkpoints from before the field
    if config["kind"] not in KINDS:
        raise NdpError(f"{folder / CHECKPOINT_CONFIG}: unknown kind {config['kind']!r}")
    return config


def dataset_fingerprint(root: str | os.PathLike) -> str | None:
    """A short hash of ``meta/info.json`` and ``meta/stats.json`` (None: unreadable)."""
    digest = hashlib.sha256()
    try:
        for name in (INFO_FILE, STATS_FILE):
            path = Path(root) / name
            digest.update(path.read_bytes() if path.is_file() else b"-")
    except OSError:
        return None
    return digest.hexdigest()[:16]


def dataset_record(dataset: str | os.PathLike, checkpoint: str | os.PathLike) -> dict:
    """What a checkpoint at ``checkpoint`` records of the dataset it is trained on."""
    resolved = Path(os.path.realpath(dataset))
    return {"dataset": str(resolved),
            "dataset_relative": os.path.relpath(resolved, os.path.abspath(checkpoint)),
            "dataset_fingerprint": dataset_fingerprint(resolved)}


def trained_dataset(config: dict, checkpoint: str | os.PathLike, *,
                    same_content: bool = True) -> Path:
    """The dataset a checkpoint was trained on, found from any working folder.

    Tried in order: the recorded path (absolute; older checkpoints recorded it as given,
    relative to where training ran), then the path relative to the checkpoint (the two were
    moved together), each only where its fingerprint matches the recorded one.

    Args:
        config: the checkpoint's ``config.json``.
        checkpoint: its folder.
        same_content: require the recorded fingerprint (evaluation: the same test split);
            False (a resumed run, which checks a grown dataset itself): the recorded path
            is taken as it is when it still holds a dataset.

    Raises:
        NdpError: in one line, naming the expected dataset, when none is found.
    """
    recorded = config.get("dataset")
    if not recorded:
        raise NdpError(f"checkpoint {checkpoint} records no dataset; pass {param('dataset')}")
    expected = config.get("dataset_fingerprint")
    if not same_content and (Path(recorded) / INFO_FILE).is_file():
        return Path(recorded)
    candidates = [Path(recorded)]
    if config.get("dataset_relative"):
        candidates.append(Path(os.path.abspath(checkpoint)) / config["dataset_relative"])
    for candidate in candidates:
        if (candidate / INFO_FILE).is_file() and (
                expected is None or dataset_fingerprint(candidate) == expected):
            return Path(os.path.normpath(candidate))
    changed = [c for c in candidates if (c / INFO_FILE).is_file()]
    if changed:
        raise NdpError(f"checkpoint {checkpoint} was trained on the dataset {recorded}, but "
                       f"{changed[0]} has changed since (another fingerprint); pass "
                       f"{param('dataset')} "
                       f"to evaluate on it anyway")
    raise NdpError(f"checkpoint {checkpoint} was trained on the dataset {recorded}, which is "
                   f"gone; pass {param('dataset')} to point at it")
