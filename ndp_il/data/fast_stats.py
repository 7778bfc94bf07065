"""Feature statistics in lerobot's layout: per episode as lerobot computes them, or exact.

Two kinds, both in lerobot 0.4.4's layout (``min, max, mean, std, count`` and the quantiles
``q01, q10, q50, q90, q99`` of :data:`QUANTILES`):

- :func:`vector_stats`, lerobot's per-episode statistics of a vector feature, bit-identical,
  without its per-dimension loops (what :class:`ndp_il.data.writer.LeRobotWriter` writes);
- :func:`exact_vector_stats` and :func:`pixel_counts_stats`, exact float64 statistics of a
  feature over every frame of a dataset (what ``ndp-il dataset stats --recompute`` writes,
  :mod:`ndp_il.data.stats`).

lerobot 0.4.4 computes an episode's stats of a vector feature with ``get_feature_stats(x,
axis=0, ...)``: min, max, mean, std and quantiles q01..q99 from a 5,000-bin histogram per
dimension, built and searched one dimension and one quantile at a time, which costs more than
simulating a short robot episode. :func:`vector_stats` returns the same
dict with the same float64 values: it calls the same numpy reductions for min/max/mean/std
and the same ``np.linspace`` per dimension for the bin edges, counts the histogram with one
``searchsorted`` (integer counts, so exact whatever the method) and takes the cumulative sums
once per dimension instead of once per quantile (integer-valued float64 sums: exact). The
interpolation is the same IEEE arithmetic, element-wise. A test compares it with lerobot's
function on many random arrays of every dtype.

The exact statistics have no histogram: ``mean`` and ``std`` (the population std) are numpy's
two-pass float64 reductions, the quantiles numpy's default (linear) interpolation between the
sorted values, ``count`` the number of frames. Images are counted per channel and pixel value
(:func:`channel_counts`), so the statistics of every frame cost 256 numbers per channel;
they are scaled to ``[0, 1]`` and shaped ``(C, 1, 1)`` as lerobot's image statistics are.

lerobot is imported only when :func:`vector_stats` needs it, so the exact statistics (and
``ndp-il dataset validate``, which checks image statistics) do not pay its start-up time.

Notation: ``x (n, d)`` the frames of one feature (``(n,)`` for scalars); ``C`` channels.
"""

from __future__ import annotations

import numpy as np

NUM_BINS = 5000  # RunningQuantileStats' default
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # lerobot 0.4.4's DEFAULT_QUANTILES (a test checks)
QUANTILE_KEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)  # q01, q10, q50, q90, q99
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)  # lerobot's, in its order
PIXEL_MAX = 255.0  # lerobot divides uint8 image statistics by it


