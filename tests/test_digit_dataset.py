import hashlib
import json

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.data.digit_dataset import (
    DIGIT_FEATURES,
    load_digit_dataset,
    split_sizes,
    write_digit_dataset,
)
from ndp_il.data.digits import synthesise


def content_hash(root):
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def test_lerobot_loads_the_dataset_with_the_values_we_wrote(tiny_digits):
    ds = LeRobotDataset("local/digits40", root=tiny_digits, video_backend=video_backend())
    assert ds.num_episodes == 40 and ds.num_frames == 40 * 301
    expected = synthesise(40, seed=3)
    for episode in (0, 7, 39):
        for frame in (0, 150, 300):
            item = ds[episode * 301 + frame]
            trajectory = expected["trajectory"][episode]
            assert torch.equal(item["observation.state"], torch.from_numpy(trajectory[frame]))
            nxt = trajectory[min(frame + 1, 300)]
            assert torch.equal(item["action"], torch.from_numpy(nxt))
            image = (item["observation.image"] * 255).round().to(torch.uint8)
            assert image.shape == (3, 40, 40)
            assert torch.equal(image[0], torch.from_numpy(expected["image"][episode]))
            assert int(item["label"]) == episode % 10
            assert item["task"] == f"write the digit {episode % 10}"
    info = json.loads((tiny_digits / "meta" / "info.json").read_text())
    assert info["splits"] == {"train": "0:30", "test": "30:40"}
    assert set(DIGIT_FEATURES) <= set(info["features"])


def test_bulk_reader_equals_lerobot_per_frame_reads(tiny_digits):
    splits = load_digit_dataset(tiny_digits)
    assert len(splits["train"]) == 30 and len(splits["test"]) == 10
    ds = LeRobotDataset("local/digits40", root=tiny_digits, video_backend=video_backend())
    test = splits["test"]
    for i in (0, 9):
        episode = int(test.episode_index[i])
        frames = [ds[episode * 301 + t]["observation.state"] for t in range(0, 301, 50)]
        assert torch.equal(torch.stack(frames), torch.from_numpy(test.trajectory[i, ::50]))
        assert test.label[i] == episode % 10
    np.testing.assert_array_equal(splits["train"].label, np.arange(30) % 10)


@pytest.mark.slow
def test_same_seed_same_dataset_and_other_seed_differs(tmp_path):
    a = write_digit_dataset(tmp_path / "a", num=12, seed=5, progress=False)
    b = write_digit_dataset(tmp_path / "b", num=12, seed=5, progress=False)
    c = write_digit_dataset(tmp_path / "c", num=12, seed=6, progress=False)
    assert content_hash(a) == content_hash(b)
    assert content_hash(a) != content_hash(c)


def test_existing_output_is_refused_and_kept(tmp_path):
    root = write_digit_dataset(tmp_path / "ds", num=4, seed=0, progress=False)
    before = content_hash(root)
    with pytest.raises(NdpError, match="already exists"):
        write_digit_dataset(root, num=8, seed=1, progress=False)
    assert content_hash(root) == before
    write_digit_dataset(root, num=8, seed=1, overwrite=True, progress=False)
    assert len(load_digit_dataset(root)["train"]) + len(load_digit_dataset(root)["test"]) == 8


def test_split_sizes_follow_the_paper_default():
    assert split_sizes(12_000, 1 / 6) == (10_000, 2_000)
    with pytest.raises(NdpError):
        split_sizes(10, 1.0)


@pytest.mark.parametrize("damage", ["missing", "empty", "truncated", "features"])
def test_broken_datasets_give_clear_errors(tmp_path, tiny_digits, damage):
    import shutil

    root = tmp_path / "broken"
    if damage == "missing":
        message = "does not exist"
    elif damage == "empty":
        root.mkdir()
        message = "not a LeRobot dataset"
    else:
        shutil.copytree(tiny_digits, root)
        if damage == "truncated":
            data = root / "data" / "chunk-000" / "file-000.parquet"
            data.write_bytes(data.read_bytes()[:1000])
            message = "cannot read"
        else:
            info = json.loads((root / "meta" / "info.json").read_text())
            info["features"]["observation.state"]["shape"] = [3]
            (root / "meta" / "info.json").write_text(json.dumps(info))
            message = "not a digit-writing dataset"
    with pytest.raises(NdpError, match=message):
        load_digit_dataset(root)


@pytest.mark.slow
def test_a_sigkilled_synthesis_leaves_a_temporary_that_the_next_run_removes(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "digits"
    script = ("import sys; from ndp_il.data.digit_dataset import write_digit_dataset; "
              "write_digit_dataset(sys.argv[1], num=200000, progress=False, chunk=20)")
    child = subprocess.Popen([sys.executable, "-c", script, str(out)])
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(
            (p / "digits" / "data").exists() for p in tmp_path.glob(".digits.ndp-*.tmp")):
        time.sleep(0.2)
    child.send_signal(signal.SIGKILL)
    child.wait()
    stale = list(tmp_path.glob(".digits.ndp-*.tmp"))
    assert len(stale) == 1 and not out.exists()
    write_digit_dataset(out, num=3, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["digits"]


@pytest.mark.slow
def test_synth_digits_style_options_are_recorded_and_bad_ones_refused(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "shifted"
    done = subprocess.run([sys.executable, "-m", "ndp_il.cli", "synth-digits", "--num", "4",
                           "--test-fraction", "0", "--rotation", "8", "20", "--noise-std", "20",
                           "--stroke-width", "1.6", "--seed", "7", "--out", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    style = json.loads((out / "meta" / "ndp_il.json").read_text())["style"]
    assert (style["min_rotation_deg"], style["max_rotation_deg"]) == (8.0, 20.0)
    assert style["noise_std"] == 20.0 and style["stroke_width_px"] == 1.6
    bad = subprocess.run([sys.executable, "-m", "ndp_il.cli", "synth-digits", "--num", "4",
                          "--rotation", "20", "8", "--out", str(tmp_path / "bad")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1
    assert "min <= max" in bad.stderr and not (tmp_path / "bad").exists()
