"""lerobot's per-episode feature statistics, bit-identical, without its per-dimension loops.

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

Notation: ``x (n, d)`` the frames of one feature in one episode (``(n,)`` for scalars).
"""

from __future__ import annotations

import numpy as np
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    _reshape_stats_by_axis,
    get_feature_stats,
)

NUM_BINS = 5000  # RunningQuantileStats' default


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
    for q in DEFAULT_QUANTILES:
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
