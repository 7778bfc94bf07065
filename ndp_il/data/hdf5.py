"""LeRobot v3.0 datasets to and from HDF5 files in robomimic's layout, one episode at a time.

Notation: an *episode* (robomimic: a *demo*) is one trajectory of ``n`` *frames*; a
*feature* is one per-frame value (``observation.state`` = the observation ``s_t``, which for a
digit is the pen position ``y_t``; ``action`` = ``a_t``; ``sim_state`` = the MuJoCo state
``[qpos, qvel]`` of the frame, in collected robot datasets that record it; images
``(H, W, C)`` uint8). Both directions stream: one episode is in memory at a time (the parquet
row groups holding it on export, one demo's arrays on import), so peak memory does not grow
with the number of episodes.

File layout written by :func:`export_hdf5` (robomimic's, plus what an exact round trip needs)::

    data                        attrs total (frames), env_args (JSON), lerobot_feature_paths,
                                action_offset, action_scale (float64 (k,): a = offset +
                                scale * actions)
      demo_<i>                  attrs num_samples, task, episode_index [, tasks]
        obs/<name>              feature observation.<key>: (n, *shape); images and videos
                                (n, H, W, C) uint8, one frame per chunk, gzip; <name> is
                                <key> with every '.' as '_' (images.side -> images_side)
        next_obs/<name>         obs/<name> one frame later: s_{t+1}; the last frame's is its
                                own s_{n-1} (the state after the last action is not recorded);
                                a hard link to obs/<name> when that is constant in the demo
                                (a digit's image), else a copy
        actions                 action (n, k), normalised to [-1, 1] where it leaves that
                                range (see below); zeros (n, 0) if there is no action
        rewards                 next.reward (n,) if present, else zeros float32
        dones                   next.done (n,) uint8 if present, else 0 .. 0, 1 uint8
        states                  sim_state (n, nq + nv) float64, only if the dataset has it
        extra/<name>            every other per-frame feature (label, next.success, ...);
                                extra/action holds the raw action when actions is normalised
        task_index              only if the task changes within the episode: (n,) indices
                                into the demo's ``tasks`` attribute (JSON list)
    mask/<split>                demo names (bytes) of every non-empty info.json split;
                                mask/valid = the "test" split unless a "valid" split exists;
                                with ``valid_fraction`` F: mask/valid = the last ceil(F n)
                                demos, mask/train = the others

``env_args`` is what robomimic reads, ``{"env_name", "type", "env_kwargs"}``, plus a
``"lerobot"`` entry with fps, robot_type, the ``info.json`` features, chunk settings, the task
table, the tasks per episode, the splits and ``meta/ndp_il.json``. ``type`` is robomimic's
``EnvType.GYM_TYPE`` (2). For a robot dataset whose task is known, ``env_name`` is its
gymnasium id (``ndp_il/Pick-v0``, ...) and ``env_kwargs`` the collection's settings
(``max_steps``; a camera stream adds ``render_mode`` and the camera), so that after
:func:`ndp_il.envs.registry.register_envs` ``gymnasium.make(env_name, **env_kwargs)`` builds
the env (robomimic's own ``EnvGym`` wraps the old ``gym`` package, not gymnasium, so its
rollouts cannot build it). Other datasets, the digits included, keep their ``robot_type``
(``pen_tracer``) or ``lerobot`` as ``env_name`` with empty ``env_kwargs``: no env makes them,
and robomimic's rollouts must stay off. ``lerobot_feature_paths`` maps each feature name to
its path in a demo, and every such dataset carries its feature name in the attribute
``lerobot_feature``. Booleans are stored as uint8 and restored from the feature dtype.

Observation names have no '.': robomimic 0.3.0 keys a ``torch.nn.ModuleDict`` by them, which
refuses a dotted name ("module name can't contain '.'"; its ``train.py`` still exits 0), so
image training on ``obs/images.side`` failed. :func:`obs_name` maps ``observation.<key>`` to
``obs/<key>`` with '.' -> '_' (``observation.images.side`` -> ``obs/images_side``,
``observation.state`` -> ``obs/state``); a name taken already (``observation.images_side``
beside ``observation.images.side``) gets ``_2``, ``_3``, ... Older exports, which wrote
``obs/images.side``, record that path in ``lerobot_feature_paths`` and import as before.

``states`` holds only simulator states: a dataset without ``sim_state`` (older collections,
the digits) gets no ``states`` rather than a copy of the observation; robomimic reads it only
when asked to (``train.dataset_keys``, dataset playback). ``actions``: robomimic expects
actions in ``[-1, 1]`` (its ``get_dataset_info.py`` refuses others, and its policies squash
their outputs into that range), while a digit's action is the next pen position in pixels.
Every action dimension whose dataset range ``[lo, hi]`` (``meta/stats.json``, checked against
every frame) leaves ``[-1, 1]`` is mapped affinely onto ``[-1, 1]`` (offset ``(lo + hi) / 2``,
scale ``(hi - lo) / 2``, or 1 for a constant); the others are kept as they are (offset 0,
scale 1). The raw float32 values then go to ``extra/action``, so the import stays exact.

Video features are decoded (PyAV) into ``obs/<key>`` frames like images; the file keeps
their ``dtype: video`` in ``env_args``.

:func:`import_hdf5` restores such a file exactly (every value, features, tasks, splits, fps,
robot type, hence identical ``stats.json``), except video features: they stay ``video``
features (what LeRobot's trainers read fastest), re-encoded from the decoded frames, so their
pixels and statistics are within the codec's loss of the original, not identical. Any other
robomimic file is mapped: ``obs/<k>`` -> ``observation.<k>``, or the ``lerobot_feature`` its
dataset records (a copy of our export without its ``env_args``) (``(n, H, W, 3)`` uint8 -> image
feature, lossless PNG frames as robomimic's arrays are, anything else a float32 vector;
1-D per-frame values get shape ``(1,)``, higher-dimensional ones are flattened), ``actions`` ->
``action`` (float32), ``rewards`` -> ``next.reward`` (float32 ``(1,)``), ``dones`` ->
``next.done`` (bool ``(1,)``), ``states`` (the simulator state) -> ``states`` (float32); the
task is ``env_args["env_name"]`` unless one is given; ``mask/train`` and ``mask/valid`` become
the ``train``/``test`` splits (when they are contiguous demo ranges; every mask is also listed
in ``meta/ndp_il.json``). A ``task`` given to the import is checked against the task the env
metadata names (see :func:`import_hdf5`).

Refusals. The export refuses NaN and inf in any float feature (naming it, the episode and the
frame; robomimic cannot train on them). The import checks every demo's layout before writing
and stops its writer on any later failure, so a refused import leaves no temporary folder.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from ndp_il.core.atomic import FILE, FOLDER, NO_SPACE, atomic_output
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.core.progress import progress_bar
from ndp_il.data.episodes import (
    DEFAULT_KEYS,
    PROJECT_META,
    STATS_FILE,
    StoredEpisode,
    episode_feature,
    feature_frames,
    iter_episodes,
    read_project_meta,
    read_tasks,
)
from ndp_il.data.reader import DatasetLayout, parse_range, read_layout

if TYPE_CHECKING:
    from tqdm import tqdm

    from ndp_il.data.writer import LeRobotWriter

FORMAT = "ndp_il.hdf5.v1"
OBS_PREFIX = "observation."
DEFAULT_FPS = 20
LIBVER = ("v108", "latest")  # HDF5 >= 1.8 objects: attributes may exceed 64 KiB (env_args)
GZIP_LEVEL = 4
VECTOR_CHUNK_BYTES = 64 * 1024
IMAGE_NAMES = ["height", "width", "channels"]
SIM_STATE = "sim_state"  # the per-frame MuJoCo [qpos, qvel] of collected robot datasets
RAW_ACTIONS = "extra/action"  # where the raw action goes when ``actions`` is normalised
GYM_ENV_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE
ACTION_BOUND_TOLERANCE = 1e-6  # rounding allowed when checking normalised actions
_DEMO = re.compile(r"demo_(\d+)")


# ------------------------------------------------------------------------------- helpers
def _hdf5_name(name: str) -> str:
    """A feature name as one HDF5 link name ('/' is the only character HDF5 reserves)."""
    return name.replace("/", "%2F") or "_"


def obs_name(key: str) -> str:
    """The robomimic observation name of feature ``observation.<key>``: no '.' (``images_side``).

    robomimic 0.3.0 keys a ``torch.nn.ModuleDict`` by observation name, and torch refuses a
    module name holding a '.'; so every '.' becomes '_' (and '/' becomes ``%2F``).
    """
    return _hdf5_name(key).replace(".", "_")


def _obs_names(keys: list[str]) -> dict[str, str]:
    """:func:`obs_name` of each key, unique: a name already taken gets ``_2``, ``_3``, ...

    Keys that need no change keep their names; the others are named in the order given.
    """
    names = {key: obs_name(key) for key in keys if obs_name(key) == key}
    taken = set(names.values())
    for key in keys:
        if key in names:
            continue
        base = candidate = obs_name(key)
        count = 1
        while candidate in taken:
            count += 1
            candidate = f"{base}_{count}"
        names[key] = candidate
        taken.add(candidate)
    return names


def feature_paths(features: Mapping[str, dict]) -> dict[str, str]:
    """Where each user feature goes in a demo group (``obs/state``, ``actions``, ...)."""
    paths = {}
    observed = _obs_names([name[len(OBS_PREFIX):] for name in features
                           if name.startswith(OBS_PREFIX) and name not in DEFAULT_KEYS])
    for name in features:
        if name in DEFAULT_KEYS:
            continue
        if name.startswith(OBS_PREFIX):
            paths[name] = "obs/" + observed[name[len(OBS_PREFIX):]]
        elif name == "action":
            paths[name] = "actions"
        elif name == "next.reward":
            paths[name] = "rewards"
        elif name == "next.done":
            paths[name] = "dones"
        elif name == SIM_STATE:
            paths[name] = "states"
        else:
            paths[name] = "extra/" + _hdf5_name(name)
    return paths


def _store_array(values: np.ndarray, feature: Mapping | None, path: str) -> np.ndarray:
    """A feature as stored: bool -> uint8; rewards/dones ``(n, 1)`` -> ``(n,)``."""
    if values.dtype == np.bool_:
        values = values.astype(np.uint8)
    if path in ("rewards", "dones") and feature is not None and tuple(feature["shape"]) == (1,):
        values = values.reshape(len(values))
    return np.ascontiguousarray(values)


def _write_dataset(group: h5py.Group, path: str, values: np.ndarray, image: bool = False,
                   lerobot: str | None = None) -> h5py.Dataset:
    """Write ``values`` chunked and gzip-compressed (images: one frame per chunk)."""
    options = {}
    if values.size:
        if image:
            chunks = (1, *values.shape[1:])
        else:
            row = max(1, values[:1].nbytes)
            chunks = (max(1, min(len(values), VECTOR_CHUNK_BYTES // row)), *values.shape[1:])
        options = {"chunks": chunks, "compression": "gzip", "compression_opts": GZIP_LEVEL,
                   "shuffle": values.itemsize > 1}
    dataset = group.create_dataset(path, data=values, **options)
    if lerobot is not None:
        dataset.attrs["lerobot_feature"] = lerobot
    return dataset


def _split_masks(splits: Mapping[str, str], num_episodes: int,
                 valid_fraction: float | None = None) -> dict[str, range]:
    """The non-empty episode ranges per mask name (robomimic refuses an empty mask).

    Every split; ``valid`` = ``test`` if not given; ``train`` = every episode when there are
    no splits. With ``valid_fraction`` F, ``valid`` is the last ``ceil(F * n)`` episodes and
    ``train`` the others (the other splits are kept).
    """
    ranges = {}
    for name, text in splits.items():
        span = parse_range(str(text))
        if not 0 <= span.start <= span.stop <= num_episodes:
            raise NdpError(f"split {name!r} = {text} is outside the {num_episodes} episodes")
        ranges[_hdf5_name(str(name))] = span
    if "valid" not in ranges and "test" in ranges:
        ranges["valid"] = ranges["test"]
    if not splits:
        ranges["train"] = range(0, num_episodes)
    if valid_fraction is not None:
        if not 0 < valid_fraction < 1:
            raise OptionError(f"{param('valid_fraction')} must be between 0 and 1 (exclusive), got "
                           f"{valid_fraction}")
        held_out = math.ceil(valid_fraction * num_episodes)
        if held_out >= num_episodes:
            raise OptionError(f"{param('valid_fraction')} {valid_fraction} holds out {held_out} of "
                              f"the "
                           f"{num_episodes} episodes and leaves none for training")
        ranges["train"] = range(0, num_episodes - held_out)
        ranges["valid"] = range(num_episodes - held_out, num_episodes)
    return {name: span for name, span in ranges.items() if len(span)}


def _demo_names(span: range) -> np.ndarray:
    return np.array([f"demo_{i}".encode() for i in span], dtype="S")


def _stats_bounds(root: Path, name: str, width: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(min, max)`` of feature ``name`` in ``meta/stats.json``, or None if not there."""
    try:
        entry = json.loads((root / STATS_FILE).read_text()).get(name) or {}
        low = np.asarray(entry["min"], np.float64).reshape(-1)
        high = np.asarray(entry["max"], np.float64).reshape(-1)
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    if low.shape != (width,) or high.shape != (width,) \
            or not (np.isfinite(low).all() and np.isfinite(high).all()):
        return None
    return low, high


