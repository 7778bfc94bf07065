"""Bulk reads of LeRobot v3.0 datasets into numpy arrays, with feature validation.

Per-frame access through ``LeRobotDataset.__getitem__`` (and ``delta_timestamps`` chunks) decodes
every image column of every row it touches, far too slow per trajectory. Training needs
whole trajectories, so this module reads the parquet columns directly with pyarrow and slices
them by the episode table's ``dataset_from_index``/``dataset_to_index``. The values are those
``LeRobotDataset`` returns (a test checks it). ``video`` features have no parquet column:
their frames are in MP4 files that the episode table points to (:func:`video_location`,
decoded by :mod:`ndp_il.data.video`).

Notation: an episode is one trajectory ``y`` of ``T + 1`` frames (``y0`` = frame 0).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from ndp_il.core.errors import NdpError
from ndp_il.core.inputs import peek_dataset
from ndp_il.data.video import VIDEO_COLUMNS, decode_frames

INFO_FILE = "meta/info.json"


@dataclass(frozen=True)
class DatasetLayout:
    """What ``meta/`` says about a dataset: info, the episode table and the data files."""

    root: Path
    info: dict
    episodes: pa.Table  # one row per episode, without the stats columns (with the videos')
    data_files: tuple[Path, ...]

    @property
    def features(self) -> dict[str, dict]:
        """The ``features`` of ``info.json``."""
        return self.info["features"]

    @property
    def num_episodes(self) -> int:
        """Number of episodes in the episode table."""
        return self.episodes.num_rows

    @property
    def video_keys(self) -> list[str]:
        """The features stored as video (``dtype: video``)."""
        return [k for k, ft in self.features.items() if ft.get("dtype") == "video"]

    def episode_bounds(self) -> np.ndarray:
        """``(E, 2)`` global frame ranges ``[from, to)`` of every episode, in episode order."""
        start = self.episodes["dataset_from_index"].to_numpy()
        stop = self.episodes["dataset_to_index"].to_numpy()
        return np.stack([start, stop], axis=1)


def _read_parquet(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except (pa.ArrowInvalid, OSError) as err:
        raise NdpError(f"cannot read {path}: {str(err).splitlines()[0]}") from None


def read_layout(root: str | Path) -> DatasetLayout:
    """Read ``meta/info.json`` and the episode table; raise :class:`NdpError` when broken."""
    root = Path(root)
    info = peek_dataset(root)  # the checks made before heavy imports, with the same words
    info_path = root / INFO_FILE
    if info.get("codebase_version") != "v3.0":
        raise NdpError(f"{root} is LeRobot format {info.get('codebase_version')}, need v3.0")
    episode_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not episode_files:
        raise NdpError(f"{root} has no episode metadata (meta/episodes/*/*.parquet)")
    wanted = ["episode_index", "length", "dataset_from_index", "dataset_to_index",
              "data/chunk_index", "data/file_index", "tasks"]
    videos = [k for k, ft in info["features"].items()
              if isinstance(ft, dict) and ft.get("dtype") == "video"]
    if videos and not isinstance(info.get("video_path"), str):
        raise NdpError(f"{info_path} has video features {videos} but no video_path")
    for key in videos:
        wanted += [f"videos/{key}/{name}" for name in VIDEO_COLUMNS]
    tables = []
    for path in episode_files:
        try:
            names = pq.read_schema(path).names
        except (pa.ArrowInvalid, OSError) as err:
            raise NdpError(f"cannot read {path}: {str(err).splitlines()[0]}") from None
        missing = [c for c in wanted if c not in names]
        if missing:
            raise NdpError(f"{path} lacks episode columns {missing}")
        tables.append(_read_parquet(path, wanted))
    episodes = pa.concat_tables(tables).sort_by("episode_index")
    if episodes.num_rows != info.get("total_episodes"):
        raise NdpError(f"{root}: info.json says {info.get('total_episodes')} episodes, "
                       f"the episode table has {episodes.num_rows}")
    pairs = sorted({(int(c), int(f)) for c, f in zip(
        episodes["data/chunk_index"].to_pylist(), episodes["data/file_index"].to_pylist(),
        strict=True)})
    data_files = tuple(root / info["data_path"].format(chunk_index=c, file_index=f)
                       for c, f in pairs)
    for path in data_files:
        if not path.is_file():
            raise NdpError(f"{root}: data file {path.relative_to(root)} is missing")
    return DatasetLayout(root, info, episodes, data_files)


def check_features(layout: DatasetLayout, required: Mapping[str, tuple[str, tuple[int, ...]]],
                   what: str) -> None:
    """Raise :class:`NdpError` unless every ``name: (dtype, shape)`` of ``required`` is present.

    Args:
        layout: the dataset.
        required: expected features; a dtype of ``"*"`` accepts any.
        what: what the dataset is for, for the message (e.g. "a digit dataset").
    """
    problems = []
    for name, (dtype, shape) in required.items():
        feature = layout.features.get(name)
        if feature is None:
            problems.append(f"missing {name!r}")
            continue
        if dtype != "*" and feature.get("dtype") != dtype:
            problems.append(f"{name!r} is {feature.get('dtype')}, expected {dtype}")
        if tuple(feature.get("shape", ())) != tuple(shape):
            problems.append(f"{name!r} has shape {tuple(feature.get('shape', ()))}, "
                            f"expected {tuple(shape)}")
    if problems:
        raise NdpError(f"{layout.root} is not {what}: " + "; ".join(problems))


def read_columns(layout: DatasetLayout, columns: Sequence[str]) -> dict[str, pa.ChunkedArray]:
    """Every frame of ``columns`` (plus ``index``), concatenated over data files in index order."""
    names = list(dict.fromkeys(["index", *columns]))
    tables = []
    for path in layout.data_files:
        table = _read_parquet(path, names)
        tables.append(table)
    table = pa.concat_tables(tables)
    index = table["index"].to_numpy()
    if len(index) != layout.info.get("total_frames") or \
            (len(index) and not np.array_equal(index, np.arange(len(index)))):
        raise NdpError(f"{layout.root}: data files hold {len(index)} frames with inconsistent "
                       f"indices, info.json says {layout.info.get('total_frames')}")
    return {name: table[name] for name in names}


def vector_frames(column: pa.ChunkedArray, dtype: str = "float32") -> np.ndarray:
    """A fixed-size-list (or scalar) column as an ``(n, k)`` (or ``(n,)``) numpy array."""
    array = column.combine_chunks()
    if pa.types.is_fixed_size_list(array.type) or pa.types.is_list(array.type):
        width = array.type.list_size if pa.types.is_fixed_size_list(array.type) else None
        flat = array.flatten().to_numpy(zero_copy_only=False)
        width = width or (len(flat) // max(len(array), 1))
        return flat.astype(dtype, copy=False).reshape(len(array), width)
    return array.to_numpy(zero_copy_only=False).astype(dtype, copy=False)


def decode_image(cell: Mapping) -> np.ndarray:
    """Decode one ``datasets.Image`` cell (``{bytes, path}``) into an ``(H, W, C)`` uint8 array."""
    image = np.asarray(Image.open(io.BytesIO(cell["bytes"])))
    return image[..., None] if image.ndim == 2 else image


def video_location(layout: DatasetLayout, position: int, key: str) -> tuple[Path, float]:
    """Where episode ``position`` (row of the episode table) of video feature ``key`` is.

    Returns:
        The MP4 file and the time of the episode's first frame in it (``from_timestamp``).
    """
    row = {name: layout.episodes[f"videos/{key}/{name}"][position].as_py()
           for name in ("chunk_index", "file_index", "from_timestamp")}
    path = layout.root / layout.info["video_path"].format(
        video_key=key, chunk_index=int(row["chunk_index"]), file_index=int(row["file_index"]))
    return path, float(row["from_timestamp"])


def episode_images(layout: DatasetLayout, key: str, frame: int = 0) -> np.ndarray:
    """Decode one frame (default the first) of image or video feature ``key`` per episode."""
    feature = layout.features[key]
    if feature.get("dtype") == "video":
        fps = int(layout.info["fps"])
        return np.stack([decode_frames(path, start + frame / fps, 1, fps, feature["shape"])[0]
                         for path, start in (video_location(layout, position, key)
                                             for position in range(layout.num_episodes))])
    rows = layout.episode_bounds()[:, 0] + frame
    cells = _cells_at(layout, key, rows)
    return np.stack([decode_image(cells[int(row)]) for row in rows])


def _cells_at(layout: DatasetLayout, key: str, rows: np.ndarray) -> dict[int, Mapping]:
    """The ``key`` cells of the frames with global ``index`` in ``rows``, batch by batch.

    An image column stores one encoded image per frame; a digit episode repeats its image on
    all 301 frames, which parquet's dictionary encoding keeps small on disk but arrow expands
    in memory (about 1 MB per episode). Reading it in batches and keeping only the wanted
    cells bounds the memory to one batch instead of the whole column.
    """
    cells: dict[int, Mapping] = {}
    for path in layout.data_files:
        try:
            batches = pq.ParquetFile(path).iter_batches(batch_size=4096, columns=["index", key])
            for batch in batches:
                index = batch.column(0).to_numpy()
                for position in np.flatnonzero(np.isin(index, rows)):
                    cells[int(index[position])] = batch.column(1)[int(position)].as_py()
        except (pa.ArrowInvalid, OSError) as err:
            raise NdpError(f"cannot read {path}: {str(err).splitlines()[0]}") from None
    missing = [int(row) for row in rows if int(row) not in cells]
    if missing:
        raise NdpError(f"{layout.root}: the data files hold no {key} for frames {missing[:5]}")
    return cells


def parse_range(text: str) -> range:
    """``"a:b"`` -> ``range(a, b)``, as lerobot's ``info.json`` splits write episode ranges."""
    try:
        start, stop = (int(part) for part in text.split(":"))
    except ValueError:
        raise NdpError(f"bad split range {text!r}; expected 'start:stop'") from None
    return range(start, stop)
