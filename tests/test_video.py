"""Video features: encoding as lerobot does, frames at the right index, readers, rollback."""

import errno
import json
import os
import shutil

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from PIL import Image

from ndp_il.core.errors import NdpError
from ndp_il.data.episodes import episode_feature, iter_episodes
from ndp_il.data.hdf5 import export_hdf5, import_hdf5
from ndp_il.data.info import dataset_info, render_info
from ndp_il.data.plot import plot_dataset
from ndp_il.data.reader import episode_images, read_layout
from ndp_il.data.robot_dataset import load_camera_frames, resize_frames
from ndp_il.data.validate import validate_dataset
from ndp_il.data.video import encode_frames
from ndp_il.data.writer import DatasetWriteError, LeRobotWriter

KEY = "observation.images.cam"
SHAPE = (32, 48, 3)
FPS = 10
FEATURES = {
    KEY: {"dtype": "video", "shape": SHAPE, "names": ["height", "width", "channels"]},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
}


def frame(i):
    """A smooth picture whose colour and shift are unique to frame ``i``."""
    yy, xx = np.mgrid[0:SHAPE[0], 0:SHAPE[1]].astype(np.float64)
    red = 40 + 3 * xx + 2 * (i % 9)
    green = 30 + 4 * yy + 2 * (i % 7)
    blue = np.full_like(xx, 10 + 9 * (i % 26))
    return np.clip(np.stack([red, green, blue], -1), 0, 255).astype(np.uint8)


def make_episodes(lengths=(6, 9, 4), first=0):
    episodes, start = [], first
    for n in lengths:
        episodes.append({KEY: np.stack([frame(start + t) for t in range(n)]),
                         "action": np.full((n, 2), start, np.float32)})
        start += n
    return episodes


def load(root, **kwargs):
    return LeRobotDataset("local/ndp-il", root=root, video_backend="pyav", **kwargs)


