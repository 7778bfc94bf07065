import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.data.backend import video_backend
from ndp_il.data.writer import LeRobotWriter
from ndp_il.errors import NdpError

FEATURES = {
    "observation.image": {"dtype": "image", "shape": (16, 16, 3),
                          "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    "label": {"dtype": "int64", "shape": (1,), "names": None},
}
TASKS = ["write the digit 1", "write the digit 2", "write the digit 1"]


def make_episodes(seed=0, lengths=(30, 7, 25), size=16):
    rng = np.random.default_rng(seed)
    episodes = []
    for i, n in enumerate(lengths):
        if i == 1:  # an image that changes every frame
            images = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
        else:  # a static image, as in the digit datasets
            gray = rng.integers(0, 256, (size, size, 1), dtype=np.uint8).repeat(3, -1)
            images = np.repeat(gray[None], n, 0)
        episodes.append({
            "observation.image": images,
            "observation.state": rng.normal(size=(n, 2)).astype(np.float32),
            "action": rng.normal(size=(n, 2)).astype(np.float32),
            "label": np.full((n, 1), i, np.int64),
        })
    return episodes


def load(root):
    return LeRobotDataset("local/ndp-il", root=root, video_backend=video_backend())


def assert_same_items(a, b):
    assert len(a) == len(b)
    for i in range(len(a)):
        x, y = a[i], b[i]
        assert x.keys() == y.keys()
        for key in x:
            if isinstance(x[key], torch.Tensor):
                assert torch.equal(x[key], y[key]), (i, key)
            else:
                assert x[key] == y[key], (i, key)


def test_writer_matches_the_stock_lerobot_writer(tmp_path):
    episodes = make_episodes()
    stock = LeRobotDataset.create("local/ndp-il", fps=10, features=FEATURES,
                                  root=tmp_path / "stock", use_videos=False)
    for episode, task in zip(episodes, TASKS, strict=True):
        for i in range(len(episode["action"])):
            stock.add_frame({**{k: v[i] for k, v in episode.items()}, "task": task})
        stock.save_episode()
    stock.finalize()

    with LeRobotWriter.create(tmp_path / "fast", fps=10, features=FEATURES) as writer:
        for episode, task in zip(episodes, TASKS, strict=True):
            writer.add_episode(episode, task)

    for name in ("meta/info.json", "meta/stats.json"):
        stock_json = json.loads((tmp_path / "stock" / name).read_text())
        fast_json = json.loads((tmp_path / "fast" / name).read_text())
        assert stock_json == fast_json, name  # bit-identical numbers
    for name in ("meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet",
                 "data/chunk-000/file-000.parquet"):
        a, b = pq.read_table(tmp_path / "stock" / name), pq.read_table(tmp_path / "fast" / name)
        assert a.schema.equals(b.schema), name
        for column in a.column_names:
            if column != "observation.image":  # PNG bytes may differ, pixels may not
                assert a[column].equals(b[column]), (name, column)
    assert_same_items(load(tmp_path / "stock"), load(tmp_path / "fast"))


def test_flush_leaves_a_loadable_dataset_and_writing_continues(tmp_path):
    episodes = make_episodes(lengths=(10, 12, 9))
    writer = LeRobotWriter.create(tmp_path / "ds", fps=10, features=FEATURES)
    writer.add_episode(episodes[0], TASKS[0])
    writer.flush()
    partial = load(tmp_path / "ds")
    assert partial.num_episodes == 1 and partial.num_frames == 10
    writer.add_episode(episodes[1], TASKS[1])
    writer.add_episode(episodes[2], TASKS[2])
    writer.finalize()
    full = load(tmp_path / "ds")
    assert full.num_episodes == 3 and full.num_frames == 31
    assert sorted(p.name for p in (tmp_path / "ds" / "data" / "chunk-000").iterdir()) == \
        ["file-000.parquet", "file-001.parquet"]
    assert int(full[10]["episode_index"]) == 1 and int(full[10]["index"]) == 10
    assert torch.equal(full[30]["action"], torch.from_numpy(episodes[2]["action"][-1]))


def test_open_continues_a_dataset_with_identical_stats(tmp_path):
    episodes = make_episodes()
    with LeRobotWriter.create(tmp_path / "once", fps=10, features=FEATURES) as writer:
        for episode, task in zip(episodes, TASKS, strict=True):
            writer.add_episode(episode, task)
    with LeRobotWriter.create(tmp_path / "twice", fps=10, features=FEATURES) as writer:
        writer.add_episode(episodes[0], TASKS[0])
        writer.add_episode(episodes[1], TASKS[1])
    with LeRobotWriter.open(tmp_path / "twice") as writer:
        assert writer.add_episode(episodes[2], TASKS[2]) == 2
    for name in ("meta/info.json", "meta/stats.json"):
        assert json.loads((tmp_path / "once" / name).read_text()) == \
            json.loads((tmp_path / "twice" / name).read_text())
    assert_same_items(load(tmp_path / "once"), load(tmp_path / "twice"))


def test_data_files_roll_over_at_the_size_limit(tmp_path):
    features = dict(FEATURES, **{"observation.image": {
        "dtype": "image", "shape": (64, 64, 3), "names": ["height", "width", "channels"]}})
    rng = np.random.default_rng(0)
    writer = LeRobotWriter.create(tmp_path / "ds", fps=10, features=features)
    writer.meta.update_chunk_settings(data_files_size_in_mb=1)
    for i in range(3):
        n = 60  # ~12 KB of noise per frame: each episode is most of a megabyte
        writer.add_episode({"observation.image": rng.integers(0, 256, (n, 64, 64, 3), np.uint8),
                            "observation.state": np.zeros((n, 2), np.float32),
                            "action": np.full((n, 2), i, np.float32),
                            "label": np.zeros((n, 1), np.int64)}, "noise")
    writer.finalize()
    files = sorted((tmp_path / "ds" / "data" / "chunk-000").iterdir())
    assert len(files) >= 2
    ds = load(tmp_path / "ds")
    assert ds.num_frames == 180
    assert [float(ds[i * 60]["action"][0]) for i in range(3)] == [0.0, 1.0, 2.0]


def test_bad_episodes_are_refused_with_a_clear_error(tmp_path):
    writer = LeRobotWriter.create(tmp_path / "ds", fps=10, features=FEATURES)
    good = make_episodes(lengths=(5,))[0]
    cases = {
        "missing": ({k: v for k, v in good.items() if k != "action"}, "missing"),
        "dtype": ({**good, "action": good["action"].astype(np.float64)}, "float32"),
        "shape": ({**good, "action": good["action"][:, :1]}, "action"),
        "length": ({**good, "action": good["action"][:3]}, "same, non-zero length"),
        "nan": ({**good, "action": np.full((5, 2), np.nan, np.float32)}, "NaN"),
    }
    for name, (episode, message) in cases.items():
        with pytest.raises(NdpError, match=message):
            writer.add_episode(episode, "t")
        assert writer.meta.total_episodes == 0, name
    with pytest.raises(NdpError, match="already exists"):
        LeRobotWriter.create(tmp_path / "ds", fps=10, features=FEATURES)
