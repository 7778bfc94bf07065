"""LeRobot's own loader reads our video datasets with its default arguments (issue 21, 5).

lerobot 0.4.4 picks torchcodec as its default video backend whenever the package is
installed (``get_safe_default_codec``), even where torchcodec cannot load its FFmpeg shared
libraries; the environment therefore does not install it (``override-dependencies`` in
pyproject.toml) and lerobot falls back to PyAV, whose wheels bundle FFmpeg.
"""

import importlib.util

import pytest
import torch

from ndp_il.data.backend import torchcodec_loads


@pytest.fixture(scope="module")
def pick_video(tmp_path_factory):
    """One 5-step Pick episode by the shipped expert, its side camera stored as video."""
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    out = tmp_path_factory.mktemp("video_backend") / "pick"
    collect("pick", out, 1, load_expert("pick").act, seed=3, video=True, max_steps=5,
            progress=False)
    return out


def test_lerobots_default_video_backend_is_one_that_loads():
    from lerobot.configs.default import DatasetConfig
    from lerobot.datasets.video_utils import get_safe_default_codec

    default = get_safe_default_codec()
    # torchcodec installed but unable to load FFmpeg is what broke the default before
    assert importlib.util.find_spec("torchcodec") is None or torchcodec_loads()
    assert default == ("torchcodec" if torchcodec_loads() else "pyav")
    assert DatasetConfig(repo_id="local/x").video_backend == default  # lerobot-train's default


@pytest.mark.slow
def test_lerobot_dataset_with_default_arguments_reads_a_video_frame(pick_video):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/x", root=pick_video)
    videos = [key for key, f in ds.meta.features.items() if f["dtype"] == "video"]
    assert videos == ["observation.images.side"]
    key = videos[0]
    height, width, channels = ds.meta.features[key]["shape"]
    assert len(ds) == 5
    item = ds[0]
    image = item[key]
    assert image.shape == (channels, height, width) and channels == 3
    assert image.dtype == torch.float32
    assert 0.0 <= float(image.min()) and float(image.max()) <= 1.0
    assert float(image.std()) > 0.01  # a real picture, not a blank frame
    last = ds[len(ds) - 1][key]
    assert last.shape == image.shape
    # the default backend decodes the pixels an explicit PyAV does (the same ones here)
    explicit = LeRobotDataset("local/x", root=pick_video, video_backend="pyav")
    torch.testing.assert_close(explicit[0][key], image, atol=3 / 255, rtol=0)
