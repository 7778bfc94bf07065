"""Smoothness of a trajectory: its jerk, the third time derivative of the position.

Notation: trajectories ``y (E, T + 1, 2)`` in px sampled at ``fps`` points per second (the
dataset's fps), ``dt = 1 / fps``. The jerk is estimated by the third forward difference,
``j_t = (y_{t+3} - 3 y_{t+2} + 3 y_{t+1} - y_t) / dt^3`` (px / s^3, ``t = 0 .. T - 3``),
which is exact for cubic paths. Per trajectory the *mean squared jerk* is the mean over
``t`` of ``|j_t|^2`` (summed over the two coordinates), in (px / s^3)^2; tables report its
square root, the RMS jerk in px / s^3, so that it reads in the unit of a jerk.

The metric answers the question the paper's error alone leaves open: whether a model's
trajectories are as smooth as the demonstrations (min-jerk strokes), which a robot with
acceleration limits needs (a per-point regression can be close on average and still jitter).
"""

from __future__ import annotations

import numpy as np

from ndp_il.core.errors import NdpError


def mean_squared_jerk(y: np.ndarray, fps: float) -> np.ndarray:
    """Per trajectory the mean over time of ``|d^3 y / dt^3|^2``, (px / s^3)^2.

    Args:
        y: ``(E, T + 1, D)`` positions (px), or one ``(T + 1, D)`` trajectory.
        fps: Samples per second.

    Returns:
        ``(E,)`` float64 (a 0-d array for one trajectory).

    Raises:
        NdpError: For fewer than 4 points, a non-positive fps or non-finite positions.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim not in (2, 3) or y.shape[-2] < 4:
        raise NdpError(f"the jerk needs trajectories (E, T + 1, D) with at least 4 points, "
                       f"got shape {y.shape}")
    if not fps > 0:
        raise NdpError(f"fps must be > 0, got {fps}")
    if not np.isfinite(y).all():
        raise NdpError("trajectories contain NaN or inf")
    jerk = np.diff(y, n=3, axis=-2) * float(fps) ** 3
    return (jerk ** 2).sum(axis=-1).mean(axis=-1)


def rms_jerk(y: np.ndarray, fps: float) -> float:
    """The RMS jerk of a set of trajectories: ``sqrt`` of their mean squared jerk, px / s^3."""
    return float(np.sqrt(np.mean(mean_squared_jerk(y, fps))))
