"""Image statistics of lerobot 0.4.4's own writer are flagged, and recomputed exactly."""

import io
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from ndp_il.cli import main
from ndp_il.core.errors import NdpError
from ndp_il.data.episodes import episode_feature, iter_episodes
from ndp_il.data.fast_stats import QUANTILE_KEYS, QUANTILES, pixel_counts_stats
from ndp_il.data.reader import read_layout
from ndp_il.data.stats import compute_stats, image_stats_problem, recompute_stats
from ndp_il.data.validate import check_dataset, validate_dataset
from ndp_il.data.writer import LeRobotWriter

# lerobot's quantile histogram of bool features warns that it casts them to uint8
pytestmark = pytest.mark.filterwarnings("ignore:Converting input from bool:RuntimeWarning")

CAM = "observation.images.cam"
STATS = "meta/stats.json"
DATA_FILE = "data/chunk-000/file-000.parquet"
TASK = "stack the red block on the blue one"
LEROBOT_FEATURES = {
    CAM: {"dtype": "image", "shape": (12, 16, 3), "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
}


@pytest.fixture(scope="module")
def lerobot_written(tmp_path_factory):
    return write_with_lerobot(tmp_path_factory.mktemp("stats") / "lerobot")


def write_with_lerobot(root):
    """2 episodes x 5 frames written by lerobot 0.4.4's own create/add_frame/save_episode."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset.create("local/stats", fps=10, features=LEROBOT_FEATURES, root=root,
                                    use_videos=False)
    rng = np.random.default_rng(5)
    for _ in range(2):
        for _ in range(5):
            dataset.add_frame({CAM: rng.integers(0, 256, (12, 16, 3), dtype=np.uint8),
                               "observation.state": rng.normal(size=3).astype(np.float32),
                               "action": rng.normal(size=2).astype(np.float32), "task": TASK})
        dataset.save_episode()
    dataset.finalize()
    return root


def snapshot(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def stored_pixels(root):
    """Every frame of CAM decoded from the parquet file with PIL, (n, H, W, 3) uint8."""
    cells = pq.read_table(root / DATA_FILE, columns=[CAM])[CAM].to_pylist()
    return np.stack([np.asarray(Image.open(io.BytesIO(c["bytes"]))) for c in cells])


def run(capsys, *argv):
    code = main([*map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, [line for line in captured.err.splitlines() if line.strip()]


# ------------------------------------------------------------------------------- warnings
def test_validate_warns_about_lerobots_overflowed_image_stats(lerobot_written, capsys):
    stats = json.loads((lerobot_written / STATS).read_text())
    truth = stored_pixels(lerobot_written).reshape(-1, 3).std(axis=0) / 255.0
    assert (np.asarray(stats[CAM]["std"]).reshape(-1) < 0.2 * truth).all()  # the bug is there
    report = check_dataset(lerobot_written)
    assert report.problems == [] and validate_dataset(lerobot_written) == []
    assert len(report.warnings) == 1, report.warnings
    assert f"{STATS}: '{CAM}' image statistics are implausible" in report.warnings[0]
    assert "dataset stats --recompute" in report.warnings[0]
    code, out, err = run(capsys, "dataset", "validate", lerobot_written)
    assert code == 0 and err == []  # warnings do not make a dataset invalid
    lines = out.splitlines()
    assert lines[0].startswith("OK: ") and lines[0].endswith("; 1 warning(s):")
    assert lines[1].startswith("  warning: ") and f"'{CAM}'" in lines[1]
    code, out, err = run(capsys, "dataset", "stats", lerobot_written)
    assert code == 0 and f"'{CAM}' image statistics are implausible" in out
    assert "observation.state" in out and "count 10" in out


def good_image_stats(seed=0):
    frames = np.random.default_rng(seed).integers(0, 256, (4, 8, 8, 3)).astype(np.uint8)
    counts = np.stack([np.bincount(frames[..., c].ravel(), minlength=256) for c in range(3)])
    return {k: v.tolist() for k, v in pixel_counts_stats(counts, 4).items()}


@pytest.mark.parametrize("change,reason", [
    (None, None),
    ({"q01": [[[-1e-10 / 255]]] * 3}, "q01 = [-3.92e-13, -3.92e-13, -3.92e-13] is outside"),
    ({"min": [[[0.2]]] * 3, "q01": [[[0.2 - 1e-10 / 255]]] * 3}, "q01 = [0.2, 0.2, 0.2] is below"),
    ({"std": [[[0.0]]] * 3}, "std = [0, 0, 0] but min"),
    ({"std": [[[1e-4]]] * 3}, "std = [0.0001, 0.0001, 0.0001] is too small for q10..q90"),
    ({"mean": [[[127.0]]] * 3}, "mean = [127, 127, 127] is outside [0, 1]"),
    ({"std": [[[0.6]]] * 3}, "exceeds 0.5"),
    ({"max": [0.9, 0.9]}, "max are not 3 per-channel numbers"),
    ({"q50": [[["x"]]] * 3}, "q50 are not 3 per-channel numbers"),
])
def test_image_stats_problems_are_named(change, reason):
    stats = good_image_stats()
    stats.update(change or {})
    got = image_stats_problem(stats, 3)
    assert (got is None) if reason is None else (reason in got), got
    constant = {"min": [[[0.5]]] * 3, "max": [[[0.5]]] * 3, "mean": [[[0.5]]] * 3,
                "std": [[[0.0]]] * 3, "count": [3], **{k: [[[0.5]]] * 3 for k in QUANTILE_KEYS}}
    assert image_stats_problem(constant, 3) is None  # a constant image has std 0
    assert image_stats_problem([1, 2], 3) == "the entry is not a JSON object"


# ------------------------------------------------------------------------------ recompute
def test_recompute_writes_a_copy_with_the_true_statistics(lerobot_written, tmp_path, capsys):
    before = snapshot(lerobot_written)
    out = tmp_path / "fixed"
    code, text, err = run(capsys, "dataset", "stats", lerobot_written, "--recompute",
                          "--out", out)
    assert code == 0 and err == [] and f"wrote {out}" in text
    assert snapshot(lerobot_written) == before  # the input is untouched
    copied = snapshot(out)
    assert copied.keys() == before.keys()
    assert [name for name in before if before[name] != copied[name]] == [STATS]

    old = json.loads(before[STATS])
    new = json.loads(copied[STATS])
    assert list(new) == list(read_layout(out).features)  # every feature, info.json order
    for name in old:  # lerobot's keys and layout
        assert list(new[name]) == list(old[name]), name
        for key in old[name]:
            assert np.shape(new[name][key]) == np.shape(old[name][key]), (name, key)
    pixels = stored_pixels(lerobot_written).reshape(-1, 3).astype(np.float64) / 255.0
    image = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in new[CAM].items()}
    np.testing.assert_allclose(image["std"], pixels.std(axis=0), rtol=1e-12)
    assert (image["std"] > 0.25).all()  # uniform noise: ~0.29, lerobot wrote ~1e-4 .. 0
    np.testing.assert_allclose(image["mean"], pixels.mean(axis=0), rtol=1e-12)
    for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
        np.testing.assert_allclose(image[key], np.quantile(pixels, q, axis=0), rtol=1e-12)
    assert new[CAM]["count"] == [10] and np.shape(new[CAM]["std"]) == (3, 1, 1)

    table = pq.read_table(lerobot_written / DATA_FILE)
    state = np.stack(table["observation.state"].to_numpy(zero_copy_only=False))
    got = {k: np.asarray(v) for k, v in new["observation.state"].items()}
    np.testing.assert_array_equal(got["min"], state.min(axis=0))
    np.testing.assert_array_equal(got["max"], state.max(axis=0))
    np.testing.assert_allclose(got["mean"], state.astype(np.float64).mean(axis=0), rtol=1e-13)
    np.testing.assert_allclose(got["std"], state.astype(np.float64).std(axis=0), rtol=1e-13)
    for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
        np.testing.assert_allclose(got[key], np.quantile(state.astype(np.float64), q, axis=0),
                                   rtol=1e-13)
    assert new["observation.state"]["count"] == [10] and new["index"]["max"] == [9]

    report = check_dataset(out)
    assert report.problems == [] and report.warnings == []
    code, text, _ = run(capsys, "dataset", "validate", out)
    assert code == 0 and "warning" not in text


def test_recompute_in_place_replaces_only_the_stats_file_the_same_way(lerobot_written, tmp_path,
                                                                      capsys):
    root = shutil.copytree(lerobot_written, tmp_path / "inplace")
    before = snapshot(root)
    code, text, err = run(capsys, "dataset", "stats", root, "--recompute", "--in-place")
    assert code == 0 and err == [] and f"wrote {root}/{STATS}" in text
    after = snapshot(root)
    assert after.keys() == before.keys()
    assert [name for name in before if before[name] != after[name]] == [STATS]
    copy = recompute_stats(lerobot_written, tmp_path / "copy")
    assert (copy / STATS).read_bytes() == after[STATS]  # same bytes from the same dataset
    recompute_stats(root, in_place=True)
    assert (root / STATS).read_bytes() == after[STATS]  # and again
    assert check_dataset(root).warnings == []


def test_recompute_of_video_and_repeated_image_frames_counts_every_frame(tmp_path):
    key = "observation.images.front"
    features = {key: {"dtype": "video", "shape": (32, 32, 3), "names": None},
                "still": {"dtype": "image", "shape": (8, 8, 3), "names": None},
                "action": {"dtype": "bool", "shape": (1,), "names": None}}
    rng = np.random.default_rng(1)
    still = [rng.integers(0, 256, (8, 8, 3), dtype=np.uint8) for _ in range(2)]
    with LeRobotWriter.create(tmp_path / "ds", fps=10, features=features) as writer:
        for n, image in zip((4, 7), still, strict=True):
            writer.add_episode({key: rng.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8),
                                "still": np.repeat(image[None], n, axis=0),
                                "action": rng.random((n, 1)) < 0.5}, "look")
    root = tmp_path / "ds"
    stats = compute_stats(root)
    layout = read_layout(root)
    decoded = np.concatenate([episode_feature(layout, e, key)
                              for e in iter_episodes(layout, [key])])
    pixels = decoded.reshape(-1, 3) / 255.0  # the frames a loader sees (lossy AV1)
    np.testing.assert_allclose(stats[key]["std"].reshape(-1), pixels.std(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats[key]["q50"].reshape(-1), np.median(pixels, axis=0),
                               rtol=1e-12)
    assert stats[key]["count"].tolist() == [11] and stats["still"]["count"].tolist() == [11]
    repeated = np.concatenate([np.repeat(still[0][None], 4, 0), np.repeat(still[1][None], 7, 0)])
    np.testing.assert_allclose(stats["still"]["mean"].reshape(-1),
                               repeated.reshape(-1, 3).mean(axis=0) / 255.0, rtol=1e-12)
    assert stats["action"]["min"].tolist() == [False] and stats["action"]["max"].tolist() == [True]
    recompute_stats(root, in_place=True)
    assert validate_dataset(root) == [] and check_dataset(root).warnings == []


def test_recompute_refusals_are_one_line_and_change_nothing(lerobot_written, tmp_path, capsys):
    root = shutil.copytree(lerobot_written, tmp_path / "ds")
    before = snapshot(root)
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    for argv, fragment in [
        (["--recompute"], "--recompute needs --out NEW"),
        (["--in-place"], "add --recompute"),
        (["--out", tmp_path / "new"], "add --recompute"),
        (["--recompute", "--in-place", "--out", tmp_path / "new"], "--in-place contradicts"),
        (["--recompute", "--out", tmp_path / "taken"], "already exists"),
        (["--recompute", "--out", root], "already exists"),
        (["--recompute", "--out", root / "inner"], "inside the input"),
        (["--recompute", "--out", root, "--overwrite"], "is the input"),
    ]:
        code, out, err = run(capsys, "dataset", "stats", root, *argv)
        assert code == 2 and len(err) == 1 and fragment in err[0], (argv, err)
    assert snapshot(root) == before and not (tmp_path / "new").exists()
    assert [p.name for p in (tmp_path / "taken").iterdir()] == ["notes.txt"]
    with pytest.raises(NdpError, match="either an output folder"):
        recompute_stats(root)


def test_recompute_refuses_nan_values_and_keeps_the_dataset(tmp_path):
    root = tmp_path / "nan"
    features = {"action": {"dtype": "float32", "shape": (2,), "names": None}}
    with LeRobotWriter.create(root, fps=10, features=features) as writer:
        writer.add_episode({"action": np.zeros((3, 2), np.float32)}, "wait")
    table = pq.read_table(root / DATA_FILE)
    values = np.array([[0.0, np.nan], [0.0, 0.0], [0.0, 0.0]], np.float32)
    column = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 2)
    pq.write_table(table.set_column(table.schema.get_field_index("action"),
                                    table.schema.field("action"), column), root / DATA_FILE)
    before = snapshot(root)
    with pytest.raises(NdpError, match="'action' has NaN or inf values"):
        recompute_stats(root, in_place=True)
    with pytest.raises(NdpError, match="NaN"):
        recompute_stats(root, tmp_path / "copy")
    assert snapshot(root) == before and not (tmp_path / "copy").exists()