def _refuse_non_finite(values: np.ndarray, feature: str, root: Path, episode: int) -> None:
    """Raise NdpError when a float feature of an episode holds NaN or inf.

    robomimic cannot train on such values (one NaN action makes the loss NaN), and
    :func:`import_hdf5` would refuse the file, so the export refuses the dataset instead.
    """
    if not np.issubdtype(values.dtype, np.floating):
        return
    bad = ~np.isfinite(values)
    if bad.any():
        frame = int(np.argwhere(bad)[0][0])
        raise NdpError(f"{root}: episode {episode}: feature {feature!r} contains NaN or inf "
                       f"(frame {frame}); robomimic cannot train on it, nothing was exported")


def action_normalisation(layout: DatasetLayout) -> tuple[np.ndarray, np.ndarray]:
    """``(offset, scale)`` (float64 ``(k,)``) with ``a = offset + scale * actions`` in [-1, 1].

    A dimension whose dataset range ``[lo, hi]`` lies in ``[-1, 1]`` keeps offset 0, scale 1;
    any other gets ``(lo + hi) / 2`` and ``(hi - lo) / 2`` (1 if constant). The range comes
    from ``meta/stats.json`` or, without it (or when it is not finite), from one pass over the
    action column, which refuses NaN and inf (:func:`_refuse_non_finite`).
    """
    width = int(layout.features["action"]["shape"][0])
    bounds = _stats_bounds(layout.root, "action", width)
    if bounds is None:
        low, high = np.full(width, np.inf), np.full(width, -np.inf)
        for episode in iter_episodes(layout, ["action"]):
            values = feature_frames(episode.table["action"], layout.features["action"])
            _refuse_non_finite(values, "action", layout.root, episode.episode_index)
            low = np.minimum(low, values.min(axis=0))
            high = np.maximum(high, values.max(axis=0))
    else:
        low, high = bounds
    inside = (low >= -1) & (high <= 1)
    offset = np.where(inside, 0.0, (low + high) / 2)
    half = (high - low) / 2
    scale = np.where(inside, 1.0, np.where(half > 0, half, 1.0))
    return offset, scale


