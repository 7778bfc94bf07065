"""Stream a LeRobot v3.0 dataset episode by episode, and read its task table and metadata.

Notation: a dataset holds *episodes*; an episode is one trajectory of ``n`` *frames*; every
frame holds one value per *feature* (``observation.state`` is the observation ``s_t``,
``action`` the action ``a_t``, images are ``(H, W, C)`` uint8). Frames are numbered globally by
``index`` (``0..N-1``) and per episode by ``frame_index`` (``0..n-1``); episode ``e`` covers the
global range ``[dataset_from_index, dataset_to_index)`` of the episode table.

:func:`iter_episodes` reads the data parquet files episode by episode (whole row groups, one
per episode as :class:`ndp_il.data.writer.LeRobotWriter` writes them), so memory stays bounded
by the largest episode whatever the dataset size; :func:`feature_frames` turns a column into
an ``(n, *shape)`` numpy array, and :func:`episode_feature` gives any feature of an episode
as one, ``video`` features (no parquet column) decoded from their MP4 file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ndp_il.core.errors import NdpError
from ndp_il.data.reader import (
    DatasetLayout,
    decode_image,
    vector_frames,
    video_location,
)
from ndp_il.data.video import decode_frames

TASKS_FILE = "meta/tasks.parquet"
STATS_FILE = "meta/stats.json"
PROJECT_META = "meta/ndp_il.json"
DEFAULT_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
EPISODE_COLUMNS = ("episode_index", "length", "dataset_from_index", "dataset_to_index",
                   "data/chunk_index", "data/file_index", "tasks")
FLOAT_DTYPES = ("float16", "float32", "float64")
TIMESTAMP_TOLERANCE_S = 1e-4  # lerobot's default tolerance_s when it checks timestamps


def first_line(err: BaseException) -> str:
    """The first line of an exception's message (its type's name when it has none)."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def open_parquet(path: Path) -> pq.ParquetFile:
    """Open a parquet file (reads its footer); raise :class:`NdpError` when it is broken."""
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as err:
        raise NdpError(f"cannot read {path}: {first_line(err)}") from None


def read_tasks(root: str | Path) -> list[str]:
    """The task strings of ``meta/tasks.parquet`` in ``task_index`` order."""
    path = Path(root) / TASKS_FILE
    if not path.is_file():
        raise NdpError(f"{root}: {TASKS_FILE} is missing")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise NdpError(f"cannot read {path}: {first_line(err)}") from None
    names = [f.name for f in table.schema
             if f.name != "task_index" and (pa.types.is_string(f.type)
                                            or pa.types.is_large_string(f.type))]
    if "task_index" not in table.column_names or not names:
        raise NdpError(f"{path} lacks the task_index and task columns")
    order = np.argsort(table["task_index"].to_numpy(), kind="stable")
    tasks = table[names[0]].to_pylist()
    return [tasks[i] for i in order]


def read_project_meta(root: str | Path) -> dict | None:
    """The content of ``meta/ndp_il.json`` (written by ndp-il tools), or None if absent."""
    path = Path(root) / PROJECT_META
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise NdpError(f"{path} is not valid JSON: {err}") from None


@dataclass(frozen=True)
class StoredEpisode:
    """One episode as read by :func:`iter_episodes`.

    Attributes:
        position: row of the episode table (= ``episode_index`` in a consistent dataset).
        episode_index: the episode's ``episode_index``.
        start: global index of its first frame (``dataset_from_index``).
        length: number of frames ``n``.
        tasks: the episode's task strings (episode table ``tasks``).
        table: the requested columns for its ``n`` frames, in frame order.
    """

    position: int
    episode_index: int
    start: int
    length: int
    tasks: list[str]
    table: pa.Table


