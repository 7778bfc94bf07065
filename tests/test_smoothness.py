import numpy as np
import pytest

from ndp_il.core.errors import NdpError
from ndp_il.evaluation.smoothness import mean_squared_jerk, rms_jerk


def test_a_cubic_has_its_exact_jerk_and_a_line_none():
    fps = 100.0
    t = np.arange(301) / fps
    line = np.stack([3 * t + 1, -2 * t], axis=-1)
    cubic = np.stack([t ** 3, 2 * t ** 3], axis=-1)  # jerks 6 and 12 px/s^3
    msj = mean_squared_jerk(np.stack([line, cubic]), fps)
    assert msj[0] == pytest.approx(0.0, abs=1e-6)
    assert msj[1] == pytest.approx(6 ** 2 + 12 ** 2, rel=1e-6)
    assert rms_jerk(cubic[None], fps) == pytest.approx(np.sqrt(180), rel=1e-6)


def test_jitter_raises_the_jerk_and_it_scales_with_fps_cubed():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 101)
    smooth = np.stack([10 * t ** 2, 5 * t], axis=-1)
    noisy = smooth + rng.normal(0, 0.1, smooth.shape)
    assert rms_jerk(noisy[None], 100) > 100 * rms_jerk(smooth[None], 100) + 1
    assert mean_squared_jerk(noisy, 200) == pytest.approx(64 * mean_squared_jerk(noisy, 100))


def test_bad_trajectories_are_refused_in_one_line():
    with pytest.raises(NdpError, match="at least 4 points"):
        mean_squared_jerk(np.zeros((2, 3, 2)), 100)
    with pytest.raises(NdpError, match="fps must be > 0"):
        mean_squared_jerk(np.zeros((2, 10, 2)), 0)
    with pytest.raises(NdpError, match="NaN or inf"):
        mean_squared_jerk(np.full((1, 10, 2), np.nan), 100)
