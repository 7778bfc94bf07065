"""A fast LeRobot v3.0 dataset writer: whole episodes in bulk, same files as lerobot writes.

lerobot 0.4.4's ``add_frame`` + ``save_episode`` is slow per episode (a PNG file per image
frame, a row-by-row ``datasets.map`` in ``embed_images``, and an ``info.json`` +
``stats.json`` rewrite per episode; ``tools/bench_synth.py`` compares the two).
:class:`LeRobotWriter` takes an episode as numpy arrays and writes what ``save_episode`` would
have written, built from lerobot's own pieces:

- the metadata object (:class:`lerobot.datasets.lerobot_dataset.LeRobotDatasetMetadata`): its
  ``create``, task table, buffered episode-metadata parquet writer and ``info`` layout;
- the feature schema (``get_hf_features_from_features``) for the data parquet files;
- the statistics (``get_feature_stats``, ``sample_indices``, ``aggregate_stats``), applied to the
  same arrays, in the same dtypes and the same episode order as the stock path; vector
  features go through :func:`ndp_il.data.fast_stats.vector_stats`, a bit-identical, vectorised
  form of lerobot's ``get_feature_stats`` (tested against it).

Images are PNG-encoded in memory once per distinct frame (a static image repeated over an
episode is encoded once and stored once per row group thanks to parquet's dictionary encoding).
``info.json`` and ``stats.json`` are written at :meth:`LeRobotWriter.flush` and
:meth:`LeRobotWriter.finalize`; every flush closes the open parquet files so that the folder is
a complete, loadable dataset holding every episode added so far (what interrupt-safe
collection needs). :meth:`LeRobotWriter.open` continues an existing dataset in new files.

Write failures. ``info.json`` and ``stats.json`` are replaced atomically (a temporary sibling,
then ``os.replace``), so a full disk never truncates them; ``stats.json`` holds lerobot's
numbers with a fixed key order (features in ``info.json`` order, then :data:`STAT_ORDER`),
so equal datasets give equal bytes (lerobot's ``aggregate_stats`` iterates a set). When
writing fails (``ENOSPC`` or any other error while an episode or a flush is written) the
writer rolls the dataset back to its last successful flush (:meth:`LeRobotWriter.rollback`:
the parquet files written since are removed, ``info.json``, ``stats.json`` and
``meta/tasks.parquet`` are those of that flush) and raises :class:`DatasetWriteError`, which
says why and how many episodes the dataset still holds.

Per frame the data holds the user features plus lerobot's defaults: ``timestamp``
(``frame_index / fps``), ``frame_index``, ``episode_index``, ``index`` (global frame index) and
``task_index``.
"""

from __future__ import annotations

import copy
import io
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from lerobot.datasets.compute_stats import (
    RunningQuantileStats,
    _reshape_stats_by_axis,
    aggregate_stats,
    auto_downsample_height_width,
    get_feature_stats,
    sample_indices,
)
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.datasets.utils import (
    DEFAULT_FEATURES,
    flatten_dict,
    get_file_size_in_mb,
    get_hf_features_from_features,
    load_stats,
    serialize_dict,
    update_chunk_file_indices,
)
from PIL import Image

from ndp_il.atomic import describe_write_failure, replace_file, replace_text
from ndp_il.data.fast_stats import vector_stats
from ndp_il.data.reader import INFO_FILE, read_layout
from ndp_il.errors import NdpError

DEFAULT_REPO_ID = "local/ndp-il"
STATS_FILE = "meta/stats.json"
TASKS_FILE = "meta/tasks.parquet"
STAT_ORDER = ("min", "max", "mean", "std", "count")  # then the quantiles q01, q10, ...


def _episodes(n: int) -> str:
    return f"{n} episode{'' if n == 1 else 's'}"