def _normalised_actions(raw: np.ndarray, offset: np.ndarray, scale: np.ndarray,
                        where: str) -> np.ndarray:
    """``(raw - offset) / scale`` as float32, refused when it leaves [-1, 1] (stale stats)."""
    values = (raw.astype(np.float64) - offset) / scale
    if values.size and np.abs(values).max() > 1 + ACTION_BOUND_TOLERANCE:
        raise NdpError(f"{where}: actions leave the range of {STATS_FILE} (stale statistics); "
                       f"run 'ndp-il dataset validate'")
    return np.clip(values, -1.0, 1.0).astype(np.float32)


def _next_frames(values: np.ndarray) -> np.ndarray:
    """``values`` one frame later; the last frame repeats (its successor is not recorded)."""
    return np.concatenate([values[1:], values[-1:]])


def _robomimic_env(info: Mapping, project: Mapping | None, tasks: list[str]) -> dict:
    """The ``env_name``, ``type`` and ``env_kwargs`` robomimic reads (see the module doc)."""
    from ndp_il.envs.registry import TASK_SPECS

    project = project or {}
    spec = TASK_SPECS.get(project.get("task")) if project.get("kind") == "robot" else None
    if spec is None:  # a dataset of no record: the task its text names, if its data fit it
        from ndp_il.data.robot_dataset import task_feature_problem

        spec = next((s for s in TASK_SPECS.values() if s.description in tasks and
                     info.get("robot_type") == s.family and
                     task_feature_problem(info.get("features", {}), s.name) is None), None)
    if spec is None:
        return {"env_name": info.get("robot_type") or "lerobot", "type": GYM_ENV_TYPE,
                "env_kwargs": {}}
    kwargs: dict = {}
    if isinstance(project.get("max_steps"), int):
        kwargs["max_steps"] = project["max_steps"]
    if any(k.startswith("observation.images.") for k in info.get("features", {})):
        kwargs["render_mode"] = "rgb_array"
        if isinstance(project.get("camera"), str):
            kwargs[spec.camera_option] = project["camera"]
    return {"env_name": spec.env_id, "type": GYM_ENV_TYPE, "env_kwargs": kwargs}


# -------------------------------------------------------------------------------- export
# HDF5 crashes the process (segmentation fault) when a write fails for lack of space, so the
# export stops cleanly while this much (plus twice the largest episode, uncompressed) is free.
SPACE_RESERVE = 8 * 1024 * 1024


def ensure_free_space(probe: Path, out: Path, needed: int) -> None:
    """Raise NdpError (nothing is kept) when the file system of ``probe`` has under ``needed``."""
    free = shutil.disk_usage(probe.parent).free
    if free < needed:
        raise NdpError(f"cannot write {out} ({NO_SPACE}: {free / 1e6:.1f} MB free, at least "
                       f"{needed / 1e6:.1f} MB more needed); nothing was written")


