import torch


def random_dmp_inputs(b, d, n, dtype=torch.float64, seed=0, weight_scale=50.0):
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(b, d, n, generator=gen, dtype=dtype) * weight_scale
    g = torch.randn(b, d, generator=gen, dtype=dtype)
    y0 = torch.randn(b, d, generator=gen, dtype=dtype)
    dy0 = torch.randn(b, d, generator=gen, dtype=dtype)
    return w, g, y0, dy0


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_digits(tmp_path_factory):
    """A 40-digit dataset (30 train / 10 test), written once per test session."""
    from ndp_il.data.digit_dataset import write_digit_dataset

    root = tmp_path_factory.mktemp("data") / "digits40"
    write_digit_dataset(root, num=40, seed=3, test_fraction=0.25, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_checkpoints(tiny_digits, tmp_path_factory):
    """One 2-epoch checkpoint per digit model, trained once per test session."""
    from ndp_il.training.loop import TrainConfig, train

    folder = tmp_path_factory.mktemp("checkpoints")
    config = TrainConfig(epochs=2, batch_size=10, eval_every=1)
    paths = {}
    for name in ("ndp", "cnn", "cnn-dmp"):
        paths[name] = folder / name
        train(name, tiny_digits, paths[name], config, progress=False)
    return paths


@pytest.fixture(scope="session")
def pick_demos(tmp_path_factory):
    """The tiny Pick dataset: six expert episodes (5 train, 1 validation), collected once per
    test session (copy it before changing it)."""
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    root = tmp_path_factory.mktemp("robot") / "pick6"
    collect("pick", root, 6, load_expert("pick").act, seed=0, progress=False)
    return root


@pytest.fixture
def small_filesystem(tmp_path):
    """``make(size_kb, read_only=False)`` -> a folder on a real tmpfs of that size, or None
    where this machine cannot mount one (tests then inject the same OS error instead)."""
    import os
    import subprocess

    mounted = []

    def make(size_kb: int, read_only: bool = False):
        folder = tmp_path / f"fs{len(mounted)}"
        folder.mkdir()
        options = f"size={size_kb}k" + (",ro" if read_only else "")
        if os.environ.get("NDP_IL_TEST_NO_MOUNT"):  # exercise the injected-error path
            return None
        try:
            result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs",
                                     str(folder)], capture_output=True)
        except OSError:  # no mount command
            return None
        if result.returncode != 0:
            return None
        mounted.append(folder)
        return folder

    yield make
    for folder in mounted:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


TRAINED_FIXTURES = {"tiny_checkpoints", "pick_checkpoints", "tiny_expert", "workspace"}
"""Fixtures that train a model or a PPO expert: a test using one is in the slow tier."""


def pytest_collection_modifyitems(config, items):
    """Mark every test that uses a trained fixture as slow (left out of `make test-fast`)."""
    for item in items:
        if TRAINED_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