class DatasetWriteError(NdpError):
    """Writing a dataset failed; it was rolled back to its last successful flush.

    Attributes:
        reason: Why, e.g. ``"No space left on device"``.
        kept: Episodes the dataset on disk holds now (None: unknown, the writer process died).
        root: The dataset folder.
        rollback_problem: Why the rollback itself failed (None: it succeeded).
    """

    def __init__(self, reason: str, kept: int | None, root: str | Path,
                 rollback_problem: str | None = None) -> None:
        self.reason, self.kept, self.root = reason, kept, Path(root)
        self.rollback_problem = rollback_problem
        message = f"writing the dataset failed ({reason})"
        if kept is not None:
            message += f"; {_episodes(kept)} kept in {root}"
        if rollback_problem:
            message += f"; rolling back failed too ({rollback_problem})"
        super().__init__(message)


def ordered_stats(stats: Mapping[str, Mapping], features: Mapping[str, dict]) -> dict:
    """``stats`` with a fixed key order: features in ``features`` order, stats in STAT_ORDER.

    Quantiles (``qNN``) follow in increasing order, any other names sorted; features missing
    from ``features`` come last, sorted.
    """
    def stat_key(name: str) -> tuple:
        if name in STAT_ORDER:
            return (0, STAT_ORDER.index(name), "")
        if name[:1] == "q" and name[1:].isdigit():
            return (1, int(name[1:]), "")
        return (2, 0, name)

    names = [k for k in features if k in stats] + sorted(k for k in stats if k not in features)
    return {name: {key: stats[name][key] for key in sorted(stats[name], key=stat_key)}
            for name in names}


def _json_text(data: Mapping) -> str:
    """JSON as lerobot's ``write_json`` writes it."""
    return json.dumps(data, indent=4, ensure_ascii=False)


def _same_text(path: Path, text: str) -> bool:
    try:
        return path.read_text(encoding="utf-8") == text
    except (OSError, UnicodeDecodeError):
        return False


@dataclass(frozen=True)
class _Checkpoint:
    """The writer's state at its last successful flush (what :meth:`rollback` restores)."""

    info: dict
    stats: dict | None
    tasks: object  # a pandas DataFrame, or None before the first task
    episodes: object  # lerobot's ``meta.episodes`` then
    chunk_file: tuple[int, int]
    file_has_data: bool
    files: frozenset[Path]  # data and episode-metadata parquet files on disk then