class _FileRows:
    """Rows ``[a, b)`` of one data file, read by whole row groups, last read cached."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = path
        self.columns = columns
        self.file = open_parquet(path)
        missing = [c for c in columns if c not in self.file.schema_arrow.names]
        if missing:
            raise NdpError(f"{path} lacks the columns {missing}")
        sizes = [self.file.metadata.row_group(i).num_rows
                 for i in range(self.file.metadata.num_row_groups)]
        self.offsets = np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)])
        self._cached: tuple[int, int, pa.Table] | None = None

    def rows(self, a: int, b: int) -> pa.Table:
        if a < 0 or b > self.offsets[-1]:
            raise NdpError(f"{self.path} holds {self.offsets[-1]} rows, the episode table "
                           f"expects rows {a}..{b} in it")
        first = int(np.searchsorted(self.offsets, a, side="right")) - 1
        last = int(np.searchsorted(self.offsets, b, side="left")) - 1
        if self._cached is None or not (self._cached[0] <= first and last <= self._cached[1]):
            try:
                # one small row group per episode: threads cost time and leave mimalloc
                # holding freed pages (peak memory grew with the number of episodes)
                table = self.file.read_row_groups(list(range(first, last + 1)),
                                                  columns=self.columns, use_threads=False)
            except (pa.ArrowException, OSError) as err:
                raise NdpError(f"cannot read {self.path}: {first_line(err)}") from None
            self._cached = (first, last, table)
        first_cached, _, table = self._cached
        return table.slice(a - int(self.offsets[first_cached]), b - a)


def iter_episodes(layout: DatasetLayout, columns: Sequence[str],
                  episodes: Sequence[int] | None = None) -> Iterator[StoredEpisode]:
    """Yield episodes one at a time with the given data columns (plus ``index``).

    Only the row groups holding an episode are read (one per episode in datasets written by
    :class:`~ndp_il.data.writer.LeRobotWriter` or lerobot), so memory stays bounded.
    ``video`` features among ``columns`` are skipped (they are not in the parquet files; see
    :func:`episode_feature`).

    Args:
        layout: the dataset, from :func:`ndp_il.data.reader.read_layout`.
        columns: data columns to read (feature names).
        episodes: positions in the episode table to read, in the order given (default: all).

    Yields:
        :class:`StoredEpisode` records.

    Raises:
        NdpError: when a data file is unreadable, lacks a column, or its ``index`` column does
            not match the episode table.
    """
    videos = set(layout.video_keys)
    names = list(dict.fromkeys(["index", *(c for c in columns if c not in videos)]))
    table = layout.episodes
    starts = table["dataset_from_index"].to_numpy()
    stops = table["dataset_to_index"].to_numpy()
    files = list(zip(table["data/chunk_index"].to_pylist(), table["data/file_index"].to_pylist(),
                     strict=True))
    file_start: dict[tuple[int, int], int] = {}
    for key, start in zip(files, starts.tolist(), strict=True):
        file_start[key] = min(start, file_start.get(key, start))
    ep_index = table["episode_index"].to_numpy()
    tasks = table["tasks"].to_pylist()
    order = range(layout.num_episodes) if episodes is None else episodes
    current: tuple[tuple[int, int], _FileRows] | None = None
    for position in order:
        if not 0 <= position < layout.num_episodes:
            raise NdpError(f"{layout.root}: episode {position} is out of range "
                           f"(0..{layout.num_episodes - 1})")
        key = files[position]
        if current is None or current[0] != key:
            path = layout.root / layout.info["data_path"].format(chunk_index=key[0],
                                                                 file_index=key[1])
            current = (key, _FileRows(path, names))
        a, b = int(starts[position]), int(stops[position])
        rows = current[1].rows(a - file_start[key], b - file_start[key])
        index = rows["index"].to_numpy()
        if len(index) != b - a or not np.array_equal(index, np.arange(a, b)):
            raise NdpError(f"{layout.root}: episode {int(ep_index[position])} frames do not "
                           f"have the indices {a}..{b - 1} the episode table gives")
        yield StoredEpisode(position, int(ep_index[position]), a, b - a,
                            list(tasks[position] or []), rows)


def decode_images(column: pa.ChunkedArray | pa.Array, shape: Sequence[int] | None = None,
                  ) -> np.ndarray:
    """Decode an image column into ``(n, H, W, C)`` uint8; repeated frames are decoded once.

    Args:
        column: ``{bytes, path}`` struct cells as ``datasets.Image`` stores them.
        shape: expected ``(H, W, C)``; a differing image raises :class:`NdpError`.
    """
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    blobs = array.field("bytes").to_pylist()
    frames: np.ndarray | None = None
    previous, image = None, None
    for i, blob in enumerate(blobs):
        if blob is None:
            raise NdpError(f"image frame {i} has no embedded bytes")
        if blob != previous:
            try:
                image = decode_image({"bytes": blob})
            except OSError as err:
                raise NdpError(f"image frame {i} cannot be decoded: {first_line(err)}") from None
            previous = blob
            if shape is not None and tuple(image.shape) != tuple(shape):
                raise NdpError(f"image frame {i} is {tuple(image.shape)}, the feature says "
                               f"{tuple(shape)}")
        if frames is None:
            frames = np.empty((len(blobs), *image.shape), dtype=np.uint8)
        frames[i] = image
    if frames is None:
        return np.empty((0, *(shape or (0, 0, 0))), dtype=np.uint8)
    return frames


def feature_frames(column: pa.ChunkedArray, feature: Mapping) -> np.ndarray:
    """A data column as ``(n, *shape)`` numpy frames in the feature's dtype.

    Args:
        column: the column (one cell per frame).
        feature: its ``info.json`` feature (``dtype``, ``shape``).

    Raises:
        NdpError: for video, string or multi-dimensional non-image features.
    """
    dtype, shape = feature["dtype"], tuple(feature["shape"])
    if dtype == "image":
        return decode_images(column, shape)
    if dtype in ("video", "string") or len(shape) != 1:
        raise NdpError(f"features of dtype {dtype} and shape {shape} are not supported here")
    values = vector_frames(column, dtype)
    return values.reshape(len(values), *shape)


def episode_feature(layout: DatasetLayout, episode: StoredEpisode, key: str,
                    count: int | None = None) -> np.ndarray:
    """Feature ``key`` of ``episode`` as ``(n, *shape)`` numpy frames (the first ``count``).

    Images and videos come as ``(n, H, W, C)`` uint8: image cells are PNG-decoded, video
    frames decoded from the episode's MP4 file with PyAV; other features as in
    :func:`feature_frames` (``episode.table`` must hold their column).

    Raises:
        NdpError: for an unreadable video, a missing frame or an unsupported feature.
    """
    feature = layout.features[key]
    count = episode.length if count is None else min(count, episode.length)
    if feature["dtype"] == "video":
        path, start = video_location(layout, episode.position, key)
        return decode_frames(path, start, count, int(layout.info["fps"]), feature["shape"])
    column = episode.table[key]
    return feature_frames(column if count == episode.length else column.slice(0, count),
                          feature)