def export_hdf5(dataset_root: str | Path, out_file: str | Path, overwrite: bool = False,
                progress: bool = False, valid_fraction: float | None = None) -> Path:
    """Write a LeRobot dataset to an HDF5 file in robomimic's layout (see the module doc).

    Episodes are read and written one at a time; the file appears only once complete.

    Args:
        dataset_root: the LeRobot v3.0 dataset (image and video features are decoded).
        out_file: the HDF5 file to write; refused if it exists unless ``overwrite``.
        overwrite: replace an existing ``out_file``.
        progress: show a progress bar.
        valid_fraction: F in (0, 1): write ``mask/valid`` = the last ``ceil(F * n)`` demos and
            ``mask/train`` = the others (default: masks from the dataset's splits).

    Returns:
        The HDF5 path.

    Raises:
        NdpError: when the dataset is missing or broken (a video that does not decode), or
            has string or multi-dimensional vector features, when ``valid_fraction`` leaves no
            demo for training, when the actions leave the range recorded in
            ``meta/stats.json``, or when a float feature (the action, the state, ...) holds
            NaN or inf: refused, naming the feature, episode and frame, rather than exported
            (robomimic cannot train on it); nothing is written then.
    """
    layout = read_layout(dataset_root)
    plan = _export_plan(layout, _exportable_features(layout), valid_fraction)
    out = Path(out_file)
    with atomic_output(out, overwrite=overwrite, kind=FILE, inputs=[dataset_root]) as tmp:
        try:
            handle = h5py.File(tmp, "w", libver=LIBVER)
        except OSError as err:
            raise NdpError(f"cannot create {out}: {err}") from None
        with handle as h5, progress_bar(total=layout.num_episodes, desc="exporting episodes",
                                        unit="episode", disable=not progress) as bar:
            data = h5.create_group("data")
            total, episode_tasks = _write_episodes(data, plan, tmp, out, bar)
            _finish_export(h5, data, plan, total, episode_tasks)
    return out


@dataclass
class _Export:
    """What the episodes of one export share: where features go, the masks, the actions."""

    layout: DatasetLayout
    user: dict[str, dict]  # the user features (no DEFAULT_KEYS)
    paths: dict[str, str]  # feature -> dataset path in a demo
    splits: dict
    masks: dict[str, range]
    tasks: list[str]
    project: dict | None
    scaling: tuple[np.ndarray, np.ndarray] | None  # (offset, scale) when there is an action
    normalised: bool  # actions differ from the raw action (which goes to RAW_ACTIONS)
    obs_paths: list[str]


def _exportable_features(layout: DatasetLayout) -> dict[str, dict]:
    """The user features, refused when one cannot go to HDF5 or episode_index has gaps."""
    user = {k: ft for k, ft in layout.features.items() if k not in DEFAULT_KEYS}
    unsupported = [k for k, ft in user.items() if ft["dtype"] == "string"
                   or (ft["dtype"] not in ("image", "video") and len(ft["shape"]) != 1)]
    if unsupported:
        raise NdpError(f"{layout.root}: cannot export features {unsupported} to HDF5 "
                       f"(string and multi-dimensional vectors are not supported)")
    indices = layout.episodes["episode_index"].to_numpy()
    if not np.array_equal(indices, np.arange(layout.num_episodes)):
        raise NdpError(f"{layout.root}: episode_index is not 0..{layout.num_episodes - 1}; "
                       f"run 'ndp-il dataset validate'")
    return user


def _export_plan(layout: DatasetLayout, user: dict[str, dict],
                 valid_fraction: float | None) -> _Export:
    """The file's layout: feature paths, masks, tasks and the action normalisation."""
    paths = feature_paths(user)
    splits = dict(layout.info.get("splits") or {})
    masks = _split_masks(splits, layout.num_episodes, valid_fraction)
    tasks = read_tasks(layout.root)
    project = read_project_meta(layout.root)
    scaling = action_normalisation(layout) if "action" in user else None
    normalised = scaling is not None and not (np.all(scaling[0] == 0)
                                              and np.all(scaling[1] == 1))
    if normalised:
        paths["action"] = RAW_ACTIONS
    obs_paths = [path for path in paths.values() if path.startswith("obs/")]
    return _Export(layout=layout, user=user, paths=paths, splits=splits, masks=masks,
                   tasks=tasks, project=project, scaling=scaling, normalised=normalised,
                   obs_paths=obs_paths)


def _write_episodes(data: h5py.Group, plan: _Export, tmp: Path, out: Path,
                    bar: tqdm) -> tuple[int, list[list[str]]]:
    """Write every episode as ``data/demo_<i>``; ``(total frames, the tasks per episode)``."""
    layout, user, paths = plan.layout, plan.user, plan.paths
    total = 0
    episode_tasks = []
    largest = 0
    for episode in iter_episodes(layout, [*user, "task_index"]):
        frames = {key: episode_feature(layout, episode, key) for key in user}
        for key, values in frames.items():
            if user[key]["dtype"] not in ("image", "video"):
                _refuse_non_finite(values, key, layout.root, episode.episode_index)
        demo = data.create_group(f"demo_{episode.episode_index}")
        largest = max(largest, sum(v.nbytes for v in frames.values()) + sum(
            frames[k].nbytes for k, path in paths.items() if path in plan.obs_paths))
        ensure_free_space(tmp, out, SPACE_RESERVE + 2 * largest)
        _write_frames(demo, plan, frames)
        _write_actions(demo, plan, frames, episode.length, episode.episode_index)
        _write_episode_attrs(demo, plan, episode)
        episode_tasks.append(episode.tasks)
        total += episode.length
        bar.update(1)
    return total, episode_tasks


def _write_frames(demo: h5py.Group, plan: _Export, frames: dict[str, np.ndarray]) -> None:
    """Write each feature of an episode at its path, and ``next_obs`` beside ``obs``."""
    for key, values in frames.items():
        path = plan.paths[key]
        stored = _store_array(values, plan.user[key], path)
        image = plan.user[key]["dtype"] in ("image", "video")
        _write_dataset(demo, path, stored, image=image, lerobot=key)
        if path in plan.obs_paths and np.array_equal(stored[1:], stored[:-1]):
            demo["next_" + path] = demo[path]  # constant (a digit's image): a link
        elif path in plan.obs_paths:
            _write_dataset(demo, "next_" + path, _next_frames(stored), image=image)


