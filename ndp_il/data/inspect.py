"""Look at a LeRobot v3.0 dataset: summary, validation, plots, and a streaming episode reader.

Notation: a dataset holds *episodes*; an episode is one trajectory ``y`` of ``n`` *frames*
(``y0`` = frame 0); every frame holds one value per *feature* (``observation.state`` is the
state ``y_t``, ``action`` the command, images are ``(H, W, C)`` uint8). Frames are numbered
globally by ``index`` (``0..N-1``) and per episode by ``frame_index`` (``0..n-1``); episode
``e`` covers the global range ``[dataset_from_index, dataset_to_index)`` of the episode table.

- :func:`iter_episodes` reads the data parquet files episode by episode (whole row groups, one
  per episode as :class:`ndp_il.data.writer.LeRobotWriter` writes them), so memory stays
  bounded by the largest episode whatever the dataset size; :func:`feature_frames` turns a
  column into an ``(n, *shape)`` numpy array.
- :func:`dataset_info` / :func:`render_info`: episodes, frames, fps, features, tasks, splits
  and compact statistics from ``meta/stats.json``.
- :func:`validate_dataset`: a list of problems (empty = valid), for ``ndp-il dataset validate``.
- :func:`plot_dataset`: a PNG of a few episodes (digit images with their pen paths, or the
  state/action curves of robot episodes), drawn on a :class:`matplotlib.figure.Figure`.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ndp_il.atomic import FILE, atomic_output
from ndp_il.data.reader import (
    INFO_FILE,
    DatasetLayout,
    decode_image,
    parse_range,
    read_layout,
    vector_frames,
)
from ndp_il.errors import NdpError

TASKS_FILE = "meta/tasks.parquet"
STATS_FILE = "meta/stats.json"
PROJECT_META = "meta/ndp_il.json"
DEFAULT_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
EPISODE_COLUMNS = ("episode_index", "length", "dataset_from_index", "dataset_to_index",
                   "data/chunk_index", "data/file_index", "tasks")
FLOAT_DTYPES = ("float16", "float32", "float64")
TIMESTAMP_TOLERANCE_S = 1e-4  # lerobot's default tolerance_s when it checks timestamps


# ---------------------------------------------------------------------------------- reading
def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def open_parquet(path: Path) -> pq.ParquetFile:
    """Open a parquet file (reads its footer); raise :class:`NdpError` when it is broken."""
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as err:
        raise NdpError(f"cannot read {path}: {_first_line(err)}") from None


def read_tasks(root: str | Path) -> list[str]:
    """The task strings of ``meta/tasks.parquet`` in ``task_index`` order."""
    path = Path(root) / TASKS_FILE
    if not path.is_file():
        raise NdpError(f"{root}: {TASKS_FILE} is missing")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise NdpError(f"cannot read {path}: {_first_line(err)}") from None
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
class Episode:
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
                raise NdpError(f"cannot read {self.path}: {_first_line(err)}") from None
            self._cached = (first, last, table)
        first_cached, _, table = self._cached
        return table.slice(a - int(self.offsets[first_cached]), b - a)


def iter_episodes(layout: DatasetLayout, columns: Sequence[str],
                  episodes: Sequence[int] | None = None) -> Iterator[Episode]:
    """Yield episodes one at a time with the given data columns (plus ``index``).

    Only the row groups holding an episode are read (one per episode in datasets written by
    :class:`~ndp_il.data.writer.LeRobotWriter` or lerobot), so memory stays bounded.

    Args:
        layout: the dataset, from :func:`ndp_il.data.reader.read_layout`.
        columns: data columns to read (feature names).
        episodes: positions in the episode table to read, in the order given (default: all).

    Yields:
        :class:`Episode` records.

    Raises:
        NdpError: when a data file is unreadable, lacks a column, or its ``index`` column does
            not match the episode table.
    """
    names = list(dict.fromkeys(["index", *columns]))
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
        yield Episode(position, int(ep_index[position]), a, b - a, list(tasks[position] or []),
                      rows)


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
                raise NdpError(f"image frame {i} cannot be decoded: {_first_line(err)}") from None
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


# ------------------------------------------------------------------------------------- info
def _compact_stats(stats: Mapping) -> dict[str, list[float]]:
    out = {}
    for key in ("mean", "std", "min", "max"):
        if key in stats:
            out[key] = [float(v) for v in np.asarray(stats[key], dtype=np.float64).reshape(-1)]
    return out


def dataset_info(root: str | Path) -> dict:
    """Summarise a dataset.

    Returns:
        ``root, codebase_version, episodes, frames, episode_length (min/max/mean), fps,
        robot_type, features ({name: {dtype, shape, names}}), tasks ({count, first}), splits,
        stats ({feature: {mean, std, min, max}} as flat lists), data_files, size_bytes`` and
        ``project`` (the content of ``meta/ndp_il.json`` or None).

    Raises:
        NdpError: when ``root`` is not a readable LeRobot v3.0 dataset.
    """
    layout = read_layout(root)
    info = layout.info
    lengths = layout.episodes["length"].to_numpy()
    tasks = read_tasks(layout.root)
    stats_path = layout.root / STATS_FILE
    stats = {}
    if stats_path.is_file():
        try:
            raw = json.loads(stats_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise NdpError(f"{stats_path} is not valid JSON: {err}") from None
        stats = {name: _compact_stats(value) for name, value in raw.items()
                 if isinstance(value, dict)}
    size = sum(p.stat().st_size for p in layout.root.rglob("*") if p.is_file())
    return {
        "root": str(layout.root),
        "codebase_version": info.get("codebase_version"),
        "episodes": layout.num_episodes,
        "frames": int(info.get("total_frames", int(lengths.sum()))),
        "episode_length": ({"min": int(lengths.min()), "max": int(lengths.max()),
                            "mean": float(lengths.mean())} if len(lengths) else None),
        "fps": info.get("fps"),
        "robot_type": info.get("robot_type"),
        "features": {name: {"dtype": ft.get("dtype"), "shape": list(ft.get("shape", [])),
                            "names": ft.get("names")}
                     for name, ft in layout.features.items()},
        "tasks": {"count": len(tasks), "first": tasks[:5]},
        "splits": dict(info.get("splits") or {}),
        "stats": stats,
        "data_files": len(layout.data_files),
        "size_bytes": size,
        "project": read_project_meta(layout.root),
    }


def _numbers(values: Sequence[float], limit: int = 8) -> str:
    shown = ", ".join(f"{v:.4g}" for v in values[:limit])
    return f"[{shown}{', ...' if len(values) > limit else ''}]"


def render_info(summary: Mapping) -> str:
    """A few lines of text for :func:`dataset_info`'s result (what ``dataset info`` prints)."""
    lengths = summary["episode_length"]
    length_text = (f"{lengths['min']}..{lengths['max']} frames per episode, mean "
                   f"{lengths['mean']:.1f}" if lengths else "no episodes")
    size_mb = summary["size_bytes"] / 1e6
    lines = [
        f"{summary['root']}: LeRobot {summary['codebase_version']} dataset, "
        f"{size_mb:.1f} MB in {summary['data_files']} data file(s)",
        f"  {summary['episodes']} episodes, {summary['frames']} frames ({length_text}), "
        f"fps {summary['fps']}, robot_type {summary['robot_type']}",
    ]
    splits = summary["splits"]
    if splits:
        parts = []
        for name, text in splits.items():
            try:
                span = parse_range(str(text))
                parts.append(f"{name} {text} ({len(span)} episodes)")
            except NdpError:
                parts.append(f"{name} {text!r}")
        lines.append("  splits: " + ", ".join(parts))
    tasks = summary["tasks"]
    more = ", ..." if tasks["count"] > len(tasks["first"]) else ""
    lines.append(f"  tasks: {tasks['count']}: " + ", ".join(repr(t) for t in tasks["first"])
                 + more)
    lines.append("  features:")
    width = max((len(name) for name in summary["features"]), default=0)
    for name, ft in summary["features"].items():
        names = ft["names"]
        names_text = f"  names {names}" if names else ""
        if isinstance(names, list) and len(names) > 8:
            names_text = f"  names [{', '.join(map(str, names[:8]))}, ...]"
        lines.append(f"    {name:<{width}}  {ft['dtype']:<8} {tuple(ft['shape'])!s:<14}"
                     f"{names_text}".rstrip())
        stats = summary["stats"].get(name)
        if stats and name not in DEFAULT_KEYS:
            lines.append(" " * (width + 6) + "  ".join(f"{key} {_numbers(values)}"
                                                      for key, values in stats.items()))
    project = summary.get("project")
    if project:
        lines.append(f"  meta/ndp_il.json: kind {project.get('kind')!r}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------- validate
class _Problems:
    """Collects problem lines, at most ``limit`` per kind (then a count of the rest)."""

    def __init__(self, limit: int = 8):
        self.limit = limit
        self.lines: list[str] = []
        self.counts: Counter[str] = Counter()

    def add(self, kind: str, message: str) -> None:
        self.counts[kind] += 1
        if self.counts[kind] <= self.limit:
            self.lines.append(message)

    def result(self) -> list[str]:
        extra = [f"... and {n - self.limit} more {kind} problems"
                 for kind, n in self.counts.items() if n > self.limit]
        return self.lines + extra


def _check_info(root: Path, problems: _Problems) -> dict | None:
    path = root / INFO_FILE
    if not path.is_file():
        problems.add("files", f"{INFO_FILE} is missing")
        return None
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as err:
        problems.add("files", f"{INFO_FILE} is not readable JSON: {_first_line(err)}")
        return None
    if not isinstance(info, dict):
        problems.add("info", f"{INFO_FILE} is not a JSON object")
        return None
    if info.get("codebase_version") != "v3.0":
        problems.add("info", f"codebase_version is {info.get('codebase_version')!r}, "
                             f"expected 'v3.0'")
    for key in ("total_episodes", "total_frames", "total_tasks", "fps"):
        if not isinstance(info.get(key), int) or info[key] < 0:
            problems.add("info", f"{INFO_FILE}: {key} = {info.get(key)!r} is not a count")
    if not isinstance(info.get("data_path"), str):
        problems.add("info", f"{INFO_FILE} lacks data_path")
        return None
    features = info.get("features")
    if not isinstance(features, dict) or not features:
        problems.add("info", f"{INFO_FILE} lacks features")
        return None
    good = {}
    for name, ft in features.items():
        shape = ft.get("shape") if isinstance(ft, dict) else None
        if not isinstance(ft, dict) or not isinstance(ft.get("dtype"), str) \
                or not isinstance(shape, list | tuple) or not shape \
                or not all(isinstance(s, int) and s > 0 for s in shape):
            problems.add("info", f"feature {name!r} has a bad dtype/shape: {ft!r}")
            continue
        if ft["dtype"] == "image" and (len(shape) != 3 or shape[-1] not in (1, 3, 4)):
            problems.add("info", f"image feature {name!r} has shape {list(shape)}, expected "
                                 f"[H, W, C]")
        good[name] = {**ft, "shape": tuple(shape)}
    missing_default = [k for k in DEFAULT_KEYS if k not in good]
    if missing_default:
        problems.add("info", f"{INFO_FILE} features lack lerobot's {missing_default}")
    total = info.get("total_episodes")
    for name, text in (info.get("splits") or {}).items():
        try:
            span = parse_range(str(text))
        except NdpError:
            problems.add("info", f"split {name!r} = {text!r} is not 'start:stop'")
            continue
        if isinstance(total, int) and not 0 <= span.start <= span.stop <= total:
            problems.add("info", f"split {name!r} = {text} is outside the {total} episodes")
    return {**info, "features": good, "declared": list(features)}


def _check_tasks(root: Path, info: dict, problems: _Problems) -> list[str] | None:
    try:
        tasks = read_tasks(root)
    except NdpError as err:
        problems.add("files", str(err).replace(f"{root}: ", ""))
        return None
    if isinstance(info.get("total_tasks"), int) and len(tasks) != info["total_tasks"]:
        problems.add("totals", f"info.json total_tasks = {info['total_tasks']}, "
                               f"{TASKS_FILE} has {len(tasks)}")
    return tasks


def _check_stats(root: Path, info: dict, problems: _Problems) -> None:
    path = root / STATS_FILE
    if not path.is_file():
        problems.add("files", f"{STATS_FILE} is missing")
        return
    try:
        stats = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as err:
        problems.add("files", f"{STATS_FILE} is not readable JSON: {_first_line(err)}")
        return
    for name, ft in info["features"].items():
        if ft["dtype"] == "string":
            continue
        if name not in stats:
            problems.add("stats", f"{STATS_FILE} has no statistics for {name!r}")
            continue
        for key, value in stats[name].items():
            values = np.asarray(value, dtype=np.float64).reshape(-1) \
                if not isinstance(value, str) else np.array([0.0])
            if not np.isfinite(values).all():
                problems.add("stats", f"{STATS_FILE}: {name}/{key} contains NaN or inf")


def _check_episodes(root: Path, info: dict, tasks: list[str] | None,
                    problems: _Problems) -> tuple[pa.Table | None, bool]:
    """The episode table (sorted) and whether its frame ranges are consistent."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        problems.add("files", "no episode metadata (meta/episodes/chunk-*/file-*.parquet)")
        return None, False
    tables = []
    for path in files:
        rel = path.relative_to(root)
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as err:
            problems.add("files", f"cannot read {rel}: {_first_line(err)}")
            continue
        missing = [c for c in EPISODE_COLUMNS if c not in table.column_names]
        if missing:
            problems.add("episodes", f"{rel} lacks the columns {missing}")
            continue
        tables.append(table.select(list(EPISODE_COLUMNS)))
    if len(tables) != len(files):
        return None, False
    episodes = pa.concat_tables(tables).sort_by("episode_index")
    count = episodes.num_rows
    if count != info.get("total_episodes"):
        problems.add("totals", f"info.json total_episodes = {info.get('total_episodes')}, the "
                               f"episode table has {count} rows")
    index = episodes["episode_index"].to_numpy()
    start = episodes["dataset_from_index"].to_numpy()
    stop = episodes["dataset_to_index"].to_numpy()
    length = episodes["length"].to_numpy()
    consistent = True
    if not np.array_equal(index, np.arange(count)):
        problems.add("episodes", f"episode_index values are not 0..{count - 1} "
                                 f"(first wrong at row {int(np.argmax(index != np.arange(count)))})"
                     if len(set(index.tolist())) == count else
                     "episode_index has duplicates")
        consistent = False
    for row in np.flatnonzero(stop - start != length):
        problems.add("episodes", f"episode {index[row]}: length {length[row]} but frames "
                                 f"{start[row]}..{stop[row]} ({stop[row] - start[row]})")
        consistent = False
    for row in np.flatnonzero(length <= 0):
        problems.add("episodes", f"episode {index[row]} has no frames")
        consistent = False
    if count and start[0] != 0:
        problems.add("episodes", f"episode {index[0]} starts at frame {start[0]}, not 0")
        consistent = False
    for row in np.flatnonzero(start[1:] != stop[:-1]) + 1:
        problems.add("episodes", f"episode {index[row]} starts at frame {start[row]} but "
                                 f"episode {index[row - 1]} ends at {stop[row - 1]}: ranges "
                                 f"are not contiguous")
        consistent = False
    total_frames = int(stop[-1]) if count else 0
    if total_frames != info.get("total_frames"):
        problems.add("totals", f"info.json total_frames = {info.get('total_frames')}, the "
                               f"episodes cover {total_frames} frames")
    if tasks is not None:
        known = set(tasks)
        for row, names in enumerate(episodes["tasks"].to_pylist()):
            unknown = [t for t in (names or []) if t not in known]
            if unknown:
                problems.add("episodes", f"episode {index[row]} has tasks {unknown} that are "
                                         f"not in {TASKS_FILE}")
    return episodes, consistent


def _type_matches(actual: pa.DataType, expected: pa.DataType) -> bool:
    if pa.types.is_fixed_size_list(expected) or pa.types.is_list(expected):
        if not (pa.types.is_fixed_size_list(actual) or pa.types.is_list(actual)):
            return False
        if pa.types.is_fixed_size_list(expected) and pa.types.is_fixed_size_list(actual) \
                and actual.list_size != expected.list_size:
            return False
        return _type_matches(actual.value_type, expected.value_type)
    if pa.types.is_struct(expected):
        return pa.types.is_struct(actual) and all(
            actual.get_field_index(f.name) >= 0
            and _type_matches(actual.field(f.name).type, f.type) for f in expected)
    if pa.types.is_string(expected) or pa.types.is_large_string(expected):
        return pa.types.is_string(actual) or pa.types.is_large_string(actual)
    if pa.types.is_binary(expected) or pa.types.is_large_binary(expected):
        return pa.types.is_binary(actual) or pa.types.is_large_binary(actual)
    return actual.equals(expected)


IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def expected_arrow_type(feature: Mapping) -> pa.DataType | None:
    """The parquet column type lerobot uses for a feature (None: not checked).

    The types of ``lerobot.datasets.utils.get_hf_features_from_features`` without importing
    lerobot (and torch): images are ``{bytes, path}`` structs, shape ``(1,)`` a scalar, shape
    ``(k,)`` a fixed-size list; multi-dimensional arrays (extension types) are not checked.
    """
    dtype, shape = feature.get("dtype"), tuple(feature.get("shape", ()))
    if dtype == "image":
        return IMAGE_TYPE
    try:
        value = pa.string() if dtype == "string" else pa.from_numpy_dtype(np.dtype(dtype))
    except (TypeError, pa.ArrowNotImplementedError):
        return None
    if shape == (1,):
        return value
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    return None


def _list_lengths(column: pa.ChunkedArray) -> np.ndarray | None:
    if not pa.types.is_list(column.type):
        return None
    array = column.combine_chunks()
    offsets = array.offsets.to_numpy()
    return np.diff(offsets)


def _flat_floats(column: pa.ChunkedArray) -> np.ndarray:
    array = column.combine_chunks()
    while pa.types.is_fixed_size_list(array.type) or pa.types.is_list(array.type):
        array = array.flatten()
    return array.to_numpy(zero_copy_only=False)


def _check_data(root: Path, info: dict, episodes: pa.Table, consistent: bool,
                num_tasks: int | None, problems: _Problems) -> None:
    features = info["features"]
    data_keys = [k for k, ft in features.items() if ft["dtype"] != "video"]
    image_keys = [k for k in data_keys if features[k]["dtype"] == "image"]
    float_keys = [k for k in data_keys if features[k]["dtype"] in FLOAT_DTYPES
                  and k != "timestamp"]
    scalar_keys = [k for k in data_keys if k not in image_keys]
    start = episodes["dataset_from_index"].to_numpy()
    stop = episodes["dataset_to_index"].to_numpy()
    ep_index = episodes["episode_index"].to_numpy()
    keys = list(zip(episodes["data/chunk_index"].to_pylist(),
                    episodes["data/file_index"].to_pylist(), strict=True))
    by_file: dict[tuple[int, int], list[int]] = {}
    for row, key in enumerate(keys):
        by_file.setdefault(key, []).append(row)
    paths = {key: root / info["data_path"].format(chunk_index=key[0], file_index=key[1])
             for key in by_file}
    on_disk = {p.resolve() for p in (root / "data").rglob("*.parquet")} \
        if (root / "data").is_dir() else set()
    for extra in sorted(on_disk - {p.resolve() for p in paths.values()}):
        problems.add("files", f"data file {extra.relative_to(root.resolve())} is not referenced "
                              f"by any episode (lerobot would load it)")
    expected_next = 0  # global index the next data file should start at
    for key in sorted(by_file):
        rows = by_file[key]
        path = paths[key]
        rel = path.relative_to(root)
        file_frames = int(sum(stop[r] - start[r] for r in rows))
        first_frame = int(min(start[r] for r in rows))
        if not path.is_file():
            problems.add("files", f"data file {rel} is missing (episodes {ep_index[rows[0]]}.."
                                  f"{ep_index[rows[-1]]})")
            expected_next = first_frame + file_frames
            continue
        try:
            parquet = pq.ParquetFile(path)
        except (pa.ArrowException, OSError) as err:
            problems.add("files", f"cannot read {rel} (truncated or not parquet?): "
                                  f"{_first_line(err)}")
            expected_next = first_frame + file_frames
            continue
        file_schema = parquet.schema_arrow
        present = []
        for name in data_keys:
            if name not in file_schema.names:
                problems.add("columns", f"{rel} has no column for feature {name!r}")
                continue
            present.append(name)
            expected = expected_arrow_type(features[name])
            if expected is not None:
                actual = file_schema.field(name).type
                if not _type_matches(actual, expected):
                    problems.add("columns", f"{rel}: column {name!r} is {actual}, info.json "
                                            f"({features[name]['dtype']} "
                                            f"{list(features[name]['shape'])}) needs {expected}")
        for name in file_schema.names:
            if name not in info["declared"] and not name.startswith("__"):
                problems.add("columns", f"{rel} has a column {name!r} that info.json does not "
                                        f"declare")
        if parquet.metadata.num_rows != file_frames:
            problems.add("episodes", f"{rel} holds {parquet.metadata.num_rows} frames, its "
                                     f"episodes {file_frames}")
        if consistent and first_frame != expected_next:
            problems.add("episodes", f"{rel} starts at frame {first_frame}, the previous data "
                                     f"files end at {expected_next}")
        expected_next = first_frame + file_frames
        _check_rows(rel, parquet, info, present, scalar_keys, image_keys, float_keys,
                    first_frame, start, stop, ep_index, consistent, num_tasks, problems)


def _check_rows(rel: Path, parquet: pq.ParquetFile, info: dict, present: list[str],
                scalar_keys: list[str], image_keys: list[str], float_keys: list[str],
                first_frame: int, start: np.ndarray, stop: np.ndarray, ep_index: np.ndarray,
                consistent: bool, num_tasks: int | None, problems: _Problems) -> None:
    """Row-group-wise value checks of one data file."""
    features = info["features"]
    fps = info.get("fps") if isinstance(info.get("fps"), int) and info.get("fps") else None
    row0 = 0
    for group in range(parquet.metadata.num_row_groups):
        try:
            table = parquet.read_row_group(group, columns=[k for k in scalar_keys
                                                           if k in present], use_threads=False)
        except (pa.ArrowException, OSError) as err:
            problems.add("files", f"cannot read row group {group} of {rel}: {_first_line(err)}")
            return
        n = table.num_rows
        frames = np.arange(first_frame + row0, first_frame + row0 + n)
        where = f"{rel} rows {row0}..{row0 + n - 1}"
        columns = {name: table[name] for name in table.column_names}
        for name, column in columns.items():
            lengths = _list_lengths(column)
            width = features[name]["shape"][0]
            if lengths is not None and len(features[name]["shape"]) == 1 \
                    and (lengths != width).any():
                problems.add("values", f"{where}: {name!r} has frames of length "
                                       f"{sorted(set(lengths.tolist()))[:3]}, not {width}")
        for name in float_keys:
            if name not in columns:
                continue
            values = _flat_floats(columns[name])
            bad = ~np.isfinite(values)
            if bad.any():
                width = max(1, len(values) // max(n, 1))
                frame = int(frames[int(np.argmax(bad)) // width])
                problems.add("nan", f"{name!r} has {int(bad.sum())} NaN/inf values in {where} "
                                    f"(first at frame index {frame})")
        if consistent:
            episode = np.clip(np.searchsorted(stop, frames, side="right"), 0, len(stop) - 1)
            expect = {"index": frames, "episode_index": ep_index[episode],
                      "frame_index": frames - start[episode]}
            for name, wanted in expect.items():
                if name not in columns:
                    continue
                got = columns[name].to_numpy()
                wrong = np.flatnonzero(got != wanted)
                if len(wrong):
                    i = int(wrong[0])
                    problems.add("frames", f"{where}: {name} is {got[i]} at global frame "
                                           f"{frames[i]}, expected {wanted[i]} "
                                           f"({len(wrong)} such frames)")
            if fps and "timestamp" in columns and "frame_index" in columns:
                stamp = columns["timestamp"].to_numpy().astype(np.float64)
                late = np.abs(stamp - expect["frame_index"] / fps) > TIMESTAMP_TOLERANCE_S
                if late.any():
                    problems.add("frames", f"{where}: {int(late.sum())} timestamps differ from "
                                           f"frame_index / fps")
            starting = np.flatnonzero((start >= frames[0]) & (start <= frames[-1])) if n else []
            if len(starting):
                _check_images(rel, parquet, group, [(int(start[r] - frames[0]), int(ep_index[r]))
                                                    for r in starting],
                              image_keys, present, features, problems)
        if num_tasks is not None and "task_index" in columns:
            task = columns["task_index"].to_numpy()
            if ((task < 0) | (task >= num_tasks)).any():
                problems.add("frames", f"{where}: task_index outside 0..{num_tasks - 1}")
        row0 += n


def _check_images(rel: Path, parquet: pq.ParquetFile, group: int,
                  firsts: list[tuple[int, int]], image_keys: list[str], present: list[str],
                  features: dict, problems: _Problems) -> None:
    """Decode the first frame of each episode in ``firsts`` (row in row group, episode)."""
    keys = [k for k in image_keys if k in present]
    if not keys:
        return
    try:
        table = parquet.read_row_group(group, columns=keys, use_threads=False)
    except (pa.ArrowException, OSError) as err:
        problems.add("files", f"cannot read row group {group} of {rel}: {_first_line(err)}")
        return
    for row, episode in firsts:
        for key in keys:
            try:
                image = decode_image(table[key][row].as_py())
            except (OSError, TypeError, KeyError, ValueError) as err:
                problems.add("images", f"episode {episode}: {key!r} frame 0 cannot be decoded: "
                                       f"{_first_line(err)}")
                continue
            shape = tuple(features[key]["shape"])
            if image.dtype != np.uint8 or tuple(image.shape) != shape:
                problems.add("images", f"episode {episode}: {key!r} decodes to {image.dtype} "
                                       f"{tuple(image.shape)}, info.json says uint8 {shape}")


def validate_dataset(root: str | Path) -> list[str]:
    """Check a dataset's files and values; return the problems found (empty = valid).

    Checked: ``meta/info.json``, ``meta/tasks.parquet``, ``meta/stats.json`` and the episode
    table are present and readable; every data parquet file opens (a truncated file fails at
    its footer) and holds exactly the columns of ``info.json`` with matching types (vector
    lengths, value types, image structs; the first frame of every episode is decoded and its
    shape compared); float columns hold no NaN/inf; episode ranges are contiguous, lengths
    match, ``index`` runs ``0..N-1``, ``episode_index`` and ``frame_index`` match the episode
    table, timestamps are ``frame_index / fps``; the totals of ``info.json`` match.

    Args:
        root: the dataset folder.

    Returns:
        One line per problem (at most a few per kind, then a count).

    Raises:
        NdpError: when ``root`` does not exist or is not a dataset folder at all (no ``meta/``
            and no ``data/``); a broken dataset gives problems instead.
    """
    root = Path(root)
    if not root.exists():
        raise NdpError(f"dataset {root} does not exist")
    if not root.is_dir():
        raise NdpError(f"dataset {root} is not a folder")
    if not (root / "meta").is_dir() and not (root / "data").is_dir():
        raise NdpError(f"{root} is not a LeRobot dataset (no meta/ or data/ folder)")
    problems = _Problems()
    info = _check_info(root, problems)
    if info is None:
        return problems.result()
    tasks = _check_tasks(root, info, problems)
    _check_stats(root, info, problems)
    episodes, consistent = _check_episodes(root, info, tasks, problems)
    if episodes is not None and episodes.num_rows:
        _check_data(root, info, episodes, consistent, None if tasks is None else len(tasks),
                    problems)
    return problems.result()


# ------------------------------------------------------------------------------------- plot
def parse_episodes(text: str | None, num_episodes: int, default: int) -> list[int]:
    """Episode positions from ``"0,3,5"``, ``"2:10"`` or a mix; None = the first ``default``.

    Raises:
        NdpError: for malformed text or episodes outside ``0..num_episodes - 1``.
    """
    if text is None:
        return list(range(min(default, num_episodes)))
    chosen: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            chosen.extend(parse_range(part) if ":" in part else [int(part)])
        except ValueError:
            raise NdpError(f"bad episode list {text!r}; expected e.g. '0,3,5' or '0:8'") from None
    bad = [e for e in chosen if not 0 <= e < num_episodes]
    if bad or not chosen:
        raise NdpError(f"episodes {bad or text!r} are outside the dataset's "
                       f"{num_episodes} episodes")
    return list(dict.fromkeys(chosen))


def _is_digit_like(features: Mapping[str, dict]) -> str | None:
    """The image feature to draw as a grid, if the dataset has one."""
    images = [k for k, ft in features.items() if ft.get("dtype") == "image"]
    if not images:
        return None
    return "observation.image" if "observation.image" in images else images[0]


def _plot_images(figure, layout: DatasetLayout, key: str, episodes: list[int]) -> None:
    features = layout.features
    state = features.get("observation.state")
    with_path = state is not None and tuple(state.get("shape", ())) == (2,)
    with_label = "label" in features and tuple(features["label"].get("shape", ())) == (1,)
    columns = [key] + (["observation.state"] if with_path else []) \
        + (["label"] if with_label else [])
    cols = min(len(episodes), 8)
    rows = math.ceil(len(episodes) / cols)
    figure.set_size_inches(1.7 * cols + 0.4, 1.9 * rows + 0.6)
    axes = figure.subplots(rows, cols, squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    for ax, episode in zip(axes.flat, iter_episodes(layout, columns, episodes), strict=False):
        image = decode_images(episode.table[key].slice(0, 1), features[key]["shape"])[0]
        ax.imshow(image[..., 0] if image.shape[-1] == 1 else image,
                  cmap="gray" if image.shape[-1] == 1 else None, interpolation="nearest")
        title = f"ep {episode.episode_index}"
        if with_path:
            path = feature_frames(episode.table["observation.state"], state)
            ax.plot(path[:, 0], path[:, 1], color="tab:red", linewidth=1.0)
            ax.plot(path[:1, 0], path[:1, 1], "o", color="tab:green", markersize=3)
            ax.set_xlim(-0.5, image.shape[1] - 0.5)
            ax.set_ylim(image.shape[0] - 0.5, -0.5)  # rows grow downwards, as in imshow
        if with_label:
            title += f": {int(episode.table['label'][0].as_py())}"
        elif episode.tasks:
            title += f": {episode.tasks[0][:18]}"
        ax.set_title(title, fontsize=8)
    what = "pen paths (red, start green) on the images" if with_path else "first frames"
    figure.suptitle(f"{layout.root.name}: {what}", fontsize=10)


def _plot_curves(figure, layout: DatasetLayout, episodes: list[int]) -> None:
    from matplotlib.ticker import MaxNLocator

    features = layout.features
    keys = [k for k, ft in features.items() if k not in DEFAULT_KEYS
            and ft.get("dtype") in (*FLOAT_DTYPES, "int64", "int32", "bool")
            and len(ft.get("shape", ())) == 1]
    preferred = [k for k in ("observation.state", "action") if k in keys]
    keys = (preferred + [k for k in keys if k not in preferred])[:6]
    if not keys:
        raise NdpError(f"{layout.root} has no vector features to plot")
    figure.set_size_inches(9, 2.4 * len(keys) + 0.6)
    axes = figure.subplots(len(keys), 1, squeeze=False)[:, 0]
    styles = ["-", "--", ":", "-."]
    data = {e.position: e for e in iter_episodes(layout, keys, episodes)}
    for ax, key in zip(axes, keys, strict=True):
        names = features[key].get("names")
        for number, position in enumerate(episodes):
            episode = data[position]
            values = feature_frames(episode.table[key], features[key]).astype(np.float64)
            for dim in range(values.shape[1]):
                label = None
                if number == 0:
                    label = names[dim] if isinstance(names, list) and dim < len(names) \
                        else f"{key}[{dim}]"
                ax.plot(np.arange(len(values)), values[:, dim], styles[number % len(styles)],
                        color=f"C{dim % 10}", linewidth=1.0, label=label)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("frame index")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        if features[key]["shape"][0] <= 10:
            ax.legend(fontsize=6, loc="upper right", ncol=min(features[key]["shape"][0], 5))
    shown = ", ".join(f"{data[p].episode_index} ({styles[i % len(styles)]})"
                      for i, p in enumerate(episodes))
    figure.suptitle(f"{layout.root.name}: episodes {shown}", fontsize=10)


def plot_dataset(root: str | Path, out_png: str | Path, episodes: str | Sequence[int] | None = None,
                 overwrite: bool = False) -> Path:
    """Plot a few episodes of a dataset into a PNG (written atomically).

    Datasets with an image feature (digits): a grid of first frames, with the pen path
    ``observation.state`` (``x`` = column, ``y`` = row in px) drawn on top when it is 2-D and
    the ``label`` in the titles. Otherwise (robot datasets): one subplot per vector feature
    (state and action first), one line per dimension (colour) and episode (line style).

    Args:
        root: the dataset.
        out_png: the PNG to write.
        episodes: episode positions (or ``"0,3,5"`` / ``"0:8"``); default the first 16 for
            images, 3 for curves.
        overwrite: replace an existing ``out_png``.

    Returns:
        The PNG path.
    """
    layout = read_layout(root)
    if layout.num_episodes == 0:
        raise NdpError(f"{layout.root} has no episodes to plot")
    image_key = _is_digit_like(layout.features)
    default = 16 if image_key else 3
    if isinstance(episodes, str) or episodes is None:
        chosen = parse_episodes(episodes, layout.num_episodes, default)
    else:
        chosen = parse_episodes(",".join(str(int(e)) for e in episodes), layout.num_episodes,
                                default)
    if image_key is None and len(chosen) > 4:
        raise NdpError(f"at most 4 episodes fit in a curve plot, got {len(chosen)}")
    from matplotlib.figure import Figure

    figure = Figure(dpi=100, layout="constrained")
    if image_key:
        _plot_images(figure, layout, image_key, chosen)
    else:
        _plot_curves(figure, layout, chosen)
    out = Path(out_png)
    with atomic_output(out, overwrite=overwrite, kind=FILE, inputs=[root]) as tmp:
        figure.savefig(tmp, format="png")
    return out