def _png_bytes(image: np.ndarray) -> bytes:
    """Lossless PNG of an ``(H, W, C)`` uint8 image (what lerobot's image writer stores)."""
    buffer = io.BytesIO()
    Image.fromarray(image.squeeze(-1) if image.shape[-1] == 1 else image).save(
        buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def _image_column(frames: np.ndarray) -> pa.Array:
    """``{bytes, path}`` structs as ``datasets.Image`` stores them; repeated frames share bytes."""
    flat = frames.reshape(len(frames), -1)
    new_image = np.ones(len(frames), dtype=bool)
    new_image[1:] = (flat[1:] != flat[:-1]).any(axis=1)
    blobs, current = [], b""
    for frame, is_new in zip(frames, new_image, strict=True):
        if is_new:
            current = _png_bytes(frame)
        blobs.append(current)
    paths = [f"frame-{i:06d}.png" for i in range(len(frames))]
    return pa.StructArray.from_arrays([pa.array(blobs, pa.binary()), pa.array(paths, pa.string())],
                                      names=["bytes", "path"])


def _vector_column(values: np.ndarray, arrow_type: pa.DataType) -> pa.Array:
    if pa.types.is_fixed_size_list(arrow_type):
        flat = pa.array(np.ascontiguousarray(values).reshape(-1), arrow_type.value_type)
        return pa.FixedSizeListArray.from_arrays(flat, arrow_type.list_size)
    if pa.types.is_list(arrow_type):
        flat = pa.array(np.ascontiguousarray(values).reshape(-1), arrow_type.value_type)
        offsets = pa.array(np.arange(0, values.size + 1, values.shape[1], dtype=np.int32))
        return pa.ListArray.from_arrays(offsets, flat)
    return pa.array(values.reshape(-1), arrow_type)


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats of ``(n, H, W, C)`` uint8 frames exactly as lerobot computes them.

    lerobot samples frames with ``sample_indices``, reads them channel-first as uint8, may
    downsample large ones, reduces over ``(0, 2, 3)`` with its ``RunningQuantileStats`` and
    divides by 255. When every sampled frame is the same image (a static observation), the
    statistics of ``K`` copies are those of one copy with ``K`` times the histogram counts: the
    sums of uint8 values are exact integers in float64, so mean, std and the histogram
    quantiles come out bit-identical at a hundredth of the cost.
    """
    sampled = np.ascontiguousarray(frames[sample_indices(len(frames))].transpose(0, 3, 1, 2))
    sampled = np.stack([auto_downsample_height_width(img) for img in sampled])
    if len(sampled) >= 2 and (sampled == sampled[:1]).all():
        copies = len(sampled)
        running = RunningQuantileStats()
        running.update(sampled[0].transpose(1, 2, 0).reshape(-1, sampled.shape[1]))
        running._histograms = [hist * copies for hist in running._histograms]
        running._count *= copies
        stats = running.get_statistics()
        stats["count"] = np.array([copies])
        stats = _reshape_stats_by_axis(stats, (0, 2, 3), True, sampled.shape)
    else:
        stats = get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in stats.items()}


class LeRobotWriter:
    """Write episodes into a LeRobot v3.0 dataset in bulk.

    Use :meth:`create` for a new dataset or :meth:`open` to continue one, then
    :meth:`add_episode` per episode, :meth:`flush` whenever the dataset on disk should be
    complete, and :meth:`finalize` (or the context manager) at the end.
    """

    def __init__(self, meta: LeRobotDatasetMetadata):
        self.meta = meta
        self.root = Path(meta.root)
        self.features = meta.features
        self.hf_features = get_hf_features_from_features(self.features)
        self.schema = self.hf_features.arrow_schema
        self.user_keys = [k for k in self.features if k not in DEFAULT_FEATURES]
        self.image_keys = [k for k, ft in self.features.items() if ft["dtype"] == "image"]
        unsupported = [k for k, ft in self.features.items() if ft["dtype"] == "video"]
        if unsupported:
            raise NdpError(f"LeRobotWriter does not encode video features: {unsupported}")
        self._writer: pq.ParquetWriter | None = None
        self._chunk_file = (0, 0)  # data file the next episode goes to
        self._file_has_data = False
        self._file_start_frame = 0
        self._stats_dirty = False
        if meta.total_episodes > 0:  # continuing: new data files after the last one
            last = meta.episodes[-1]
            self._chunk_file = (last["data/chunk_index"], last["data/file_index"])
            self._file_has_data = True
        self._flushed = self._checkpoint()

    # ----------------------------------------------------------------------------- creation
    @classmethod
    def create(cls, root: str | Path, *, fps: int, features: Mapping[str, dict],
               robot_type: str | None = None, repo_id: str = DEFAULT_REPO_ID,
               metadata_buffer_size: int = 100) -> LeRobotWriter:
        """Create a new dataset at ``root`` (which must not exist) with lerobot's metadata."""
        if Path(root).exists():
            raise NdpError(f"dataset root {root} already exists")
        meta = LeRobotDatasetMetadata.create(repo_id=repo_id, fps=fps, features=dict(features),
                                             robot_type=robot_type, root=root, use_videos=False,
                                             metadata_buffer_size=metadata_buffer_size)
        return cls(meta)

    @classmethod
    def open(cls, root: str | Path, repo_id: str = DEFAULT_REPO_ID,
             metadata_buffer_size: int = 100) -> LeRobotWriter:
        """Continue an existing dataset: new episodes go to new parquet files.

        Raises:
            NdpError: If ``root`` is not a readable dataset with at least one episode (lerobot
                would look for it on the Hugging Face Hub).
        """
        read_layout(root)
        meta = LeRobotDatasetMetadata(repo_id, root=root, metadata_buffer_size=metadata_buffer_size)
        meta.stats = load_stats(Path(root))
        return cls(meta)

    # ------------------------------------------------------------------------ checkpoints
    @property
    def flushed_episodes(self) -> int:
        """Episodes in the dataset as of the last successful flush."""
        return int(self._flushed.info["total_episodes"])

    def _parquet_files(self) -> set[Path]:
        return {*self.root.glob("data/*/*.parquet"), *self.root.glob("meta/episodes/*/*.parquet")}

    def _checkpoint(self) -> _Checkpoint:
        meta = self.meta
        return _Checkpoint(info=copy.deepcopy(meta.info), stats=copy.deepcopy(meta.stats),
                           tasks=None if meta.tasks is None else meta.tasks.copy(),
                           episodes=meta.episodes, chunk_file=self._chunk_file,
                           file_has_data=self._file_has_data,
                           files=frozenset(self._parquet_files()))

    def _failed(self, exc: BaseException) -> DatasetWriteError:
        """Roll back after ``exc`` and describe both for the caller."""
        problem = None
        try:
            self.rollback()
        except NdpError as err:
            problem = str(err)
        return DatasetWriteError(describe_write_failure(exc), self.flushed_episodes, self.root,
                                 problem)

    def rollback(self) -> int:
        """Return the dataset, on disk and in this writer, to its last successful flush.

        Open parquet files are abandoned, the data and episode-metadata parquet files created
        since that flush are removed, and ``info.json``, ``stats.json`` and
        ``meta/tasks.parquet`` are put back as they were (rewritten only where they differ).
        Episodes added since are lost; the writer can go on adding episodes.

        Returns:
            The number of episodes the dataset holds.

        Raises:
            NdpError: If a file could not be removed or restored (the first such problem).
        """
        meta, state = self.meta, self._flushed
        problems: list[str] = []
        meta.metadata_buffer = []
        for writer in (self._writer, meta.writer):
            if writer is not None:
                try:
                    writer.close()
                except Exception:  # noqa: BLE001, S110 - its file is removed below
                    pass
        self._writer, meta.writer = None, None
        for path in sorted(self._parquet_files() - state.files):
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError as err:
                problems.append(f"cannot remove {path}: {describe_write_failure(err)}")
        wanted = {INFO_FILE: _json_text(state.info)}
        if state.stats is not None:
            wanted[STATS_FILE] = _json_text(ordered_stats(serialize_dict(state.stats),
                                                          state.info["features"]))
        for name, text in wanted.items():
            if not _same_text(self.root / name, text):
                try:
                    replace_text(self.root / name, text)
                except OSError as err:
                    problems.append(f"cannot restore {name}: {describe_write_failure(err)}")
        restore_tasks = meta.tasks is not None and (state.tasks is None
                                                     or len(meta.tasks) != len(state.tasks))
        unwanted = ([STATS_FILE] if state.stats is None else []) + \
            ([TASKS_FILE] if state.tasks is None else [])
        for name in unwanted:
            try:
                (self.root / name).unlink(missing_ok=True)
            except OSError as err:
                problems.append(f"cannot remove {name}: {describe_write_failure(err)}")
        if restore_tasks and state.tasks is not None:
            try:
                replace_file(self.root / TASKS_FILE, state.tasks.to_parquet)
            except OSError as err:
                problems.append(f"cannot restore {TASKS_FILE}: {describe_write_failure(err)}")
        meta.info = copy.deepcopy(state.info)
        meta.stats = copy.deepcopy(state.stats)
        meta.tasks = None if state.tasks is None else state.tasks.copy()
        meta.episodes, meta.latest_episode = state.episodes, None
        self.features = meta.features
        self._chunk_file, self._file_has_data = state.chunk_file, state.file_has_data
        self._stats_dirty = False
        if problems:
            raise NdpError(f"rolling back {self.root} failed: {problems[0]}")
        return self.flushed_episodes

    # ------------------------------------------------------------------------------ writing
    def check_episode(self, frames: Mapping[str, np.ndarray]) -> int:
        """Validate one episode against the features; return its length (NdpError if bad)."""
        missing = set(self.user_keys) - set(frames)
        extra = set(frames) - set(self.user_keys)
        if missing or extra:
            raise NdpError(f"episode features do not match the dataset: missing {sorted(missing)},"
                           f" unexpected {sorted(extra)}")
        lengths = {key: len(frames[key]) for key in self.user_keys}
        length = next(iter(lengths.values()))
        if any(n != length for n in lengths.values()) or length == 0:
            raise NdpError(f"episode features must have the same, non-zero length: {lengths}")
        for key in self.user_keys:
            ft, value = self.features[key], frames[key]
            dtype = "uint8" if ft["dtype"] == "image" else ft["dtype"]
            shape = tuple(ft["shape"])
            if ft["dtype"] != "string" and (value.dtype != np.dtype(dtype)
                                             or tuple(value.shape[1:]) != shape):
                raise NdpError(f"feature {key!r} must be {dtype} {shape} per frame, got "
                               f"{value.dtype} {tuple(value.shape[1:])}")
            if ft["dtype"] != "image" and np.issubdtype(value.dtype, np.floating) \
                    and not np.isfinite(value).all():
                raise NdpError(f"feature {key!r} contains NaN or inf")
        return length

    def _open_data_file(self, num_frames: int) -> tuple[int, int]:
        """The data file for the next episode, rolled over at ``data_files_size_in_mb``."""
        if self._writer is not None:
            frames_in_file = self.meta.total_frames - self._file_start_frame
            size = get_file_size_in_mb(Path(self._writer.where))
            per_frame = size / frames_in_file if frames_in_file else 0.0
            if size + per_frame * num_frames >= self.meta.data_files_size_in_mb:
                self._close_data_file()
        if self._writer is None:
            if self._file_has_data:  # never append to a closed file: start the next one
                self._chunk_file = update_chunk_file_indices(*self._chunk_file,
                                                             self.meta.chunks_size)
            chunk_idx, file_idx = self._chunk_file
            path = self.root / self.meta.data_path.format(chunk_index=chunk_idx,
                                                          file_index=file_idx)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, schema=self.schema, compression="snappy",
                                            use_dictionary=True)
            self._file_has_data = True
            self._file_start_frame = self.meta.total_frames
        return self._chunk_file

    def _close_data_file(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _close_episodes_file(self) -> None:
        """Close lerobot's episodes-metadata file so that the next episode starts a new one."""
        meta = self.meta
        latest = meta.latest_episode
        meta._close_writer()
        if latest is not None:
            # lerobot's "resuming" branch reads the last episode from ``meta.episodes``
            meta.episodes = [{
                "meta/episodes/chunk_index": latest["meta/episodes/chunk_index"][0],
                "meta/episodes/file_index": latest["meta/episodes/file_index"][0],
                "dataset_to_index": latest["dataset_to_index"][0],
            }]
            meta.latest_episode = None

    def add_episode(self, frames: Mapping[str, np.ndarray], task: str | list[str]) -> int:
        """Append one episode and return its index.

        Args:
            frames: one array per user feature, frames along axis 0 (images ``(n, H, W, C)``
                uint8), dtypes and per-frame shapes exactly as declared in the features.
            task: the episode's task string, or one per frame.

        Returns:
            The new episode's ``episode_index``.
        """
        length = self.check_episode(frames)
        tasks = [task] * length if isinstance(task, str) else list(task)
        if len(tasks) != length:
            raise NdpError(f"got {len(tasks)} task strings for {length} frames")
        try:
            return self._write_episode(frames, tasks, length)
        except Exception as exc:  # noqa: BLE001 - rolled back and reported as one error
            raise self._failed(exc) from exc

    def _write_episode(self, frames: Mapping[str, np.ndarray], tasks: list[str],
                       length: int) -> int:
        episode_index = self.meta.total_episodes
        start = self.meta.total_frames
        episode_tasks = list(dict.fromkeys(tasks))
        self.meta.save_episode_tasks([t for t in episode_tasks
                                      if self.meta.tasks is None or t not in self.meta.tasks.index])
        lookup = {t: self.meta.get_task_index(t) for t in episode_tasks}

        # the columns save_episode builds, in its dtypes (stats depend on them)
        frame_index = np.arange(length, dtype=np.int64)
        columns: dict[str, np.ndarray] = {key: frames[key] for key in self.user_keys}
        columns["timestamp"] = frame_index / self.meta.fps
        columns["frame_index"] = frame_index
        columns["episode_index"] = np.full(length, episode_index, dtype=np.int64)
        columns["index"] = np.arange(start, start + length, dtype=np.int64)
        columns["task_index"] = np.array([lookup[t] for t in tasks], dtype=np.int64)

        episode_stats = {}
        for key, value in columns.items():
            if self.features[key]["dtype"] == "string":
                continue
            if key in self.image_keys:
                episode_stats[key] = image_stats(value)
            else:
                episode_stats[key] = vector_stats(value)

        arrays = []
        for field in self.schema:
            value = columns[field.name]
            if field.name in self.image_keys:
                arrays.append(_image_column(value))
            else:
                arrays.append(_vector_column(value.astype(self.features[field.name]["dtype"],
                                                          copy=False), field.type))
        table = pa.Table.from_arrays(arrays, schema=self.schema)

        chunk_idx, file_idx = self._open_data_file(length)
        self._writer.write_table(table)

        episode_meta = {
            "episode_index": episode_index,
            "tasks": episode_tasks,
            "length": length,
            "data/chunk_index": chunk_idx,
            "data/file_index": file_idx,
            "dataset_from_index": start,
            "dataset_to_index": start + length,
        }
        episode_meta.update(flatten_dict({"stats": episode_stats}))
        self.meta._save_episode_metadata(episode_meta)  # lerobot's buffered episodes writer

        info = self.meta.info
        info["total_episodes"] += 1
        info["total_frames"] += length
        info["total_tasks"] = len(self.meta.tasks)
        info["splits"] = {"train": f"0:{info['total_episodes']}"}
        self.meta.stats = (episode_stats if self.meta.stats is None
                           else aggregate_stats([self.meta.stats, episode_stats]))
        self._stats_dirty = True
        return episode_index

    def set_splits(self, splits: Mapping[str, str]) -> None:
        """Record named episode ranges in ``info.json``, e.g. ``{"train": "0:10"}``."""
        self.meta.info["splits"] = dict(splits)

    def flush(self) -> None:
        """Close the open parquet files and write ``info.json``/``stats.json``: loadable now.

        Raises:
            DatasetWriteError: Writing failed; the dataset was rolled back to the last flush.
        """
        try:
            self._close_data_file()
            self._close_episodes_file()
            if self.meta.stats is not None and self._stats_dirty:
                replace_text(self.root / STATS_FILE, _json_text(
                    ordered_stats(serialize_dict(self.meta.stats), self.features)))
            if self.meta.info != self._flushed.info:  # info.json last: it commits the totals
                replace_text(self.root / INFO_FILE, _json_text(self.meta.info))
        except Exception as exc:  # noqa: BLE001 - rolled back and reported as one error
            raise self._failed(exc) from exc
        self._stats_dirty = False
        self._flushed = self._checkpoint()

    def finalize(self) -> None:
        """Flush; the dataset is complete (parquet footers written)."""
        self.flush()

    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.finalize()