def pixels(item):
    """A (3, H, W) float frame in [0, 1] -> (H, W, 3) uint8."""
    return (item[KEY].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()


def write(root, episodes, flush_after=()):
    with LeRobotWriter.create(root, fps=FPS, features=FEATURES) as writer:
        for i, episode in enumerate(episodes):
            writer.add_episode(episode, "move")
            if i in flush_after:
                writer.flush()
    return root


def snapshot(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_encode_frames_writes_the_bytes_of_lerobots_encoder(tmp_path):
    from lerobot.datasets.video_utils import encode_video_frames

    frames = make_episodes((5,))[0][KEY]
    (tmp_path / "png").mkdir()
    for i, image in enumerate(frames):
        Image.fromarray(image).save(tmp_path / "png" / f"frame-{i:06d}.png")
    encode_video_frames(tmp_path / "png", tmp_path / "lerobot.mp4", FPS, overwrite=True)
    encode_frames(frames, tmp_path / "ours.mp4", FPS)
    assert (tmp_path / "ours.mp4").read_bytes() == (tmp_path / "lerobot.mp4").read_bytes()


@pytest.mark.slow
def test_video_dataset_matches_the_stock_lerobot_writer(tmp_path):
    episodes = make_episodes()
    stock = LeRobotDataset.create("local/ndp-il", fps=FPS, features=FEATURES,
                                  root=tmp_path / "stock", use_videos=True)
    for episode in episodes:
        for t in range(len(episode["action"])):
            stock.add_frame({KEY: episode[KEY][t], "action": episode["action"][t],
                             "task": "move"})
        stock.save_episode()
    stock.finalize()
    fast = write(tmp_path / "fast", episodes)

    assert (tmp_path / "stock/meta/info.json").read_bytes() == \
        (fast / "meta/info.json").read_bytes()
    info = json.loads((fast / "meta/info.json").read_text())
    assert info["features"][KEY]["info"]["video.codec"] == "av1"
    assert info["features"][KEY]["info"]["video.pix_fmt"] == "yuv420p"
    stock_stats = json.loads((tmp_path / "stock/meta/stats.json").read_text())
    fast_stats = json.loads((fast / "meta/stats.json").read_text())
    video_stats = fast_stats.pop(KEY)
    stock_stats.pop(KEY)
    assert stock_stats == fast_stats
    frames = np.concatenate([e[KEY] for e in episodes]).astype(np.float64) / 255
    np.testing.assert_allclose(np.array(video_stats["mean"]).reshape(-1),
                               frames.mean((0, 1, 2)), atol=1e-12)
    np.testing.assert_allclose(np.array(video_stats["std"]).reshape(-1),
                               frames.std((0, 1, 2)), atol=1e-12)
    for name in ("meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet",
                 "data/chunk-000/file-000.parquet"):
        a, b = pq.read_table(tmp_path / "stock" / name), pq.read_table(fast / name)
        assert a.schema.equals(b.schema), name
        for column in a.column_names:
            if not column.startswith(f"stats/{KEY}/") or column.endswith("/count"):
                assert a[column].equals(b[column]), (name, column)
    table = pq.read_table(fast / "meta/episodes/chunk-000/file-000.parquet")
    assert table[f"videos/{KEY}/from_timestamp"].to_pylist() == [0.0, 0.6, 1.5]
    assert table[f"videos/{KEY}/to_timestamp"].to_pylist() == [0.6, 1.5, 1.9]
    a, b = load(tmp_path / "stock"), load(fast)
    assert len(a) == len(b) == 19
    for i in range(len(a)):
        x, y = a[i], b[i]
        for key in x:
            if isinstance(x[key], torch.Tensor):
                assert torch.equal(x[key], y[key]), (i, key)


def test_every_index_decodes_to_its_own_frame_across_files(tmp_path):
    episodes = make_episodes((6, 9, 4, 5))
    root = tmp_path / "ds"
    writer = LeRobotWriter.create(root, fps=FPS, features=FEATURES)
    writer.add_episode(episodes[0], "move")
    writer.flush()  # episode 0 alone in file-000
    writer.add_episode(episodes[1], "move")
    writer.add_episode(episodes[2], "move")  # joined with episode 1 in file-001
    writer.meta.info["video_files_size_in_mb"] = 1e-9  # the next episode starts file-002
    writer.add_episode(episodes[3], "move")
    writer.finalize()
    assert sorted(p.name for p in (root / "videos" / KEY / "chunk-000").iterdir()) == \
        ["file-000.mp4", "file-001.mp4", "file-002.mp4"]
    assert not list(root.glob(".video-parts-*"))
    layout = read_layout(root)
    assert layout.episodes[f"videos/{KEY}/file_index"].to_pylist() == [0, 1, 1, 2]
    assert layout.episodes[f"videos/{KEY}/from_timestamp"].to_pylist() == [0.0, 0.0, 0.9, 0.0]
    assert validate_dataset(root) == []

    originals = np.concatenate([e[KEY] for e in episodes]).astype(np.float64)
    ds = load(root)
    starts = np.cumsum([0] + [len(e["action"]) for e in episodes])
    decoded = []
    for i in range(len(ds)):
        item = ds[i]
        image = pixels(item)
        decoded.append(image)
        errors = np.abs(image.astype(np.float64)[None] - originals).mean(axis=(1, 2, 3))
        assert errors[i] < 3.0, (i, errors[i])  # lossy, but a few units of 255 at most
        assert int(np.argmin(errors)) == i
        assert int(item["episode_index"]) == np.searchsorted(starts, i, side="right") - 1
    ours = np.concatenate([episode_feature(layout, e, KEY)
                           for e in iter_episodes(layout, [KEY, "action"])])
    np.testing.assert_array_equal(ours, np.stack(decoded))  # PyAV here = lerobot's pyav
    first = episode_images(layout, KEY)
    np.testing.assert_array_equal(first, ours[starts[:-1]])
    resized = load_camera_frames(root, 16)
    assert [len(f) for f in resized] == [6, 9, 4, 5]
    np.testing.assert_array_equal(resized[1], resize_frames(ours[6:15], 16))


def test_an_action_chunk_with_the_camera_frame_loads_at_episode_ends(tmp_path):
    episodes = make_episodes((6, 5))
    root = write(tmp_path / "ds", episodes)
    ds = load(root, delta_timestamps={"action": [t / FPS for t in range(4)], KEY: [0.0]})
    item = ds[4]  # chunk runs past the end of episode 0: padded
    assert item["action"].shape == (4, 2) and item[KEY].shape == (3, 32, 48)
    assert item["action_is_pad"].tolist() == [False, False, True, True]
    error = np.abs(pixels(item).astype(float) - episodes[0][KEY][4]).mean()
    assert error < 3.0


@pytest.mark.slow
def test_resuming_a_video_dataset_gives_the_same_dataset(tmp_path):
    episodes = make_episodes()
    once = write(tmp_path / "once", episodes)
    with LeRobotWriter.create(tmp_path / "twice", fps=FPS, features=FEATURES) as writer:
        writer.add_episode(episodes[0], "move")
        writer.add_episode(episodes[1], "move")
    with LeRobotWriter.open(tmp_path / "twice") as writer:
        assert writer.add_episode(episodes[2], "move") == 2
    twice = tmp_path / "twice"
    assert sorted(p.name for p in (twice / "videos" / KEY / "chunk-000").iterdir()) == \
        ["file-000.mp4", "file-001.mp4"]
    for name in ("meta/info.json", "meta/stats.json"):
        assert (once / name).read_bytes() == (twice / name).read_bytes(), name
    a, b = load(once), load(twice)
    for i in range(len(a)):
        assert torch.equal(a[i][KEY], b[i][KEY]), i
    assert validate_dataset(twice) == []


def enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_failed_video_write_rolls_back_to_the_last_flush(tmp_path, monkeypatch):
    import ndp_il.data.writer as module

    episodes = make_episodes((6, 9, 4, 5))
    root = tmp_path / "ds"
    writer = LeRobotWriter.create(root, fps=FPS, features=FEATURES)
    writer.add_episode(episodes[0], "move")
    writer.flush()
    flushed = snapshot(root)
    writer.add_episode(episodes[1], "move")
    writer.add_episode(episodes[2], "move")
    monkeypatch.setattr(module, "join_videos", enospc)  # the flush joins episodes 1 and 2
    with pytest.raises(DatasetWriteError, match=r"No space left on device\); 1 episode kept"):
        writer.flush()
    assert snapshot(root) == flushed and not list(root.glob(".video-parts-*"))
    monkeypatch.setattr(module, "encode_frames", enospc)
    with pytest.raises(DatasetWriteError, match="1 episode kept"):
        writer.add_episode(episodes[1], "move")
    assert snapshot(root) == flushed
    monkeypatch.undo()
    writer.add_episode(episodes[3], "move")
    writer.finalize()
    assert validate_dataset(root) == []
    ds = load(root)
    assert ds.num_episodes == 2 and len(ds) == 11
    error = np.abs(pixels(ds[10]).astype(float) - episodes[3][KEY][-1]).mean()
    assert error < 3.0


@pytest.mark.parametrize(("shape", "message"), [
    ((16, 48, 3), "is 16x48 px; video needs at least 32x32"),
    ((32, 48, 1), r"must have shape \(height, width, 3\)"),
])
def test_video_features_that_cannot_be_encoded_are_refused(tmp_path, shape, message):
    features = {KEY: {"dtype": "video", "shape": shape, "names": None}}
    with pytest.raises(NdpError, match=message):
        LeRobotWriter.create(tmp_path / "ds", fps=FPS, features=features)
    assert not (tmp_path / "ds").exists()


def test_validate_names_missing_and_stray_video_files(tmp_path):
    root = write(tmp_path / "ds", make_episodes(), flush_after=(0,))
    folder = root / "videos" / KEY / "chunk-000"
    shutil.copy(folder / "file-000.mp4", folder / "file-007.mp4")
    (folder / "file-001.mp4").unlink()
    problems = validate_dataset(root)
    assert any(f"video file videos/{KEY}/chunk-000/file-007.mp4 is not referenced" in p
               for p in problems)
    assert any(f"video file videos/{KEY}/chunk-000/file-001.mp4 is missing (episodes 1..2)"
               in p for p in problems)
    (folder / "file-001.mp4").write_bytes(b"not a video")
    assert any("file-001.mp4" in p and "cannot read video" in p for p in validate_dataset(root))


@pytest.mark.slow
def test_info_plot_and_hdf5_read_video_features(tmp_path):
    episodes = make_episodes((6, 4))
    root = write(tmp_path / "ds", episodes)
    summary = dataset_info(root)
    assert summary["video_files"] == 1 and summary["features"][KEY]["dtype"] == "video"
    assert summary["features"][KEY]["video"]["video.codec"] == "av1"
    assert "1 video file(s)" in render_info(summary) and "av1 yuv420p 10 fps" in \
        render_info(summary)
    plot_dataset(root, tmp_path / "grid.png")
    assert Image.open(tmp_path / "grid.png").format == "PNG"

    layout = read_layout(root)
    decoded = [episode_feature(layout, e, KEY) for e in iter_episodes(layout, [KEY])]
    export_hdf5(root, tmp_path / "ds.hdf5")
    with h5py.File(tmp_path / "ds.hdf5") as h5:
        for i, frames in enumerate(decoded):
            stored = h5[f"data/demo_{i}/obs/images_cam"]
            assert stored.dtype == np.uint8 and stored.shape == (len(frames), *SHAPE)
            np.testing.assert_array_equal(stored[()], frames)
    back = import_hdf5(tmp_path / "ds.hdf5", tmp_path / "back")
    assert read_layout(back).features[KEY]["dtype"] == "video"
    assert validate_dataset(back) == []
    again = load(back)
    for i, original in enumerate(np.concatenate(decoded)):
        assert np.abs(pixels(again[i]).astype(float) - original).mean() < 3.0, i


def test_the_background_writer_writes_the_same_video_files(tmp_path):
    from ndp_il.data.writer_process import BackgroundWriter

    for name, sink_of in (("inline", lambda w: w), ("worker", BackgroundWriter)):
        base = LeRobotWriter.create(tmp_path / name, fps=FPS, features=FEATURES)
        base.flush()
        sink = sink_of(base)
        for i, episode in enumerate(make_episodes()):
            sink.add_episode(episode, "move")
            if i == 0:
                sink.flush()
        sink.finalize()
    inline, worker = snapshot(tmp_path / "inline"), snapshot(tmp_path / "worker")
    assert inline.keys() == worker.keys()
    assert sum(name.endswith(".mp4") for name in inline) == 2
    for name in inline:
        if name.endswith((".mp4", ".json")):
            assert inline[name] == worker[name], name
    assert validate_dataset(tmp_path / "worker") == []
