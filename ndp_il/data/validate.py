"""``ndp-il dataset validate``: every problem of a dataset as a list (empty = valid).

Problems make a dataset invalid (lerobot or ndp-il would fail on it, or load wrong values);
warnings name what loads but is doubtful: image statistics that lerobot 0.4.4's own writer
overflowed (:mod:`ndp_il.data.stats`, which also recomputes them).

Notation (episodes, frames, features) as in :mod:`ndp_il.data.episodes`.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ndp_il.core.errors import NdpError
from ndp_il.data.episodes import (
    DEFAULT_KEYS,
    EPISODE_COLUMNS,
    FLOAT_DTYPES,
    PROJECT_META,
    STATS_FILE,
    TASKS_FILE,
    TIMESTAMP_TOLERANCE_S,
    first_line,
    read_project_meta,
    read_tasks,
)
from ndp_il.data.reader import (
    INFO_FILE,
    decode_image,
    parse_range,
)
from ndp_il.data.stats import stats_warnings
from ndp_il.data.video import TIME_TOLERANCE_S, decode_frames, probe_video, video_columns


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


# info.json fields lerobot relies on beyond the totals: each a positive number
LOADER_FIELDS = {
    "fps": "frames per second",
    "chunks_size": "files per chunk folder; lerobot's writer needs it to add episodes",
    "data_files_size_in_mb": "lerobot's writer needs it to add episodes",
    "video_files_size_in_mb": "lerobot's writer needs it to add episodes",
}


def _is_int(value: object) -> bool:
    """A JSON integer (``true``/``false`` are not)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _formats(template: str, **fields: object) -> bool:
    """Whether ``template.format(**fields)`` works (lerobot formats its paths so)."""
    try:
        template.format(**fields)
    except (KeyError, IndexError, ValueError, AttributeError):
        return False
    return True


def _fps(info: Mapping) -> int | None:
    """The dataset's fps when it is usable (a positive integer), else None."""
    fps = info.get("fps")
    return fps if _is_int(fps) and fps > 0 else None


def _check_info(root: Path, problems: _Problems) -> dict | None:
    path = root / INFO_FILE
    if not path.is_file():
        problems.add("files", f"{INFO_FILE} is missing")
        return None
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as err:
        problems.add("files", f"{INFO_FILE} is not readable JSON: {first_line(err)}")
        return None
    if not isinstance(info, dict):
        problems.add("info", f"{INFO_FILE} is not a JSON object")
        return None
    if info.get("codebase_version") != "v3.0":
        problems.add("info", f"codebase_version is {info.get('codebase_version')!r}, "
                             f"expected 'v3.0'")
    for key in ("total_episodes", "total_frames", "total_tasks"):
        if not _is_int(info.get(key)) or info[key] < 0:
            problems.add("info", f"{INFO_FILE}: {key} = {info.get(key)!r} is not a count")
    for key, what in LOADER_FIELDS.items():
        value = info.get(key)
        if key not in info:
            problems.add("info", f"{INFO_FILE} lacks {key} ({what})")
        elif not (_is_int(value) if key in ("fps", "chunks_size") else _is_number(value)) \
                or not math.isfinite(value) or value <= 0:
            kind = "integer" if key in ("fps", "chunks_size") else "number"
            problems.add("info", f"{INFO_FILE}: {key} = {value!r} is not a positive {kind} "
                                 f"({what})")
    if not isinstance(info.get("data_path"), str):
        problems.add("info", f"{INFO_FILE} lacks data_path")
        return None
    if not _formats(info["data_path"], chunk_index=0, file_index=0):
        problems.add("info", f"{INFO_FILE}: data_path {info['data_path']!r} is not a "
                             f"template of chunk_index and file_index")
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
                or not all(_is_int(s) and s > 0 for s in shape):
            problems.add("info", f"feature {name!r} has a bad dtype/shape: {ft!r}")
            continue
        if ft["dtype"] == "image" and (len(shape) != 3 or shape[-1] not in (1, 3, 4)):
            problems.add("info", f"image feature {name!r} has shape {list(shape)}, expected "
                                 f"[H, W, C]")
        if ft["dtype"] == "video" and (len(shape) != 3 or shape[-1] != 3):
            problems.add("info", f"video feature {name!r} has shape {list(shape)}, expected "
                                 f"[H, W, 3]")
        good[name] = {**ft, "shape": tuple(shape)}
    if any(ft["dtype"] == "video" for ft in good.values()):
        video_path = info.get("video_path")
        if not isinstance(video_path, str):
            problems.add("info", f"{INFO_FILE} has video features but no video_path")
            good = {k: ft for k, ft in good.items() if ft["dtype"] != "video"}
        elif not _formats(video_path, video_key="k", chunk_index=0, file_index=0):
            problems.add("info", f"{INFO_FILE}: video_path {video_path!r} is not a template "
                                 f"of video_key, chunk_index and file_index")
            good = {k: ft for k, ft in good.items() if ft["dtype"] != "video"}
    missing_default = [k for k in DEFAULT_KEYS if k not in good]
    if missing_default:
        problems.add("info", f"{INFO_FILE} features lack lerobot's {missing_default}")
    total = info.get("total_episodes")
    splits = info.get("splits") or {}
    if not isinstance(splits, dict):
        problems.add("info", f"{INFO_FILE}: splits is not a JSON object of 'start:stop' ranges")
        splits = {}
    for name, text in splits.items():
        try:
            span = parse_range(str(text))
        except NdpError:
            problems.add("info", f"split {name!r} = {text!r} is not 'start:stop'")
            continue
        if _is_int(total) and not 0 <= span.start <= span.stop <= total:
            problems.add("info", f"split {name!r} = {text} is outside the {total} episodes")
    return {**info, "features": good, "declared": list(features)}


