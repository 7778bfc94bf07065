import os
import subprocess
import sys

from ndp_il.data.backend import torchcodec_loads, video_backend


def test_importing_the_package_makes_the_hub_offline():
    code = "import os; os.environ.pop('HF_HUB_OFFLINE', None); import ndp_il; " \
           "print(os.environ['HF_HUB_OFFLINE'])"
    env = {k: v for k, v in os.environ.items() if k != "HF_HUB_OFFLINE"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "1"


def test_video_backend_is_one_that_loads():
    backend = video_backend()
    assert backend in ("torchcodec", "pyav")
    if backend == "pyav":
        assert not torchcodec_loads()
        import av  # PyAV must then be importable

        assert av.__version__


def test_lerobot_dataset_roundtrip_offline(tmp_path):
    """lerobot 0.4.4 writes and reads a local dataset with no network (HF_HUB_OFFLINE=1)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert os.environ["HF_HUB_OFFLINE"] == "1"
    features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
                "action": {"dtype": "float32", "shape": (2,), "names": None}}
    root = tmp_path / "tiny"
    ds = LeRobotDataset.create("local/tiny", fps=10, features=features, root=root,
                               use_videos=False)
    for i in range(3):
        ds.add_frame({"observation.state": np.full(2, i, np.float32),
                      "action": np.full(2, i + 1, np.float32), "task": "count"})
    ds.save_episode()
    ds.finalize()
    loaded = LeRobotDataset("local/tiny", root=root, video_backend=video_backend())
    assert loaded.num_frames == 3 and loaded.num_episodes == 1
    assert float(loaded[2]["action"][0]) == 3.0
    assert loaded[0]["task"] == "count"