def _histogram_counts(column: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """``np.histogram(column, bins=edges)[0]`` as float64.

    Bin ``i`` holds ``edges[i] <= x < edges[i + 1]``; the last bin is closed on the right.
    """
    index = np.searchsorted(edges, column, side="right") - 1
    index[index == len(edges) - 1] = len(edges) - 2
    inside = (index >= 0) & (column <= edges[-1])
    return np.bincount(index[inside], minlength=len(edges) - 1).astype(np.float64)


def vector_stats(array: np.ndarray) -> dict[str, np.ndarray]:
    """``get_feature_stats(array, axis=0, keepdims=array.ndim == 1)``, bit-identical, faster."""
    from lerobot.datasets.compute_stats import _reshape_stats_by_axis, get_feature_stats

    keepdims = array.ndim == 1
    if len(array) < 2 or array.ndim > 2:
        return get_feature_stats(array, axis=0, keepdims=keepdims)
    batch = array.reshape(-1, 1) if array.ndim == 1 else array
    count = batch.shape[0]
    # RunningQuantileStats.update on a fresh object, step by step
    mean = np.mean(batch, axis=0)
    mean_of_squares = np.mean(batch**2, axis=0)
    minimum = np.min(batch, axis=0)
    maximum = np.max(batch, axis=0)
    mean += (np.mean(batch, axis=0) - mean) * (count / count)
    mean_of_squares += (np.mean(batch**2, axis=0) - mean_of_squares) * (count / count)
    stats = {
        "min": minimum.copy(),
        "max": maximum.copy(),
        "mean": mean.copy(),
        "std": np.sqrt(np.maximum(0, mean_of_squares - mean**2)),
        "count": np.array([count]),
    }
    edges = np.stack([np.linspace(minimum[i] - 1e-10, maximum[i] + 1e-10, NUM_BINS + 1)
                      for i in range(batch.shape[1])])  # (d, bins + 1), as lerobot per dim
    cumsum = np.cumsum(np.stack([_histogram_counts(batch[:, i], edges[i])
                                 for i in range(batch.shape[1])]), axis=1)  # (d, bins)
    rows = np.arange(batch.shape[1])
    for q in QUANTILES:
        target = q * count
        idx = (cumsum < target).sum(axis=1)  # np.searchsorted(row, target), row by row
        inner = np.clip(idx, 1, NUM_BINS - 1)
        before = cumsum[rows, inner - 1]
        in_bin = cumsum[rows, inner] - before
        left, right = edges[rows, inner], edges[rows, inner + 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            interpolated = left + (target - before) / in_bin * (right - left)
        value = np.where(in_bin == 0, left, interpolated)
        value = np.where(idx == 0, edges[:, 0], value)
        value = np.where(idx >= NUM_BINS, edges[:, -1], value)
        interpolated_any = ((idx > 0) & (idx < NUM_BINS) & (in_bin != 0)).any()
        if not interpolated_any:  # lerobot's array of edge scalars keeps the edges' dtype
            value = value.astype(edges.dtype)
        stats[f"q{int(q * 100):02d}"] = value
    return _reshape_stats_by_axis(stats, 0, keepdims, array.shape)


def exact_vector_stats(array: np.ndarray) -> dict[str, np.ndarray]:
    """Exact statistics of ``(n, d)`` (or ``(n,)``) frames over every frame, in float64.

    ``min`` and ``max`` keep the frames' dtype (lerobot writes ``false``/``true`` for bool
    features, integers for integer ones); ``mean``, ``std`` (population) and the quantiles
    (numpy's linear interpolation) are float64 of shape ``(d,)`` (``(1,)`` for scalars);
    ``count`` is ``[n]``.

    Raises:
        ValueError: for no frames.
    """
    if len(array) == 0:
        raise ValueError("no frames to compute statistics of")
    frames = array.reshape(len(array), -1)
    values = frames.astype(np.float64)
    stats = {"min": frames.min(axis=0), "max": frames.max(axis=0),
             "mean": values.mean(axis=0), "std": values.std(axis=0),
             "count": np.array([len(frames)])}
    for key, row in zip(QUANTILE_KEYS, np.quantile(values, QUANTILES, axis=0), strict=True):
        stats[key] = row
    return stats


def channel_counts(images: np.ndarray, weight: int = 1) -> np.ndarray:
    """``(C, 256)`` int64 counts of every pixel value per channel of ``(..., C)`` uint8 images.

    Args:
        images: frames ``(n, H, W, C)`` (or one ``(H, W, C)`` frame), channels last.
        weight: how many times each frame counts (a frame repeated over an episode).
    """
    channels = images.shape[-1]
    flat = images.reshape(-1, channels)
    return np.stack([np.bincount(flat[:, c], minlength=256)
                     for c in range(channels)]).astype(np.int64) * int(weight)


def pixel_counts_stats(counts: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Exact per-channel statistics in ``[0, 1]`` of pixels given as value counts.

    Args:
        counts: ``(C, 256)`` how many pixels of each channel have each uint8 value.
        frames: the number of frames counted (lerobot's ``count``).

    Returns:
        lerobot's image stats layout: every array but ``count`` of shape ``(C, 1, 1)``, values
        ``v / 255``; the quantiles those of numpy's linear interpolation between the sorted
        pixel values, ``std`` the population std, as if every pixel had been listed.

    Raises:
        ValueError: when a channel has no pixels.
    """
    counts = np.asarray(counts, dtype=np.int64)
    total = counts.sum(axis=1)  # pixels per channel
    if (total <= 0).any():
        raise ValueError("no pixels to compute statistics of")
    values = np.arange(counts.shape[1], dtype=np.float64) / PIXEL_MAX
    mean = counts @ values / total
    var = (counts * (values[None, :] - mean[:, None]) ** 2).sum(axis=1) / total
    present = counts > 0
    cumsum = np.cumsum(counts, axis=1)  # cumsum[c, v]: pixels with value <= v

    def sorted_value(rank: np.ndarray) -> np.ndarray:  # value of each channel's rank-th pixel
        return values[(cumsum <= rank[:, None]).sum(axis=1)]

    stats = {"min": values[np.argmax(present, axis=1)],
             "max": values[counts.shape[1] - 1 - np.argmax(present[:, ::-1], axis=1)],
             "mean": mean, "std": np.sqrt(var), "count": np.array([int(frames)])}
    for q, key in zip(QUANTILES, QUANTILE_KEYS, strict=True):
        position = (total - 1) * q
        below = np.floor(position).astype(np.int64)
        low = sorted_value(below)
        high = sorted_value(np.minimum(below + 1, total - 1))
        stats[key] = low + (high - low) * (position - below)
    return {k: v if k == "count" else v.reshape(-1, 1, 1) for k, v in stats.items()}
