import errno
import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.datasets.compute_stats import get_feature_stats, sample_indices
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.data.validate import validate_dataset
from ndp_il.data.writer import DatasetWriteError, LeRobotWriter, image_stats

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


QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def numpy_stats(frames):
    """Per-channel statistics of (k, H, W, C) uint8 frames in [0, 1], straight from numpy."""
    x = frames.astype(np.float64) / 255.0
    axes = (0, 1, 2)
    stats = {"min": x.min(axes), "max": x.max(axes), "mean": x.mean(axes), "std": x.std(axes)}
    stats.update({k: np.quantile(x, q, axis=axes) for k, q in QUANTILES.items()})
    return stats


def assert_stats_close(got, expected, keys=None, atol=1e-12):
    for key in keys or expected:
        np.testing.assert_allclose(np.asarray(got[key], np.float64).reshape(-1), expected[key],
                                   rtol=0, atol=atol, err_msg=key)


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


@pytest.mark.slow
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

    assert (tmp_path / "stock/meta/info.json").read_bytes() == \
        (tmp_path / "fast/meta/info.json").read_bytes()
    stock_stats = json.loads((tmp_path / "stock/meta/stats.json").read_text())
    fast_stats = json.loads((tmp_path / "fast/meta/stats.json").read_text())
    # bit-identical numbers (lerobot's key order varies) except the image's, which lerobot
    # 0.4.4 gets wrong (uint8 overflow) and ours are numpy's
    image = fast_stats.pop("observation.image")
    assert stock_stats.pop("observation.image").keys() == image.keys()
    assert stock_stats == fast_stats
    everything = np.concatenate([e["observation.image"] for e in episodes])  # all sampled
    assert_stats_close(image, numpy_stats(everything), ["min", "max", "mean", "std"])
    assert image["count"] == [len(everything)]
    per_episode = [numpy_stats(e["observation.image"]) for e in episodes]
    lengths = np.array([len(e["action"]) for e in episodes])
    for key in QUANTILES:  # lerobot's aggregate: the count-weighted mean of the episodes'
        assert_stats_close(image, {key: sum(n * s[key] for n, s in zip(lengths, per_episode,
                                                                      strict=True))
                                   / lengths.sum()}, atol=1e-9)
    for name in ("meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet",
                 "data/chunk-000/file-000.parquet"):
        a, b = pq.read_table(tmp_path / "stock" / name), pq.read_table(tmp_path / "fast" / name)
        assert a.schema.equals(b.schema), name
        for column in a.column_names:
            if column == "observation.image":  # PNG bytes may differ, pixels may not
                continue
            stat = column.rsplit("/", 1)[-1]
            if column.startswith("stats/observation.image/") and stat != "count":
                for row, expected in zip(b[column].to_pylist(), per_episode, strict=True):
                    assert_stats_close({stat: row}, expected, [stat])  # numpy's, per episode
                continue
            assert a[column].equals(b[column]), (name, column)
    assert_same_items(load(tmp_path / "stock"), load(tmp_path / "fast"))


def test_image_stats_are_numpys_for_changing_static_long_and_large_episodes():
    rng = np.random.default_rng(5)
    changing = rng.integers(0, 256, (20, 12, 10, 3), dtype=np.uint8)
    static = np.repeat(rng.integers(0, 256, (1, 12, 10, 3), dtype=np.uint8), 40, axis=0)
    dark = np.zeros((6, 8, 8, 3), np.uint8)
    dark[:, :2] = rng.integers(0, 256, (6, 2, 8, 3), dtype=np.uint8)  # 75% black pixels
    for frames in (changing, static, dark):
        stats = image_stats(frames)
        assert_stats_close(stats, numpy_stats(frames))
        assert stats["count"].tolist() == [len(frames)]
        assert all(v.shape == (3, 1, 1) for k, v in stats.items() if k != "count")
    long = rng.integers(0, 256, (250, 6, 5, 3), dtype=np.uint8)  # lerobot samples 100 frames
    sampled = long[sample_indices(len(long))]
    assert len(sampled) == 100
    assert_stats_close(image_stats(long), numpy_stats(sampled))
    large = rng.integers(0, 256, (3, 300, 320, 3), dtype=np.uint8)  # lerobot's step 2
    assert_stats_close(image_stats(large), numpy_stats(large[:, ::2, ::2]))
    static_long = np.repeat(long[:1], 150, axis=0)  # the static fast path on sampled frames
    assert_stats_close(image_stats(static_long), numpy_stats(static_long[:100]))
    assert image_stats(static_long)["count"].tolist() == [100]


def test_lerobots_own_image_stats_are_wrong_which_is_why_ours_differ():
    """lerobot 0.4.4 squares uint8 pixels in uint8: the std of uniform noise comes out ~0.

    And a quantile in its lowest histogram bin is that bin's edge, below 0.
    """
    frames = np.random.default_rng(0).integers(0, 256, (10, 16, 16, 3), dtype=np.uint8)
    frames[:, :8] = 0  # half the pixels black
    theirs = get_feature_stats(frames.transpose(0, 3, 1, 2), axis=(0, 2, 3), keepdims=True)
    truth = numpy_stats(frames)
    assert (theirs["std"].reshape(-1) / 255 < truth["std"] / 10).all()
    assert (theirs["q10"].reshape(-1) < 0).all()
    assert_stats_close(image_stats(frames), truth)
    assert (truth["q10"] == 0).all()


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


