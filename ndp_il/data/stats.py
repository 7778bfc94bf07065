"""``ndp-il dataset stats``: a dataset's ``meta/stats.json`` checked, and recomputed exactly.

Statistics written by lerobot 0.4.4's own writer (``LeRobotDataset.create`` / ``add_frame`` /
``save_episode``) are wrong for images: its running statistics square uint8 pixels without a
cast (``batch**2`` wraps around at 256), so an image's ``std`` comes out orders of magnitude
too small (often exactly 0), and a quantile that falls in the lowest histogram bin is that
bin's lower edge ``(min - 1e-10) / 255``, below ``min`` (``-3.9e-13`` for black pixels).
Normalising images with those numbers blows them up. :func:`image_stats_problem` names what
is implausible in a feature's image statistics (``ndp-il dataset validate`` prints it as a
warning), :func:`recompute_stats` replaces ``meta/stats.json`` with correct statistics:

- the keys and layout lerobot writes: one entry per feature of ``info.json`` (string features
  have none), each ``min, max, mean, std, count, q01, q10, q50, q90, q99``; vector features
  ``(d,)`` arrays (``min``/``max`` in the feature's dtype), image and video features per
  channel, values scaled to ``[0, 1]``, of shape ``(C, 1, 1)``;
- computed exactly, in float64, over every frame of the dataset
  (:func:`ndp_il.data.fast_stats.exact_vector_stats`,
  :func:`ndp_il.data.fast_stats.pixel_counts_stats`); no frame is subsampled: images are
  counted per channel and pixel value, a frame repeated over consecutive rows is decoded once
  and counted as often as it appears, and video frames are those decoded from the MP4 files
  (what a loader sees); ``count`` is the number of frames;
- written as the dataset writer writes it (features in ``info.json`` order, 4-space JSON),
  so the same dataset gives the same bytes.

These are the dataset's statistics, not lerobot's per-episode approximations: the quantiles
are exact (lerobot's are a count-weighted mean of per-episode 5,000-bin histogram quantiles,
which :class:`~ndp_il.data.writer.LeRobotWriter` reproduces bit for bit), so recomputing the
statistics of a dataset ndp-il wrote changes its quantiles slightly and its image ``count``.

Notation (episodes, frames, features) as in :mod:`ndp_il.data.episodes`.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa

from ndp_il.core.atomic import FOLDER, TMP_MARK, atomic_output, replace_text
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.data.episodes import STATS_FILE, episode_feature, iter_episodes
from ndp_il.data.fast_stats import (
    QUANTILE_KEYS,
    STAT_KEYS,
    channel_counts,
    exact_vector_stats,
    pixel_counts_stats,
)
from ndp_il.data.reader import (
    DatasetLayout,
    decode_image,
    read_columns,
    read_layout,
    vector_frames,
)

IMAGE_DTYPES = ("image", "video")
NUMERIC_DTYPES = ("bool", "float16", "float32", "float64", "int8", "int16", "int32", "int64",
                  "uint8", "uint16", "uint32", "uint64")
EDGE_TOLERANCE = 1e-14  # lerobot's bin edges sit 1e-10 / 255 = 3.9e-13 outside min and max
SPREAD_FACTOR = 0.1  # std >= sqrt(0.05) (q90 - q10) for any distribution; warn below 0.1 x


def _channels(value: object, channels: int) -> np.ndarray | None:
    """A stat as ``(channels,)`` float64, or None when it is not numeric of that size."""
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    return array if array.size == channels else None


def image_stats_problem(stats: object, channels: int) -> str | None:
    """What is implausible in one image feature's statistics (None: they are plausible).

    Per-channel statistics of pixels scaled to ``[0, 1]`` obey: every value lies in
    ``[0, 1]``, ``std <= 0.5``, ``min <= mean, q01 .. q99 <= max``, ``std > 0`` unless
    ``min == max``, and ``std >= sqrt(0.05) (q90 - q10)`` (at least 10 % of the pixels lie
    at or below ``q10`` and 10 % at or above ``q90``); the last is checked with a margin of
    over 2 (``std >= 0.1 (q90 - q10)``), since lerobot's quantiles are approximate (and
    averaged over episodes, which keeps the bound). lerobot 0.4.4's
    overflowed statistics break it (``std`` 0 or ~1e-4 with ``q10..q90`` spanning most of
    ``[0, 1]``), as do quantiles at the bin edge below ``min``.

    Args:
        stats: the feature's entry of ``meta/stats.json``.
        channels: the feature's channels ``C`` (the last entry of its shape).

    Returns:
        A short reason, e.g. ``"std = [8.58e-05] is too small for q10..q90 = [0.0843]..[0.908]"``.
    """
    if not isinstance(stats, Mapping):
        return "the entry is not a JSON object"
    arrays = {key: _channels(stats[key], channels) for key in STAT_KEYS
              if key != "count" and key in stats}
    bad = [key for key, value in arrays.items() if value is None]
    if bad:
        return f"{', '.join(bad)} are not {channels} per-channel numbers (shape (C, 1, 1))"
    for key, value in arrays.items():
        if not np.isfinite(value).all():
            return f"{key} is not finite"
    for key, value in arrays.items():
        if (value < 0).any() or (value > 1).any():
            return (f"{key} = {_shown(value)} is outside [0, 1] (pixel statistics are scaled "
                    f"by 1/255)")
    low, high, std = arrays.get("min"), arrays.get("max"), arrays.get("std")
    if std is not None and (std > 0.5).any():
        return f"std = {_shown(std)} exceeds 0.5, the largest std of values in [0, 1]"
    if low is not None and high is not None:
        for key in ("mean", *QUANTILE_KEYS):
            value = arrays.get(key)
            if value is None:
                continue
            if (value < low - EDGE_TOLERANCE).any():
                return f"{key} = {_shown(value)} is below min = {_shown(low)}"
            if (value > high + EDGE_TOLERANCE).any():
                return f"{key} = {_shown(value)} is above max = {_shown(high)}"
        if std is not None and ((std == 0) & (high > low)).any():
            return f"std = {_shown(std)} but min {_shown(low)} < max {_shown(high)}"
    q10, q90 = arrays.get("q10"), arrays.get("q90")
    if std is not None and q10 is not None and q90 is not None \
            and (std < SPREAD_FACTOR * (q90 - q10)).any():
        return f"std = {_shown(std)} is too small for q10..q90 = {_shown(q10)}..{_shown(q90)}"
    return None


def _shown(values: np.ndarray) -> str:
    text = ", ".join(f"{v:.3g}" for v in values[:4])
    return f"[{text}{', ...' if len(values) > 4 else ''}]"


def stats_warnings(features: Mapping[str, Mapping], stats: Mapping) -> list[str]:
    """One line per image or video feature whose statistics are implausible.

    Args:
        features: the ``features`` of ``info.json``.
        stats: the content of ``meta/stats.json``.
    """
    lines = []
    for name, feature in features.items():
        if feature.get("dtype") not in IMAGE_DTYPES or name not in stats:
            continue
        shape = feature.get("shape") or [0]
        reason = image_stats_problem(stats[name], int(shape[-1]))
        if reason:
            lines.append(f"{STATS_FILE}: {name!r} image statistics are implausible: {reason} "
                         f"(lerobot 0.4.4's writer overflows uint8 pixels; fix with ndp-il "
                         f"dataset stats --recompute)")
    return lines


# --------------------------------------------------------------------------- computation
def _image_counts(layout: DatasetLayout, key: str) -> tuple[np.ndarray, int]:
    """``(C, 256)`` pixel-value counts over every frame of image or video feature ``key``."""
    feature = layout.features[key]
    shape = tuple(feature["shape"])
    counts = np.zeros((shape[-1], 256), dtype=np.int64)
    frames = 0
    for episode in iter_episodes(layout, [key]):
        if feature["dtype"] == "video":
            images = episode_feature(layout, episode, key)
            counts += channel_counts(images)
            frames += len(images)
            continue
        column = episode.table[key].combine_chunks()
        blobs = column.field("bytes").to_pylist()
        start = 0
        while start < len(blobs):  # runs of one repeated frame are decoded once
            stop = start + 1
            while stop < len(blobs) and blobs[stop] == blobs[start]:
                stop += 1
            if blobs[start] is None:
                raise NdpError(f"{layout.root}: episode {episode.episode_index}: {key!r} frame "
                               f"{start} has no image bytes")
            try:
                image = decode_image({"bytes": blobs[start]})
            except OSError as err:
                raise NdpError(f"{layout.root}: episode {episode.episode_index}: {key!r} frame "
                               f"{start} cannot be decoded: {err}") from None
            if tuple(image.shape) != shape:
                raise NdpError(f"{layout.root}: episode {episode.episode_index}: {key!r} frame "
                               f"{start} is {tuple(image.shape)}, info.json says {shape}")
            counts += channel_counts(image, weight=stop - start)
            start = stop
        frames += len(blobs)
    return counts, frames


def compute_stats(root: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Exact statistics of every feature over every frame (the module doc says how).

    Returns:
        ``{feature: {stat: array}}`` in ``info.json`` feature order and lerobot's stat order.

    Raises:
        NdpError: for an unreadable dataset, one without frames, a feature with NaN or inf
            values, or a feature whose statistics lerobot does not define here (a
            multi-dimensional non-image array).
    """
    layout = read_layout(root)
    if not layout.info.get("total_frames"):
        raise NdpError(f"{layout.root} has no frames to compute statistics of")
    stats: dict[str, dict[str, np.ndarray]] = {}
    for name, feature in layout.features.items():
        dtype, shape = feature.get("dtype"), tuple(feature.get("shape") or ())
        if dtype == "string":
            continue
        if dtype in IMAGE_DTYPES:
            counts, frames = _image_counts(layout, name)
            stats[name] = pixel_counts_stats(counts, frames)
            continue
        if dtype not in NUMERIC_DTYPES or len(shape) != 1:
            raise NdpError(f"{layout.root}: cannot compute statistics of feature {name!r} "
                           f"({dtype} {list(shape)}): only vectors, images and videos")
        try:
            column = read_columns(layout, [name])[name]
        except (pa.ArrowException, KeyError) as err:
            raise NdpError(f"{layout.root}: cannot read feature {name!r}: {err}") from None
        values = vector_frames(column, dtype)
        values = values.reshape(len(values), -1)
        if values.shape[1] != shape[0]:
            raise NdpError(f"{layout.root}: feature {name!r} has {values.shape[1]} values per "
                           f"frame, info.json says {shape[0]}")
        if values.dtype.kind == "f" and not np.isfinite(values).all():
            raise NdpError(f"{layout.root}: feature {name!r} has NaN or inf values; its "
                           f"statistics would be too (see ndp-il dataset validate)")
        stats[name] = exact_vector_stats(values)
    return stats