def _write_actions(demo: h5py.Group, plan: _Export, frames: dict[str, np.ndarray], n: int,
                   episode_index: int) -> None:
    """Write the normalised ``actions`` and the ``actions``/``rewards``/``dones`` defaults."""
    if plan.scaling is not None:  # checked even where kept as they are
        actions = _normalised_actions(frames["action"], *plan.scaling,
                                      f"{plan.layout.root}: episode {episode_index}")
        if plan.normalised:
            _write_dataset(demo, "actions", actions)
    if "actions" not in demo:  # robomimic readers expect the key
        _write_dataset(demo, "actions", np.zeros((n, 0), np.float32))
    if "rewards" not in demo:
        _write_dataset(demo, "rewards", np.zeros(n, np.float32))
    if "dones" not in demo:
        dones = np.zeros(n, np.uint8)
        dones[-1] = 1
        _write_dataset(demo, "dones", dones)


def _write_episode_attrs(demo: h5py.Group, plan: _Export, episode: StoredEpisode) -> None:
    """A demo's attributes, and its ``task_index`` when the task changes within it."""
    tasks = plan.tasks
    per_frame = episode.table["task_index"].to_numpy() \
        if "task_index" in episode.table.column_names else None
    demo.attrs["num_samples"] = episode.length
    demo.attrs["episode_index"] = episode.episode_index
    demo.attrs["task"] = episode.tasks[0] if episode.tasks else ""
    if len(episode.tasks) > 1 and per_frame is not None:
        local = {tasks[t]: i for i, t in enumerate(np.unique(per_frame))}
        names = list(local)
        demo.attrs["tasks"] = json.dumps(names)
        _write_dataset(demo, "task_index", np.array(
            [local[tasks[t]] for t in per_frame], dtype=np.uint32))


def _finish_export(h5: h5py.File, data: h5py.Group, plan: _Export, total: int,
                   episode_tasks: list[list[str]]) -> None:
    """Write the ``data`` attributes (``env_args``, feature paths, action scaling), ``mask``."""
    info = plan.layout.info
    env_args = {
        **_robomimic_env(info, plan.project, plan.tasks),
        "lerobot": {
            "format": FORMAT,
            "fps": info.get("fps"),
            "robot_type": info.get("robot_type"),
            "codebase_version": info.get("codebase_version"),
            "chunks_size": info.get("chunks_size"),
            "data_files_size_in_mb": info.get("data_files_size_in_mb"),
            "video_files_size_in_mb": info.get("video_files_size_in_mb"),
            "features": plan.layout.features,
            "feature_paths": plan.paths,
            "tasks": plan.tasks,
            "episode_tasks": episode_tasks,
            "splits": plan.splits,
            "ndp_il_meta": plan.project,
        },
    }
    data.attrs["total"] = total
    data.attrs["env_args"] = json.dumps(env_args)
    data.attrs["lerobot_feature_paths"] = json.dumps(plan.paths)
    if plan.scaling is not None:
        data.attrs["action_offset"], data.attrs["action_scale"] = plan.scaling
    mask = h5.create_group("mask")
    for name, span in plan.masks.items():
        mask.create_dataset(name, data=_demo_names(span))


# -------------------------------------------------------------------------------- import
@dataclass
class _Plan:
    """How the demos of one HDF5 file become LeRobot episodes."""

    features: dict[str, dict]  # user features, in order
    sources: dict[str, str]  # feature -> dataset path in a demo
    fps: int
    robot_type: str | None
    task: str | None  # foreign files: the task of every episode
    tasks_table: list[str] = field(default_factory=list)
    splits: dict[str, str] | None = None
    chunk_settings: dict[str, int] = field(default_factory=dict)
    project_meta: dict | None = None
    flattened: dict[str, list[int]] = field(default_factory=dict)  # feature -> original shape
    skipped: list[str] = field(default_factory=list)  # demo items not imported (foreign files)


