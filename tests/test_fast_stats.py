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