@pytest.mark.slow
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
        assert (tmp_path / "once" / name).read_bytes() == \
            (tmp_path / "twice" / name).read_bytes(), name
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


def test_stats_json_has_a_fixed_key_order_whatever_lerobot_aggregates_in(tmp_path,
                                                                          monkeypatch):
    """lerobot's aggregate_stats iterates a set: its key order changes with the hash seed."""
    import ndp_il.data.writer as module

    def write(root):
        with LeRobotWriter.create(root, fps=10, features=FEATURES) as writer:
            for episode, task in zip(make_episodes(), TASKS, strict=True):
                writer.add_episode(episode, task)
                writer.flush()

    write(tmp_path / "a")
    real = module.aggregate_stats

    def reversed_order(stats_list):
        stats = real(stats_list)
        return {k: dict(reversed(stats[k].items())) for k in reversed(list(stats))}

    monkeypatch.setattr(module, "aggregate_stats", reversed_order)
    write(tmp_path / "b")
    for name in ("meta/info.json", "meta/stats.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    stats = json.loads((tmp_path / "a/meta/stats.json").read_text())
    info = json.loads((tmp_path / "a/meta/info.json").read_text())
    assert list(stats) == [k for k in info["features"] if k in stats]
    assert list(stats["action"]) == ["min", "max", "mean", "std", "count",
                                     "q01", "q10", "q50", "q90", "q99"]


def snapshot(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


class FailingWrites:
    """Make pyarrow's parquet writes of files under ``data/`` fail like a full disk."""

    def __init__(self, monkeypatch):
        self.on = False
        original = pq.ParquetWriter.write_table

        def write_table(writer, table, *args, **kwargs):
            if self.on and "/data/chunk-" in str(writer.where):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return original(writer, table, *args, **kwargs)

        monkeypatch.setattr(pq.ParquetWriter, "write_table", write_table)


@pytest.mark.slow
def test_a_failed_write_rolls_back_to_the_last_flush_and_writing_can_go_on(tmp_path,
                                                                           monkeypatch):
    episodes = make_episodes(lengths=(10, 12, 9, 8))
    fail = FailingWrites(monkeypatch)
    root = tmp_path / "ds"
    writer = LeRobotWriter.create(root, fps=10, features=FEATURES)
    writer.add_episode(episodes[0], TASKS[0])
    writer.add_episode(episodes[1], TASKS[1])
    writer.flush()
    flushed = snapshot(root)
    writer.add_episode(episodes[2], TASKS[2])  # goes to a new data file
    writer.add_episode(episodes[3], "a new task")  # a new task: tasks.parquet rewritten
    fail.on = True
    with pytest.raises(DatasetWriteError) as caught:
        writer.add_episode(episodes[0], TASKS[0])
    assert str(caught.value) == (f"writing the dataset failed (No space left on device); "
                                 f"2 episodes kept in {root}")
    assert caught.value.kept == 2 and caught.value.reason == "No space left on device"
    assert snapshot(root) == flushed  # byte for byte; the new files are gone
    assert validate_dataset(root) == [] and load(root).num_episodes == 2
    fail.on = False
    writer.add_episode(episodes[3], TASKS[2])
    writer.finalize()
    with LeRobotWriter.create(tmp_path / "clean", fps=10, features=FEATURES) as clean:
        clean.add_episode(episodes[0], TASKS[0])
        clean.add_episode(episodes[1], TASKS[1])
        clean.flush()
        clean.add_episode(episodes[3], TASKS[2])
    for name in ("meta/info.json", "meta/stats.json"):
        assert (root / name).read_bytes() == (tmp_path / "clean" / name).read_bytes(), name
    assert_same_items(load(root), load(tmp_path / "clean"))


def test_a_failed_flush_rolls_back_and_never_truncates_info_or_stats(tmp_path, monkeypatch):
    episodes = make_episodes(lengths=(10, 12, 9))
    root = tmp_path / "ds"
    writer = LeRobotWriter.create(root, fps=10, features=FEATURES)
    writer.add_episode(episodes[0], TASKS[0])
    writer.flush()
    flushed = snapshot(root)
    writer.add_episode(episodes[1], TASKS[1])
    real_write_text = type(root).write_text

    def half_then_full(path, text, *args, **kwargs):  # a disk that fills up mid-file
        if path.name.startswith(".stats"):
            real_write_text(path, text[: len(text) // 2], *args, **kwargs)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write_text(path, text, *args, **kwargs)

    monkeypatch.setattr(type(root), "write_text", half_then_full)
    with pytest.raises(DatasetWriteError, match=r"No space left on device\); 1 episode kept"):
        writer.flush()
    monkeypatch.undo()
    assert snapshot(root) == flushed
    assert not list(root.glob("meta/.*"))  # no temporary file left
    writer.add_episode(episodes[2], TASKS[2])
    writer.finalize()
    ds = load(root)
    assert ds.num_episodes == 2 and ds.num_frames == 19


def test_open_refuses_what_lerobot_would_look_for_on_the_hub(tmp_path):
    with pytest.raises(NdpError, match="no meta/info.json"):
        LeRobotWriter.open(tmp_path)
    LeRobotWriter.create(tmp_path / "empty", fps=10, features=FEATURES).finalize()
    with pytest.raises(NdpError, match="no episode metadata"):
        LeRobotWriter.open(tmp_path / "empty")