def _open_hdf5(path: Path) -> h5py.File:
    if not path.exists():
        raise NdpError(f"HDF5 file {path} does not exist")
    if not path.is_file():
        raise NdpError(f"{path} is not a file")
    if not h5py.is_hdf5(path):
        raise NdpError(f"{path} is not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise NdpError(f"cannot read HDF5 file {path}: {err}") from None


def _demos(data: h5py.Group, path: Path) -> list[str]:
    found = []
    for name in data:
        match = _DEMO.fullmatch(name)
        if match and isinstance(data[name], h5py.Group):
            found.append((int(match.group(1)), name))
    if not found:
        raise NdpError(f"{path}: 'data' holds no demo_<i> groups")
    return [name for _, name in sorted(found)]


def _env_args(data: h5py.Group, path: Path) -> dict:
    raw = data.attrs.get("env_args")
    if raw is None:
        return {}
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        value = json.loads(str(raw))
    except json.JSONDecodeError as err:
        raise NdpError(f"{path}: data attribute env_args is not JSON: {err}") from None
    return value if isinstance(value, dict) else {}


def _own_plan(lerobot: dict, fps: int | None) -> _Plan:
    features = {k: {**ft, "shape": tuple(ft["shape"])} for k, ft in lerobot["features"].items()
                if k not in DEFAULT_KEYS}
    settings = {k: lerobot[k] for k in ("chunks_size", "data_files_size_in_mb",
                                        "video_files_size_in_mb") if lerobot.get(k)}
    return _Plan(features=features, sources=dict(lerobot["feature_paths"]),
                 fps=int(fps or lerobot["fps"]), robot_type=lerobot.get("robot_type"),
                 task=None, tasks_table=list(lerobot.get("tasks") or []),
                 splits=dict(lerobot.get("splits") or {}) or None, chunk_settings=settings,
                 project_meta=lerobot.get("ndp_il_meta"))


def _robot_type(env_args: dict) -> str | None:
    robots = (env_args.get("env_kwargs") or {}).get("robots")
    if isinstance(robots, str):
        return robots
    if isinstance(robots, list) and robots and isinstance(robots[0], str):
        return robots[0]
    return None


def _recorded_feature(item: h5py.Dataset) -> str | None:
    """The ``observation.*`` name an :func:`export_hdf5` dataset records (``lerobot_feature``)."""
    name = item.attrs.get("lerobot_feature")
    if isinstance(name, bytes):
        name = name.decode(errors="replace")
    if isinstance(name, str) and name.startswith(OBS_PREFIX) and name not in DEFAULT_KEYS:
        return name
    return None


def _foreign_plan(demo: h5py.Group, env_args: dict, path: Path, fps: int | None,
                  task: str | None) -> _Plan:
    """Features of a robomimic file, from its first demo."""
    features: dict[str, dict] = {}
    sources: dict[str, str] = {}
    flattened: dict[str, list[int]] = {}
    skipped = [name for name in demo if name not in ("obs", "actions", "rewards", "dones",
                                                     "states")]
    obs = demo.get("obs")
    if isinstance(obs, h5py.Group):
        for key in obs:
            item = obs[key]
            if not isinstance(item, h5py.Dataset) or item.ndim == 0:
                skipped.append(f"obs/{key}")
                continue
            name = _recorded_feature(item)
            if name is None or name in features:
                name = OBS_PREFIX + key
            per_frame = tuple(int(s) for s in item.shape[1:])
            if item.dtype == np.uint8 and item.ndim == 4 and per_frame[-1] == 3:
                features[name] = {"dtype": "image", "shape": per_frame, "names": IMAGE_NAMES}
            else:
                width = int(np.prod(per_frame)) if per_frame else 1
                features[name] = {"dtype": "float32", "shape": (width,), "names": None}
                if len(per_frame) > 1:
                    flattened[name] = list(per_frame)
            sources[name] = f"obs/{key}"
    if not isinstance(demo.get("actions"), h5py.Dataset):
        raise NdpError(f"{path}: {demo.name} has no 'actions'")
    actions = demo["actions"]
    features["action"] = {"dtype": "float32",
                          "shape": (int(np.prod(actions.shape[1:])) if actions.ndim > 1 else 1,),
                          "names": None}
    sources["action"] = "actions"
    if isinstance(demo.get("rewards"), h5py.Dataset):
        features["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
        sources["next.reward"] = "rewards"
    if isinstance(demo.get("dones"), h5py.Dataset):
        features["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
        sources["next.done"] = "dones"
    states = demo.get("states")
    if isinstance(states, h5py.Dataset) and states.ndim >= 1 \
            and int(np.prod(states.shape[1:])) > 0:
        features["states"] = {"dtype": "float32", "shape": (int(np.prod(states.shape[1:])),),
                              "names": None}
        sources["states"] = "states"
    name = env_args.get("env_name")
    return _Plan(features=features, sources=sources, fps=int(fps or DEFAULT_FPS),
                 robot_type=_robot_type(env_args),
                 task=task or (str(name) if name else path.stem), flattened=flattened,
                 skipped=skipped)


def _demo_items(demo: h5py.Group, plan: _Plan,
                path: Path) -> tuple[dict[str, h5py.Dataset], int]:
    """A demo's dataset per feature and its length, checked on shapes and dtypes (no data read).

    Raises:
        NdpError: a dataset of the plan is missing, lengths differ (``num_samples`` included),
            the demo has no frames, an image is not uint8 of the feature's shape, or a vector
            is not numeric or not of the feature's size per frame.
    """
    where = f"{path}: {demo.name.lstrip('/')}"
    items: dict[str, h5py.Dataset] = {}
    for name, source in plan.sources.items():
        item = demo.get(source)
        if not isinstance(item, h5py.Dataset):
            raise NdpError(f"{where} has no {source!r} (the first demo has it)")
        items[name] = item
    lengths = {plan.sources[k]: (int(v.shape[0]) if v.ndim else 0) for k, v in items.items()}
    declared = demo.attrs.get("num_samples")
    if declared is not None:
        lengths["num_samples"] = int(declared)
    if len(set(lengths.values())) != 1:
        raise NdpError(f"{where} has mismatched lengths: "
                       + ", ".join(f"{k} {n}" for k, n in lengths.items()))
    n = next(iter(lengths.values()))
    if n == 0:
        raise NdpError(f"{where} has no frames")
    for name, item in items.items():
        ft, source = plan.features[name], plan.sources[name]
        shape = tuple(ft["shape"])
        if ft["dtype"] in ("image", "video"):
            if item.dtype != np.uint8 or tuple(item.shape[1:]) != shape:
                raise NdpError(f"{where}: {source} is {item.dtype} {tuple(item.shape[1:])} per "
                               f"frame, expected uint8 {shape}")
        elif item.dtype.kind not in "biuf":
            raise NdpError(f"{where}: {source} holds {item.dtype} values, not numbers")
        elif item.size != n * int(np.prod(shape)):
            raise NdpError(f"{where}: {source} has per-frame shape {tuple(item.shape[1:])}, "
                           f"expected {shape}")
    return items, n


def _read_demo(demo: h5py.Group, plan: _Plan, path: Path,
               foreign: bool) -> tuple[dict[str, np.ndarray], str | list[str]]:
    """One demo's frames in the plan's features (dtypes, shapes) and its task(s)."""
    where = f"{path}: {demo.name.lstrip('/')}"
    items, n = _demo_items(demo, plan, path)
    frames = {}
    for name, item in items.items():
        ft = plan.features[name]
        values = item[()]
        if ft["dtype"] in ("image", "video"):
            frames[name] = values
            continue
        if np.issubdtype(values.dtype, np.floating) and not np.isfinite(values).all():
            raise NdpError(f"{where}: {plan.sources[name]} contains NaN or inf")
        values = values.reshape(n, *tuple(ft["shape"]))
        frames[name] = (values != 0) if ft["dtype"] == "bool" else values.astype(ft["dtype"])
    if foreign:
        return frames, plan.task
    task = demo.attrs.get("task", "")
    task = task.decode() if isinstance(task, bytes) else str(task)
    if "task_index" in demo and "tasks" in demo.attrs:
        names = json.loads(demo.attrs["tasks"])
        return frames, [names[int(i)] for i in demo["task_index"][()]]
    return frames, task


def _contiguous(positions: list[int]) -> range | None:
    if not positions:
        return None
    ordered = sorted(positions)
    span = range(ordered[0], ordered[-1] + 1)
    return span if ordered == list(span) else None


def _foreign_splits(h5: h5py.File, demos: list[str], path: Path
                    ) -> tuple[dict[str, str] | None, dict[str, list[int]]]:
    """``(info.json splits or None, every mask as episode positions)`` of a robomimic file."""
    mask = h5.get("mask")
    if not isinstance(mask, h5py.Group):
        return None, {}
    position = {name: i for i, name in enumerate(demos)}
    masks: dict[str, list[int]] = {}
    for name in mask:
        if not isinstance(mask[name], h5py.Dataset):
            continue
        entries = [e.decode() if isinstance(e, bytes) else str(e)
                   for e in np.asarray(mask[name][()]).reshape(-1)]
        unknown = [e for e in entries if e not in position]
        if unknown:
            raise NdpError(f"{path}: mask/{name} names {unknown[:3]} that are not demos in data")
        masks[name] = sorted(position[e] for e in entries)
    splits = {}
    for mask_name, split in (("train", "train"), ("valid", "test")):
        if masks.get(mask_name):
            span = _contiguous(masks[mask_name])
            if span is None:
                return None, masks
            splits[split] = f"{span.start}:{span.stop}"
    return splits or None, masks


def _named_task(env_args: dict, own: bool) -> tuple[str, set[str]] | None:
    """The task a file's env metadata names: ``(how to say it, the --task values naming it)``.

    Our own exports: the recorded task (``meta/ndp_il.json`` of a collection, ``pick``), else
    the task whose gymnasium id is ``env_name``; a task of ours is named by its name, its id
    and its description. Otherwise ``env_args["env_name"]`` (robosuite's ``Lift``, the digits'
    ``pen_tracer``), plus the one task text of an own export that has one. None: no env name.
    """
    from ndp_il.envs.registry import TASK_SPECS

    lerobot = env_args.get("lerobot") if own else None
    project = (lerobot or {}).get("ndp_il_meta") or {}
    env_name = env_args.get("env_name")
    spec = None
    if isinstance(project, dict) and project.get("kind") == "robot":
        spec = TASK_SPECS.get(project.get("task"))
    if spec is None and isinstance(env_name, str):
        spec = next((s for s in TASK_SPECS.values() if s.env_id == env_name), None)
    if spec is not None:
        return f"{spec.name} ({spec.env_id})", {spec.name, spec.env_id, spec.description}
    if not isinstance(env_name, str) or not env_name:
        return None
    names = {env_name}
    tasks = (lerobot or {}).get("tasks")
    if isinstance(tasks, list) and len(tasks) == 1 and isinstance(tasks[0], str):
        names.add(tasks[0])
    return env_name, names


def _check_task(path: Path, task: str | None, env_args: dict, own: bool) -> None:
    """Refuse ``--task`` when the file's env metadata names another task (see import_hdf5)."""
    from ndp_il.envs.registry import TASK_SPECS

    if task is None:
        return
    named = _named_task(env_args, own)
    wanted = task.casefold()
    if named is not None and wanted in {name.casefold() for name in named[1]}:
        return
    ours = {name.casefold() for s in TASK_SPECS.values()
            for name in (s.name, s.env_id, s.description)}
    if named is None and not own:
        return  # nothing names a task: --task is the episodes' task text
    if own or wanted in ours:
        label = named[0] if named is not None else "no task"
        raise NdpError(f"{path}'s env metadata names task {label}, not {task}; refusing to "
                       f"import it as {task}")


def _check_recorded_task(path: Path, env_args: dict, features: Mapping[str, dict]) -> None:
    """Refuse an export whose env metadata names a task its features contradict.

    Each task the metadata names is compared with the features (shapes and entry names,
    :func:`~ndp_il.data.robot_dataset.task_feature_problem`): the recorded task
    (``meta/ndp_il.json``) and the task of ``env_name`` (not the episodes' task text, which a
    dataset of other data may share with a task of ours, and which an export without a record
    does not turn into an ``env_name`` unless the features fit it). A file edited
    to say Push over Pick's data would otherwise import into a dataset whose metadata
    contradicts its features. Only our own exports are checked: their features are in our
    convention, while a foreign file's mapped features (``obs/robot0_eef_pos``, ...) need not
    be.
    """
    from ndp_il.data.robot_dataset import recorded_task, task_feature_problem, task_named
    from ndp_il.envs.registry import task_spec

    lerobot = env_args.get("lerobot") or {}
    named = [recorded_task(lerobot.get("ndp_il_meta")), task_named(env_args.get("env_name"))]
    for task in dict.fromkeys(t for t in named if t is not None):
        problem = task_feature_problem(features, task)
        if problem is not None:
            spec = task_spec(task)
            raise NdpError(f"{path}'s env metadata names task {task} ({spec.env_id}), but its "
                           f"features are not {task}'s: {problem}; correct the file's "
                           f"env_args before importing it")


def import_hdf5(file: str | Path, out_root: str | Path, overwrite: bool = False,
                progress: bool = False, fps: int | None = None,
                task: str | None = None) -> Path:
    """Write the demos of a robomimic-layout HDF5 file as a LeRobot v3.0 dataset.

    Files written by :func:`export_hdf5` are restored exactly; other robomimic files are mapped
    as the module doc says. Demos are read and written one at a time (``demo_<i>`` in numeric
    order) with :class:`~ndp_il.data.writer.LeRobotWriter`; the dataset appears only once
    complete.

    Every demo's layout (datasets present, lengths, per-frame shapes, dtypes) is checked from
    the file's metadata before anything is written, so such a refusal writes nothing at all;
    values (NaN, inf) are checked as each demo is read, and a refusal then (or any failure
    while writing) stops the writer before its temporary folder is removed, so a failed import
    leaves nothing beside ``out_root`` and an existing ``out_root`` as it was.

    ``task`` is checked against what the file's env metadata names (:func:`_named_task`): our
    own exports name their recorded task (a collection's ``pick``, also matched by its
    gymnasium id ``ndp_il/Pick-v0`` and its description) or else ``env_name`` (the digits'
    ``pen_tracer``); other files name ``env_args["env_name"]`` (robosuite's ``Lift``, or one of
    our gymnasium ids). The comparison ignores case. A ``task`` that does not match is refused
    (one line, "FILE's env metadata names task X, not TASK") when the file is one of our exports
    (whose episodes keep their recorded tasks: ``task`` would silently do nothing) or when
    ``task`` names one of our tasks (a name, id or description): the file would be taken for
    data of a task it is not. Otherwise (a foreign file, a free-text ``task``, or a file
    without ``env_name``) ``task`` is the task text of every episode, as before.

    Args:
        file: the HDF5 file.
        out_root: the dataset folder to write; refused if it exists unless ``overwrite``.
        overwrite: replace an existing ``out_root``.
        progress: show a progress bar.
        fps: frames per second (default: the exported dataset's, or 20 for foreign files).
        task: the task the file should hold (checked as said above); for a foreign file also
            the task text of every episode (default ``env_args["env_name"]``).

    Returns:
        The dataset path.

    Raises:
        NdpError: for a missing or non-HDF5 file, no ``data`` group or demos, demos whose
            arrays are missing, empty, differ in length or layout, NaN/inf values, a
            ``task`` that the file's env metadata contradicts, or an export whose env
            metadata names a task its features contradict (:func:`_check_recorded_task`).
    """
    path = Path(file)
    if fps is not None and fps <= 0:
        raise OptionError(f"{param('fps')} must be positive, got {fps}")
    out = Path(out_root)
    with _open_hdf5(path) as h5:
        data, demos, env_args, own = _import_source(h5, path, task)
        plan, masks = _import_plan(h5, data, demos, env_args, own, path, fps, task)
        if own:
            _check_recorded_task(path, env_args, plan.features)
        with atomic_output(out, overwrite=overwrite, kind=FOLDER, inputs=[path]) as tmp:
            _write_import(tmp, out, data, demos, plan, path, own, progress)
            meta = plan.project_meta if own else _foreign_meta(plan, path, env_args, masks)
            if meta is not None:
                (tmp / PROJECT_META).write_text(json.dumps(meta, indent=2))
    return out


def _import_source(h5: h5py.File, path: Path,
                   task: str | None) -> tuple[h5py.Group, list[str], dict, bool]:
    """``(data group, demo names, env_args, whether the file is our export)``, ``task`` checked."""
    data = h5.get("data")
    if not isinstance(data, h5py.Group):
        raise NdpError(f"{path} has no 'data' group: not a robomimic-style HDF5 file")
    demos = _demos(data, path)
    env_args = _env_args(data, path)
    lerobot = env_args.get("lerobot")
    own = isinstance(lerobot, dict) and lerobot.get("format") == FORMAT \
        and "lerobot_feature_paths" in data.attrs
    _check_task(path, task, env_args, own)
    return data, demos, env_args, own


def _import_plan(h5: h5py.File, data: h5py.Group, demos: list[str], env_args: dict, own: bool,
                 path: Path, fps: int | None,
                 task: str | None) -> tuple[_Plan, dict[str, list[int]]]:
    """``(plan, the foreign file's masks)``, every demo's layout checked against the plan."""
    masks: dict[str, list[int]] = {}
    if own:
        plan = _own_plan(env_args["lerobot"], fps)
    else:
        plan = _foreign_plan(data[demos[0]], env_args, path, fps, task)
        plan.splits, masks = _foreign_splits(h5, demos, path)
    for name in demos:  # every layout problem before the writer exists
        _demo_items(data[name], plan, path)
    return plan, masks


def _write_import(tmp: Path, out: Path, data: h5py.Group, demos: list[str], plan: _Plan,
                  path: Path, own: bool, progress: bool) -> None:
    """Write the dataset into ``tmp``; a failure stops the writer before ``tmp`` goes."""
    from ndp_il.data.writer import LeRobotWriter

    writer = LeRobotWriter.create(tmp, fps=plan.fps, features=plan.features,
                                  robot_type=plan.robot_type, repo_id=f"local/{out.name}")
    try:
        _write_demos(writer, data, demos, plan, path, own, progress)
    except BaseException:
        writer.abandon()  # nothing may write into tmp once atomic_output removes it
        raise


def _foreign_meta(plan: _Plan, path: Path, env_args: dict, masks: dict[str, list[int]]) -> dict:
    """The ``meta/ndp_il.json`` of an imported foreign file: its source and mapping."""
    meta = {"kind": "hdf5_import", "source": str(path), "layout": "robomimic",
            "env_args": env_args, "feature_sources": plan.sources,
            "task": plan.task, "fps": plan.fps}
    if plan.flattened:
        meta["flattened_shapes"] = plan.flattened
    if plan.skipped:
        meta["skipped"] = plan.skipped
    if masks:
        meta["masks"] = masks
        if plan.splits is None:
            meta["note"] = ("mask/train and mask/valid are not contiguous demo "
                            "ranges: info.json keeps the default split; the masks "
                            "above list episode indices")
    return meta


def _write_demos(writer: LeRobotWriter, data: h5py.Group, demos: list[str], plan: _Plan,
                 path: Path, own: bool, progress: bool) -> None:
    """Add every demo as an episode, set the splits and finalize the dataset."""
    if plan.chunk_settings:
        writer.meta.update_chunk_settings(**plan.chunk_settings)
    if plan.tasks_table:  # same task_index values as the exported dataset
        writer.meta.save_episode_tasks(plan.tasks_table)
    with warnings.catch_warnings(), progress_bar(total=len(demos), desc="importing demos",
                                                 unit="demo", disable=not progress) as bar:
        # lerobot's histogram of bool features warns that it converts them to uint8
        warnings.filterwarnings("ignore", message="Converting input from bool",
                                category=RuntimeWarning)
        for name in demos:
            frames, tasks = _read_demo(data[name], plan, path, foreign=not own)
            try:
                writer.add_episode(frames, tasks)
            except NdpError as err:
                raise NdpError(f"{path}: {name}: {err}") from None
            bar.update(1)
    if plan.splits:
        writer.set_splits(plan.splits)
    writer.finalize()