def stats_text(stats: Mapping[str, Mapping[str, np.ndarray]]) -> str:
    """``meta/stats.json`` text: lists of numbers, 4-space indents, as lerobot writes it."""
    def plain(value: object) -> object:
        if isinstance(value, np.ndarray | np.generic):
            return value.tolist()
        return value

    data = {name: {key: plain(value) for key, value in entry.items()}
            for name, entry in stats.items()}
    for name, entry in data.items():
        for key, value in entry.items():
            flat = np.asarray(value, dtype=np.float64).reshape(-1)
            if not all(math.isfinite(v) for v in flat):
                raise NdpError(f"the statistics {name}/{key} are not finite")
    return json.dumps(data, indent=4, ensure_ascii=False)


def recompute_stats(root: str | Path, out: str | Path | None = None, *, in_place: bool = False,
                    overwrite: bool = False) -> Path:
    """Write correct statistics: a copy of the dataset at ``out``, or ``meta/stats.json`` in place.

    Args:
        root: the dataset.
        out: folder for a copy of the dataset with the new ``meta/stats.json`` (written
            through :func:`ndp_il.core.atomic.atomic_output`: a temporary sibling, then a rename).
        in_place: replace ``root/meta/stats.json`` (atomically, nothing else is touched)
            instead of writing a copy.
        overwrite: replace an existing ``out``.

    Returns:
        The dataset written (``out``, or ``root`` in place).

    Raises:
        NdpError: for neither or both of ``out`` and ``in_place``, a refused ``out``, or a
            dataset whose statistics cannot be computed (:func:`compute_stats`).
    """
    if (out is None) == (not in_place):
        raise OptionError(f"give either an output folder ({param('out')}) or "
                          f"{param('in_place', True)}, "
                       "not both or neither")
    root = Path(root)
    text = stats_text(compute_stats(root))
    if in_place:
        replace_text(root / STATS_FILE, text)
        return root
    ignore = shutil.ignore_patterns(f"*{TMP_MARK}*")  # another write's temporary folders
    with atomic_output(out, overwrite=overwrite, kind=FOLDER, inputs=[root]) as tmp:
        shutil.copytree(root, tmp, ignore=ignore)
        replace_text(tmp / STATS_FILE, text)
    return Path(out)


def read_stats(root: str | Path) -> dict:
    """The content of ``meta/stats.json`` ({} when absent).

    Raises:
        NdpError: when it is not a JSON object.
    """
    path = Path(root) / STATS_FILE
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as err:
        raise NdpError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise NdpError(f"{path} is not a JSON object")
    return data