def _check_tasks(root: Path, info: dict, problems: _Problems) -> list[str] | None:
    try:
        tasks = read_tasks(root)
    except NdpError as err:
        problems.add("files", str(err).replace(f"{root}: ", ""))
        return None
    if _is_int(info.get("total_tasks")) and len(tasks) != info["total_tasks"]:
        problems.add("totals", f"info.json total_tasks = {info['total_tasks']}, "
                               f"{TASKS_FILE} has {len(tasks)}")
    return tasks


def _check_stats(root: Path, info: dict, problems: _Problems, warnings: list[str]) -> None:
    path = root / STATS_FILE
    if not path.is_file():
        problems.add("files", f"{STATS_FILE} is missing")
        return
    try:
        stats = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as err:
        problems.add("files", f"{STATS_FILE} is not readable JSON: {first_line(err)}")
        return
    if not isinstance(stats, dict):
        problems.add("stats", f"{STATS_FILE} is not a JSON object")
        return
    for name, ft in info["features"].items():
        if ft["dtype"] == "string":
            continue
        if name not in stats:
            problems.add("stats", f"{STATS_FILE} has no statistics for {name!r}")
            continue
        if not isinstance(stats[name], dict):
            problems.add("stats", f"{STATS_FILE}: {name} is not a JSON object of statistics")
            continue
        for key, value in stats[name].items():
            try:
                values = np.asarray(value, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                problems.add("stats", f"{STATS_FILE}: {name}/{key} is not an array of numbers")
                continue
            if not np.isfinite(values).all():
                problems.add("stats", f"{STATS_FILE}: {name}/{key} contains NaN or inf")
    warnings.extend(stats_warnings(info["features"], stats))


def _check_episodes(root: Path, info: dict, tasks: list[str] | None,
                    problems: _Problems) -> tuple[pa.Table | None, bool]:
    """The episode table (sorted) and whether its frame ranges are consistent."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        problems.add("files", "no episode metadata (meta/episodes/chunk-*/file-*.parquet)")
        return None, False
    columns = list(EPISODE_COLUMNS) + [c for key, ft in info["features"].items()
                                       if ft["dtype"] == "video" for c in video_columns(key)]
    tables = []
    for path in files:
        rel = path.relative_to(root)
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as err:
            problems.add("files", f"cannot read {rel}: {first_line(err)}")
            continue
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            problems.add("episodes", f"{rel} lacks the columns {missing}")
            continue
        tables.append(table.select(columns))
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
                                  f"{first_line(err)}")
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
    fps = _fps(info)
    row0 = 0
    for group in range(parquet.metadata.num_row_groups):
        try:
            table = parquet.read_row_group(group, columns=[k for k in scalar_keys
                                                           if k in present], use_threads=False)
        except (pa.ArrowException, OSError) as err:
            problems.add("files", f"cannot read row group {group} of {rel}: {first_line(err)}")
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
        problems.add("files", f"cannot read row group {group} of {rel}: {first_line(err)}")
        return
    for row, episode in firsts:
        for key in keys:
            try:
                image = decode_image(table[key][row].as_py())
            except (OSError, TypeError, KeyError, ValueError) as err:
                problems.add("images", f"episode {episode}: {key!r} frame 0 cannot be decoded: "
                                       f"{first_line(err)}")
                continue
            shape = tuple(features[key]["shape"])
            if image.dtype != np.uint8 or tuple(image.shape) != shape:
                problems.add("images", f"episode {episode}: {key!r} decodes to {image.dtype} "
                                       f"{tuple(image.shape)}, info.json says uint8 {shape}")


def _check_videos(root: Path, info: dict, episodes: pa.Table, problems: _Problems) -> None:
    """Video files of every ``video`` feature: present, readable, covering their episodes.

    Per file: it opens, its frame size is the feature's, its duration reaches the last
    ``to_timestamp`` of its episodes; per episode: ``to_timestamp - from_timestamp`` is
    ``length / fps`` and its first frame decodes. MP4 files no episode refers to are reported
    (an interrupted write leaves them; the writer would not overwrite them).
    """
    fps = _fps(info)
    ep_index = episodes["episode_index"].to_numpy()
    length = episodes["length"].to_numpy()
    for key, ft in info["features"].items():
        if ft["dtype"] != "video":
            continue
        chunk, file, start, stop = (episodes[c].to_numpy() for c in video_columns(key))
        by_file: dict[tuple[int, int], list[int]] = {}
        for row, pair in enumerate(zip(chunk.tolist(), file.tolist(), strict=True)):
            by_file.setdefault(pair, []).append(row)
        paths = {pair: root / info["video_path"].format(video_key=key, chunk_index=pair[0],
                                                        file_index=pair[1])
                 for pair in by_file}
        folder = root / "videos" / key
        on_disk = {p.resolve() for p in folder.rglob("*.mp4")} if folder.is_dir() else set()
        for extra in sorted(on_disk - {p.resolve() for p in paths.values()}):
            problems.add("files", f"video file {extra.relative_to(root.resolve())} is not "
                                  f"referenced by any episode")
        for pair, rows in sorted(by_file.items()):
            path = paths[pair]
            rel = path.relative_to(root)
            if not path.is_file():
                problems.add("files", f"video file {rel} is missing (episodes "
                                      f"{ep_index[rows[0]]}..{ep_index[rows[-1]]})")
                continue
            try:
                probe = probe_video(path)
            except NdpError as err:
                problems.add("files", str(err).replace(str(path), str(rel)))
                continue
            if (probe.height, probe.width) != tuple(ft["shape"][:2]):
                problems.add("videos", f"{rel} is {probe.height}x{probe.width} px, info.json "
                                       f"says {ft['shape'][0]}x{ft['shape'][1]}")
                continue
            end = float(max(stop[r] for r in rows))
            if probe.duration_s + TIME_TOLERANCE_S < end:
                problems.add("videos", f"{rel} lasts {probe.duration_s:.4f} s, its episodes "
                                       f"reach {end:.4f} s")
            for row in rows:
                if fps and abs((stop[row] - start[row]) * fps - length[row]) > 1e-3 * fps:
                    problems.add("videos", f"episode {ep_index[row]}: {key!r} spans "
                                           f"{stop[row] - start[row]:.4f} s of {rel}, its "
                                           f"{length[row]} frames need {length[row] / fps:.4f} s")
                    continue
                if fps and start[row] + TIME_TOLERANCE_S < probe.duration_s:
                    try:
                        decode_frames(path, float(start[row]), 1, fps, ft["shape"])
                    except NdpError as err:
                        problems.add("images", f"episode {ep_index[row]}: {key!r} frame 0 "
                                               f"cannot be decoded: "
                                               f"{str(err).replace(str(path), str(rel))}")


@dataclass(frozen=True)
class ValidationReport:
    """What :func:`check_dataset` found.

    Attributes:
        problems: one line per problem (at most a few per kind, then a count); a dataset with
            problems is invalid (``ndp-il dataset validate`` exits 1).
        warnings: one line per doubtful but loadable part (image statistics that lerobot
            0.4.4's writer overflowed); they do not make the dataset invalid.
    """

    problems: list[str]
    warnings: list[str]


def _check_task_record(root: Path, info: dict, problems: _Problems) -> None:
    """The task ``meta/ndp_il.json`` names must be the task of the features (shapes, names)."""
    from ndp_il.data.robot_dataset import recorded_task, task_feature_problem

    try:
        meta = read_project_meta(root)
    except NdpError as err:
        problems.add("meta", str(err))
        return
    task = recorded_task(meta)
    features = info.get("features")
    if task is None or not isinstance(features, Mapping):
        return
    problem = task_feature_problem(features, task)
    if problem is not None:
        problems.add("meta", f"{PROJECT_META} names task {task}, but the features are not "
                             f"{task}'s: {problem}")


def check_dataset(root: str | Path) -> ValidationReport:
    """Check a dataset's files and values; return its problems and warnings.

    Checked: ``meta/info.json``, ``meta/tasks.parquet``, ``meta/stats.json`` and the episode
    table are present and readable; ``info.json`` holds counts for its totals, positive
    integers for ``fps`` and ``chunks_size``, positive file sizes, path templates lerobot can
    format; every data parquet file opens (a truncated file fails at
    its footer) and holds exactly the columns of ``info.json`` with matching types (vector
    lengths, value types, image structs; the first frame of every episode is decoded and its
    shape compared); every video file is present, opens, has the feature's frame size and
    lasts as long as its episodes, whose first frames decode (and no MP4 file is left
    unreferenced); float columns hold no NaN/inf; episode ranges are contiguous, lengths
    match, ``index`` runs ``0..N-1``, ``episode_index`` and ``frame_index`` match the episode
    table, timestamps are ``frame_index / fps``; the totals of ``info.json`` match; the task
    ``meta/ndp_il.json`` names is the task of the features (their shapes and entry names). Warned
    about: image and video statistics that cannot be those of pixels in ``[0, 1]``
    (:func:`ndp_il.data.stats.image_stats_problem`).

    Args:
        root: the dataset folder.

    Returns:
        The problems and warnings.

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
    warnings: list[str] = []
    info = _check_info(root, problems)
    if info is None:
        return ValidationReport(problems.result(), warnings)
    tasks = _check_tasks(root, info, problems)
    _check_task_record(root, info, problems)
    _check_stats(root, info, problems, warnings)
    episodes, consistent = _check_episodes(root, info, tasks, problems)
    if episodes is not None and episodes.num_rows:
        _check_data(root, info, episodes, consistent, None if tasks is None else len(tasks),
                    problems)
        _check_videos(root, info, episodes, problems)
    return ValidationReport(problems.result(), warnings)


def validate_dataset(root: str | Path) -> list[str]:
    """The problems of a dataset (empty = valid): :func:`check_dataset` without the warnings.

    Raises:
        NdpError: when ``root`` is not a dataset folder at all (see :func:`check_dataset`).
    """
    return check_dataset(root).problems
