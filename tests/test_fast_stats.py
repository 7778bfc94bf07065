import warnings

import numpy as np
import pytest
from lerobot.datasets.compute_stats import get_feature_stats

from ndp_il.data.fast_stats import vector_stats


def random_feature(rng, kind):
    n, d = int(rng.integers(2, 400)), int(rng.integers(1, 40))
    if kind == "float32":
        return rng.normal(size=(n, d)).astype(np.float32) * float(10.0 ** rng.integers(-3, 6))
    if kind == "float64":
        return rng.normal(size=(n, d))
    if kind == "int64":
        return rng.integers(-5, 5, (n, d)).astype(np.int64)
    if kind == "bool":
        return rng.random((n, 1)) < 0.5
    if kind == "index":
        return np.arange(n, dtype=np.int64) + int(rng.integers(0, 10**7))
    if kind == "timestamp":
        return np.arange(n) / 20.0
    return np.full((n, d), 3.5, np.float32)  # constant


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["float32", "float64", "int64", "bool", "index", "timestamp",
                                  "constant"])
def test_vector_stats_are_bit_identical_to_lerobot(kind):
    rng = np.random.default_rng(abs(hash(kind)) % 2**32)
    for _ in range(40):
        array = random_feature(rng, kind)
        if array.shape[1:] == (1,) and rng.random() < 0.5:
            array = array[:, 0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            expected = get_feature_stats(array, axis=0, keepdims=array.ndim == 1)
        got = vector_stats(array)
        assert expected.keys() == got.keys()
        for key in expected:
            assert got[key].dtype == expected[key].dtype, (kind, key)
            assert got[key].shape == expected[key].shape, (kind, key)
            assert np.array_equal(got[key], expected[key]), (kind, key)
            assert np.array_equal(np.signbit(got[key]), np.signbit(expected[key])), (kind, key)


# ------------------------------------------------------- exact statistics over every frame
def test_quantiles_and_keys_are_lerobots():
    from lerobot.datasets.compute_stats import DEFAULT_QUANTILES

    from ndp_il.data.fast_stats import QUANTILE_KEYS, QUANTILES, STAT_KEYS

    assert list(QUANTILES) == list(DEFAULT_QUANTILES)
    expected = get_feature_stats(np.arange(10.0).reshape(5, 2), axis=0, keepdims=False)
    assert list(STAT_KEYS) == list(expected) and set(QUANTILE_KEYS) < set(expected)


@pytest.mark.parametrize("kind", ["float32", "float64", "int64", "bool", "constant"])
def test_exact_vector_stats_are_numpys_over_every_frame(kind):
    from ndp_il.data.fast_stats import QUANTILE_KEYS, QUANTILES, exact_vector_stats

    rng = np.random.default_rng(7)
    for _ in range(10):
        array = random_feature(rng, kind)
        got = exact_vector_stats(array)
        values = array.astype(np.float64)
        assert got["min"].dtype == array.dtype and got["max"].dtype == array.dtype
        np.testing.assert_array_equal(got["min"], array.min(axis=0))
        np.testing.assert_array_equal(got["max"], array.max(axis=0))
        np.testing.assert_allclose(got["mean"], values.mean(axis=0), rtol=1e-13, atol=1e-300)
        np.testing.assert_allclose(got["std"], values.std(axis=0), rtol=1e-13, atol=1e-300)
        for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
            np.testing.assert_array_equal(got[key], np.quantile(values, q, axis=0))
        assert got["count"].tolist() == [len(array)]
    scalar = exact_vector_stats(np.array([3.0, 1.0, 2.0]))
    assert scalar["mean"].shape == (1,) and scalar["q50"].tolist() == [2.0]
    single = exact_vector_stats(np.array([[1.5, 2.0]], np.float32))  # lerobot: quantiles = mean
    assert single["q01"].tolist() == single["mean"].tolist() == [1.5, 2.0]
    with pytest.raises(ValueError, match="no frames"):
        exact_vector_stats(np.zeros((0, 3)))


def test_pixel_counts_stats_are_numpys_of_every_pixel_and_the_writers():
    from ndp_il.data.fast_stats import QUANTILE_KEYS, QUANTILES, channel_counts, pixel_counts_stats
    from ndp_il.data.writer import counts_stats

    rng = np.random.default_rng(3)
    frames = np.concatenate([rng.integers(0, 256, (5, 6, 7, 3)),
                             rng.integers(40, 60, (4, 6, 7, 3))]).astype(np.uint8)
    frames[..., 2] = 17  # a constant channel
    counts = channel_counts(frames)
    assert counts.shape == (3, 256) and counts.sum() == frames.size
    np.testing.assert_array_equal(channel_counts(frames[:1], weight=4),
                                  channel_counts(np.repeat(frames[:1], 4, axis=0)))
    got = pixel_counts_stats(counts, len(frames))
    pixels = frames.reshape(-1, 3).astype(np.float64) / 255.0
    for key, value in got.items():
        assert value.shape == ((1,) if key == "count" else (3, 1, 1)), key
    np.testing.assert_allclose(got["mean"].reshape(-1), pixels.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(got["std"].reshape(-1), pixels.std(axis=0), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_array_equal(got["min"].reshape(-1), pixels.min(axis=0))
    np.testing.assert_array_equal(got["max"].reshape(-1), pixels.max(axis=0))
    for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
        np.testing.assert_allclose(got[key].reshape(-1), np.quantile(pixels, q, axis=0),
                                   rtol=1e-12, atol=1e-15)
    assert got["count"].tolist() == [9]
    writers = counts_stats(counts, len(frames))  # what the dataset writer uses per episode
    assert writers.keys() == got.keys()
    for key in got:
        np.testing.assert_array_equal(got[key], writers[key])
    with pytest.raises(ValueError, match="no pixels"):
        pixel_counts_stats(np.zeros((3, 256), np.int64), 0)
