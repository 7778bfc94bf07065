"""A fast LeRobot v3.0 dataset writer: whole episodes in bulk, same files as lerobot writes.

lerobot 0.4.4's ``add_frame`` + ``save_episode`` is slow per episode (a PNG file per image
frame, a row-by-row ``datasets.map`` in ``embed_images``, and an ``info.json`` +
``stats.json`` rewrite per episode; ``tools/bench_synth.py`` compares the two).
:class:`LeRobotWriter` takes an episode as numpy arrays and writes what ``save_episode`` would
have written, built from lerobot's own pieces:

- the metadata object (:class:`lerobot.datasets.lerobot_dataset.LeRobotDatasetMetadata`): its
  ``create``, task table, buffered episode-metadata parquet writer, ``info`` layout and
  ``update_video_info``;
- the feature schema (``get_hf_features_from_features``) for the data parquet files;
- the statistics of non-image features (``get_feature_stats``, ``sample_indices``,
  ``aggregate_stats``), applied to the same arrays, in the same dtypes and the same episode
  order as the stock path; vector features go through
  :func:`ndp_il.data.fast_stats.vector_stats`, a bit-identical, vectorised form of lerobot's
  ``get_feature_stats`` (tested against it);
- for ``video`` features, lerobot's encoder settings and file joining
  (:mod:`ndp_il.data.video`).

Image statistics deliberately differ from lerobot 0.4.4's. Its running statistics square
uint8 pixels in uint8 (``batch**2`` wraps around at 256), so an image's ``std`` comes out
orders of magnitude too small (``docs/benchmarks.md``), and a quantile falling in the lowest
histogram bin comes out as that bin's lower edge ``-1e-10 / 255`` (below 0): normalising with
those numbers would blow image inputs up.
:func:`image_stats` takes the same frames lerobot would (``sample_indices``,
``auto_downsample_height_width``) and computes min, max, mean, std and the quantiles exactly,
in float64, from per-channel counts of the 256 pixel values (quantiles with numpy's default
linear interpolation), divided by 255 as lerobot does; ``count`` is the number of sampled
frames, as in lerobot. This holds for ``image`` and ``video`` features alike (video
statistics come from the frames given, before encoding, as lerobot's come from its PNG
frames). Over episodes, lerobot's ``aggregate_stats`` combines them (mean and std exactly,
quantiles as the count-weighted mean of the episodes' quantiles).

Images (``dtype: image``) are PNG-encoded in memory once per distinct frame (a static image
repeated over an episode is encoded once and stored once per row group thanks to parquet's
dictionary encoding). Video features (``dtype: video``) are encoded per episode into a
temporary MP4 in a hidden folder of the dataset (``.video-parts-*``); at the next flush (or
when a file reaches ``video_files_size_in_mb``) the waiting episodes are joined into the next
``videos/<key>/chunk-XXX/file-XXX.mp4`` and the episode table gets lerobot's
``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp`` and ``to_timestamp``.
Like the data files, a video file closed at a flush is never appended to again: the next
episodes go to the next file (so a rollback only ever removes files).

``info.json`` and ``stats.json`` are written at :meth:`LeRobotWriter.flush` and
:meth:`LeRobotWriter.finalize`; every flush closes the open parquet and video files so that
the folder is a complete, loadable dataset holding every episode added so far (what
interrupt-safe collection needs). :meth:`LeRobotWriter.open` continues an existing dataset in
new files.

Write failures. ``info.json`` and ``stats.json`` are replaced atomically (a temporary sibling,
then ``os.replace``), so a full disk never truncates them; ``stats.json`` holds the numbers
with a fixed key order (features in ``info.json`` order, then :data:`STAT_ORDER`), so equal
datasets give equal bytes (lerobot's ``aggregate_stats`` iterates a set). When writing fails
(``ENOSPC`` or any other error while an episode or a flush is written) the writer rolls the
dataset back to its last successful flush (:meth:`LeRobotWriter.rollback`: the parquet and
video files written since are removed, ``info.json``, ``stats.json`` and
``meta/tasks.parquet`` are those of that flush) and raises :class:`DatasetWriteError`, which
says why and how many episodes the dataset still holds.

Per frame the data holds the user features plus lerobot's defaults: ``timestamp``
(``frame_index / fps``), ``frame_index``, ``episode_index``, ``index`` (global frame index) and
``task_index``.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    aggregate_stats,
    auto_downsample_height_width,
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

from ndp_il.core.atomic import describe_write_failure, replace_file, replace_text
from ndp_il.core.errors import NdpError
from ndp_il.data.fast_stats import vector_stats
from ndp_il.data.reader import INFO_FILE, read_layout
from ndp_il.data.video import check_video_feature, encode_frames, join_videos, video_duration_s

DEFAULT_REPO_ID = "local/ndp-il"
STATS_FILE = "meta/stats.json"
TASKS_FILE = "meta/tasks.parquet"
VIDEO_PARTS_PREFIX = ".video-parts-"  # hidden folder of episode MP4s waiting for a flush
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
    files: frozenset[Path]  # data, episode-metadata and video files on disk then
    videos: dict  # video key -> (chunk_file, taken) of its video file then


@dataclass
class _VideoFile:
    """The video file of one video feature that the next episodes go to."""

    chunk_file: tuple[int, int]  # its chunk and file index
    taken: bool  # a file with that index is on disk (closed): the next episode starts anew
    parts: list[Path] = dataclass_field(default_factory=list)  # episode MP4s waiting to be joined
    duration_s: float = 0.0  # to_timestamp of its last episode
    size_mb: float = 0.0  # the parts' size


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


def channel_counts(images: np.ndarray) -> np.ndarray:
    """``(C, 256)`` int64 counts of every pixel value per channel of ``(k, C, H, W)`` uint8."""
    return np.stack([np.bincount(images[:, c].reshape(-1), minlength=256)
                     for c in range(images.shape[1])]).astype(np.int64)


def counts_stats(counts: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Exact per-channel statistics in ``[0, 1]`` of pixels given as value counts.

    Args:
        counts: ``(C, 256)`` how many pixels of each channel have each uint8 value.
        frames: the number of frames counted (lerobot's ``count``).

    Returns:
        lerobot's stats layout: ``min, max, mean, std, count, q01 .. q99``, every array but
        ``count`` of shape ``(C, 1, 1)``, values ``v / 255``; quantiles with numpy's default
        (linear) interpolation between the sorted pixel values, std the population std.
    """
    values = np.arange(256, dtype=np.float64) / 255.0
    total = counts.sum(axis=1)  # pixels per channel
    mean = counts @ values / total
    var = (counts * (values[None, :] - mean[:, None]) ** 2).sum(axis=1) / total
    present = counts > 0
    cumsum = np.cumsum(counts, axis=1)  # cumsum[c, v]: pixels with value <= v

    def sorted_value(rank: np.ndarray) -> np.ndarray:  # value of the rank-th smallest pixel
        return values[np.array([np.searchsorted(row, r, side="right")
                                for row, r in zip(cumsum, rank, strict=True)])]

    stats = {"min": values[np.argmax(present, axis=1)],
             "max": values[255 - np.argmax(present[:, ::-1], axis=1)],
             "mean": mean, "std": np.sqrt(var), "count": np.array([frames])}
    for q in DEFAULT_QUANTILES:
        position = (total - 1) * q
        below = np.floor(position).astype(np.int64)
        low = sorted_value(below)
        high = sorted_value(np.minimum(below + 1, total - 1))
        stats[f"q{int(q * 100):02d}"] = low + (high - low) * (position - below)
    return {k: v if k == "count" else v.reshape(-1, 1, 1) for k, v in stats.items()}


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of ``(n, H, W, C)`` uint8 frames, exact, in ``[0, 1]``.

    The frames are those lerobot would use (``sample_indices``: every frame of an episode up
    to 100 frames, ~``n ** 0.75`` evenly spaced ones beyond; large frames subsampled by
    ``auto_downsample_height_width``); the numbers are exact (:func:`counts_stats`), not
    lerobot 0.4.4's overflowed ones (see the module doc). A static image (every sampled frame
    the same) is counted once and its counts multiplied.
    """
    sampled = np.stack([auto_downsample_height_width(frame.transpose(2, 0, 1))
                        for frame in frames[sample_indices(len(frames))]])  # (k, C, h, w)
    if len(sampled) >= 2 and (sampled == sampled[:1]).all():
        counts = channel_counts(sampled[:1]) * len(sampled)
    else:
        counts = channel_counts(sampled)
    return counts_stats(counts, len(sampled))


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
        self.video_keys = [k for k, ft in self.features.items() if ft["dtype"] == "video"]
        for key in self.video_keys:
            check_video_feature(key, self.features[key])
        self._writer: pq.ParquetWriter | None = None
        self._chunk_file = (0, 0)  # data file the next episode goes to
        self._file_has_data = False
        self._file_start_frame = 0
        self._stats_dirty = False
        self._videos = {key: _VideoFile((0, 0), False) for key in self.video_keys}
        self._parts_dir: Path | None = None
        if meta.total_episodes > 0:  # continuing: new data and video files after the last
            last = meta.episodes[-1]
            self._chunk_file = (last["data/chunk_index"], last["data/file_index"])
            self._file_has_data = True
            for key in self.video_keys:
                self._videos[key] = _VideoFile((int(last[f"videos/{key}/chunk_index"]),
                                                int(last[f"videos/{key}/file_index"])), True)
        self._flushed = self._checkpoint()

    # ----------------------------------------------------------------------------- creation
    @classmethod
    def create(cls, root: str | Path, *, fps: int, features: Mapping[str, dict],
               robot_type: str | None = None, repo_id: str = DEFAULT_REPO_ID,
               metadata_buffer_size: int = 100) -> LeRobotWriter:
        """Create a new dataset at ``root`` (which must not exist) with lerobot's metadata.

        Video features (``dtype: video``, ``(H, W, 3)`` with both sides >= 32 px) are encoded
        to MP4 files (``info.json`` then has lerobot's ``video_path``).
        """
        if Path(root).exists():
            raise NdpError(f"dataset root {root} already exists")
        videos = [k for k, ft in features.items() if ft.get("dtype") == "video"]
        for key in videos:
            check_video_feature(key, features[key])
        meta = LeRobotDatasetMetadata.create(repo_id=repo_id, fps=fps, features=dict(features),
                                             robot_type=robot_type, root=root,
                                             use_videos=bool(videos),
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

    def _owned_files(self) -> set[Path]:
        return {*self.root.glob("data/*/*.parquet"), *self.root.glob("meta/episodes/*/*.parquet"),
                *self.root.glob("videos/*/chunk-*/file-*.mp4")}

    def _checkpoint(self) -> _Checkpoint:
        meta = self.meta
        return _Checkpoint(info=copy.deepcopy(meta.info), stats=copy.deepcopy(meta.stats),
                           tasks=None if meta.tasks is None else meta.tasks.copy(),
                           episodes=meta.episodes, chunk_file=self._chunk_file,
                           file_has_data=self._file_has_data,
                           files=frozenset(self._owned_files()),
                           videos={k: (v.chunk_file, v.taken) for k, v in self._videos.items()})

    def _failed(self, exc: BaseException) -> DatasetWriteError:
        """Roll back after ``exc`` and describe both for the caller."""
        problem = None
        try:
            self.rollback()
        except NdpError as err:
            problem = str(err)
        return DatasetWriteError(describe_write_failure(exc), self.flushed_episodes, self.root,
                                 problem)

    def abandon(self) -> None:
        """Stop writing for good, before the dataset's (temporary) folder is removed.

        lerobot's ``LeRobotDatasetMetadata`` writes its buffered episode rows when it is
        garbage collected (and pyarrow closes an open parquet writer then): after a failed
        write inside :func:`ndp_il.core.atomic.atomic_output` that came after the temporary folder
        had been removed, and recreated it. :meth:`rollback` closes the open parquet writers
        and empties the buffer first; a problem in it does not hide the error being raised.
        """
        with contextlib.suppress(Exception):
            self.rollback()

    def rollback(self) -> int:
        """Return the dataset, on disk and in this writer, to its last successful flush.

        Open parquet files are abandoned, the data and episode-metadata parquet files and the
        video files created since that flush are removed (and the episode videos waiting to be
        joined), and ``info.json``, ``stats.json`` and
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
        try:
            self._drop_parts()
        except OSError as err:
            problems.append(f"cannot remove {self._parts_dir}: {describe_write_failure(err)}")
        for path in sorted(self._owned_files() - state.files):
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
        self._videos = {k: _VideoFile(*v) for k, v in state.videos.items()}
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
            dtype = "uint8" if ft["dtype"] in ("image", "video") else ft["dtype"]
            shape = tuple(ft["shape"])
            if ft["dtype"] != "string" and (value.dtype != np.dtype(dtype)
                                             or tuple(value.shape[1:]) != shape):
                raise NdpError(f"feature {key!r} must be {dtype} {shape} per frame, got "
                               f"{value.dtype} {tuple(value.shape[1:])}")
            if ft["dtype"] not in ("image", "video") and np.issubdtype(value.dtype, np.floating) \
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

    # ------------------------------------------------------------------------------- videos
    def _parts(self) -> Path:
        """The hidden folder of episode MP4s waiting to be joined (made when first needed)."""
        if self._parts_dir is None or not self._parts_dir.is_dir():
            self._parts_dir = Path(tempfile.mkdtemp(prefix=VIDEO_PARTS_PREFIX, dir=self.root))
        return self._parts_dir

    def _drop_parts(self) -> None:
        """Forget the waiting episode MP4s and remove their folder."""
        for state in self._videos.values():
            state.parts = []
        if self._parts_dir is not None:
            if self._parts_dir.exists():
                shutil.rmtree(self._parts_dir)
            self._parts_dir = None

    def _video_path(self, key: str, chunk_file: tuple[int, int]) -> Path:
        return self.root / self.meta.video_path.format(video_key=key, chunk_index=chunk_file[0],
                                                       file_index=chunk_file[1])

    def _add_video(self, key: str, frames: np.ndarray, episode_index: int) -> dict:
        """Encode one episode of ``key``; return its ``videos/<key>/...`` episode metadata.

        The file rule is lerobot's ``_save_episode_video``: an episode joins the open file
        unless that would reach ``video_files_size_in_mb``; a file closed at a flush is never
        appended to (the episode starts the next file).
        """
        state = self._videos[key]
        part = self._parts() / f"{key}-{episode_index:06d}.mp4"
        encode_frames(frames, part, self.meta.fps)
        size_mb, duration = get_file_size_in_mb(part), video_duration_s(part)
        if state.parts and state.size_mb + size_mb >= self.meta.video_files_size_in_mb:
            self._close_video(key)
        if not state.parts:
            if state.taken:
                state.chunk_file = update_chunk_file_indices(*state.chunk_file,
                                                             self.meta.chunks_size)
                state.taken = False
            state.duration_s, state.size_mb = 0.0, 0.0
        start = state.duration_s
        state.parts.append(part)
        state.duration_s, state.size_mb = start + duration, state.size_mb + size_mb
        return {f"videos/{key}/chunk_index": state.chunk_file[0],
                f"videos/{key}/file_index": state.chunk_file[1],
                f"videos/{key}/from_timestamp": start,
                f"videos/{key}/to_timestamp": start + duration}

    def _close_video(self, key: str) -> None:
        """Join the waiting episodes of ``key`` into their video file (a new file)."""
        state = self._videos[key]
        if not state.parts:
            return
        path = self._video_path(key, state.chunk_file)
        if path.exists():
            raise NdpError(f"{path} exists already: the video files do not match the episodes")
        path.parent.mkdir(parents=True, exist_ok=True)
        if len(state.parts) == 1:
            os.replace(state.parts[0], path)
        else:
            joined = self._parts() / f"{key}-joined.mp4"
            join_videos(state.parts, joined)
            os.replace(joined, path)
            for part in state.parts:
                part.unlink()
        state.parts, state.taken = [], True
        if not self.features[key].get("info"):  # lerobot's: read from chunk 0, file 0
            self.meta.update_video_info(key)

    # ------------------------------------------------------------------------------ writing
    def add_episode(self, frames: Mapping[str, np.ndarray], task: str | list[str]) -> int:
        """Append one episode and return its index.

        Args:
            frames: one array per user feature, frames along axis 0 (images and videos
                ``(n, H, W, C)`` uint8), dtypes and per-frame shapes exactly as declared in the
                features.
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
            if key in self.image_keys or key in self.video_keys:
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

        videos = {}
        for key in self.video_keys:
            videos.update(self._add_video(key, frames[key], episode_index))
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
            **videos,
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
        """Close the open parquet and video files, write ``info.json``/``stats.json``.

        The dataset on disk is then complete and loadable.

        Raises:
            DatasetWriteError: Writing failed; the dataset was rolled back to the last flush.
        """
        try:
            for key in self.video_keys:
                self._close_video(key)
            self._drop_parts()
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


def drop_unfinished_files(root: Path) -> list[Path]:
    """Remove the files an interrupted write left after the dataset's last flush.

    ``info.json`` is written last at a flush: data, episode-metadata and video files beyond
    the episodes it counts (a process killed while writing in-process, or mid-flush) are
    removed, so that the dataset is the one of that flush, and so are the writer's folders of
    episode videos waiting to be joined. Nothing is removed when the files before that point
    do not add up (:func:`ndp_il.data.validate.validate_dataset` then names the problem).
    Collection calls it before resuming and after a failed write.

    Returns:
        The removed files.
    """
    try:
        info = json.loads((root / INFO_FILE).read_text())
        total, data_path = int(info["total_episodes"]), str(info["data_path"])
        video_keys = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
        video_path = str(info["video_path"]) if video_keys else ""
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return []
    parts = sorted(root.glob(f"{VIDEO_PARTS_PREFIX}*"))
    for folder in parts:
        shutil.rmtree(folder, ignore_errors=True)
    episode_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    rows, kept = 0, []
    for path in episode_files:
        if rows >= total:
            break
        try:
            rows += pq.read_metadata(path).num_rows
        except (pa.ArrowException, OSError):
            return parts
        kept.append(path)
    if rows != total:
        return parts
    referenced = set()
    videos: dict[str, set[Path]] = {key: set() for key in video_keys}
    for path in kept:
        try:
            table = pq.read_table(path, columns=["data/chunk_index", "data/file_index", *(
                f"videos/{key}/{name}" for key in video_keys
                for name in ("chunk_index", "file_index"))])
            referenced |= {root / data_path.format(chunk_index=int(c), file_index=int(f))
                           for c, f in zip(table["data/chunk_index"].to_pylist(),
                                           table["data/file_index"].to_pylist(), strict=True)}
            for key in video_keys:
                videos[key] |= {root / video_path.format(video_key=key, chunk_index=int(c),
                                                         file_index=int(f))
                                for c, f in zip(table[f"videos/{key}/chunk_index"].to_pylist(),
                                                table[f"videos/{key}/file_index"].to_pylist(),
                                                strict=True)}
        except (pa.ArrowException, OSError, KeyError, ValueError):
            return parts
    last = max(referenced, default=None)
    data_files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    leftovers = episode_files[len(kept):] + [
        p for p in data_files if p not in referenced and (last is None or p > last)]
    for key, used in videos.items():  # video files after the last one the episodes use
        last_video = max(used, default=None)
        leftovers += [p for p in sorted((root / "videos" / key).glob("chunk-*/file-*.mp4"))
                      if p not in used and (last_video is None or p > last_video)]
    for path in leftovers:
        path.unlink()
    return parts + leftovers
