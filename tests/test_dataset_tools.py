import argparse
import json
import re
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from ndp_il.cli.dataset import add_dataset, run_dataset
from ndp_il.core.errors import NdpError
from ndp_il.data.digit_dataset import write_digit_dataset
from ndp_il.data.info import dataset_info, render_info
from ndp_il.data.plot import dataset_figure, plot_dataset
from ndp_il.data.validate import check_dataset, expected_arrow_type, validate_dataset
from ndp_il.data.writer import LeRobotWriter

# lerobot's quantile histogram of bool features (next.done) warns that it casts them to uint8
pytestmark = pytest.mark.filterwarnings("ignore:Converting input from bool:RuntimeWarning")

DATA_FILE = "data/chunk-000/file-000.parquet"
EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
ROBOT_FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (7,), "names": None},
    "action": {"dtype": "float32", "shape": (4,), "names": None},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
}


@pytest.fixture(scope="module")
def digits(tmp_path_factory):
    root = tmp_path_factory.mktemp("tools") / "digits"
    return write_digit_dataset(root, num=10, seed=4, test_fraction=0.2, progress=False)


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    root = tmp_path_factory.mktemp("tools") / "robot"
    rng = np.random.default_rng(1)
    with LeRobotWriter.create(root, fps=20, features=ROBOT_FEATURES, robot_type="sawyer") as w:
        for n in (5, 14, 20, 9):
            done = np.zeros((n, 1), bool)
            done[-1] = True
            t = np.linspace(0, 1, n, dtype=np.float32)[:, None]
            w.add_episode({"observation.state": (np.sin(3 * t + np.arange(7)) +
                                                 0.05 * rng.normal(size=(n, 7))).astype(np.float32),
                           "action": np.cos(2 * t + np.arange(4)).astype(np.float32),
                           "next.reward": t.copy(), "next.success": done.copy(),
                           "next.done": done}, "push the puck")
    return root


CAMERA = "observation.images.front"
LONG_TASK = ("pick up the small red cube from the left corner of the table, lift it above the "
             "blue bowl and put it down gently inside the bowl without touching the rim")
CAMERA_FEATURES = {
    CAMERA: {"dtype": "video", "shape": (32, 40, 3), "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
}


@pytest.fixture(scope="module")
def camera(tmp_path_factory):
    """Two episodes with a video camera stream, a state, an action and a long task."""
    root = tmp_path_factory.mktemp("tools") / "camera"
    rng = np.random.default_rng(2)
    with LeRobotWriter.create(root, fps=10, features=CAMERA_FEATURES) as w:
        for n in (6, 8):
            w.add_episode({CAMERA: rng.integers(0, 256, (n, 32, 40, 3), dtype=np.uint8),
                           "observation.state": rng.normal(size=(n, 3)).astype(np.float32),
                           "action": rng.normal(size=(n, 2)).astype(np.float32)}, LONG_TASK)
    return root


def parser():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    add_dataset(sub).set_defaults(run=run_dataset)
    return p


def cli(*argv):
    return run_dataset(parser().parse_args(["dataset", *map(str, argv)]))


def copy(root, tmp_path, name="copy"):
    return shutil.copytree(root, tmp_path / name)


# -------------------------------------------------------------------------------- validate
def test_good_datasets_validate_and_the_cli_says_ok(digits, robot, capsys):
    assert validate_dataset(digits) == []
    assert validate_dataset(robot) == []
    assert check_dataset(digits).warnings == []  # the writer's image statistics are exact
    assert cli("validate", digits, "--seed", 3) == 0
    out = capsys.readouterr().out
    assert out.startswith("OK: ") and "10 episodes, 3010 frames" in out


def test_expected_column_types_are_lerobots():
    from lerobot.datasets.utils import DEFAULT_FEATURES, get_hf_features_from_features

    from ndp_il.data.digit_dataset import DIGIT_FEATURES

    features = {**DIGIT_FEATURES, **ROBOT_FEATURES, **DEFAULT_FEATURES,
                "flag": {"dtype": "bool", "shape": (3,), "names": None},
                "note": {"dtype": "string", "shape": (1,), "names": None}}
    schema = get_hf_features_from_features(features).arrow_schema
    for name, feature in features.items():
        assert expected_arrow_type(feature).equals(schema.field(name).type), name
    assert expected_arrow_type({"dtype": "float32", "shape": (2, 3)}) is None


def test_truncated_parquet_is_a_problem_and_exit_1(digits, tmp_path, capsys):
    root = copy(digits, tmp_path)
    data = root / DATA_FILE
    data.write_bytes(data.read_bytes()[:5000])
    problems = validate_dataset(root)
    assert any(f"cannot read {DATA_FILE}" in p for p in problems), problems
    assert cli("validate", root) == 1
    out = capsys.readouterr().out
    assert "1 problem(s)" in out and f"  - cannot read {DATA_FILE}" in out


def rewrite_column(path, name, change):
    table = pq.read_table(path)
    column = table[name].combine_chunks()
    values = column.flatten().to_numpy(zero_copy_only=False).copy()
    change(values)
    array = pa.FixedSizeListArray.from_arrays(pa.array(values, column.type.value_type),
                                              column.type.list_size)
    table = table.set_column(table.schema.get_field_index(name), table.schema.field(name), array)
    pq.write_table(table, path)


def test_nan_actions_are_found(robot, tmp_path):
    root = copy(robot, tmp_path)
    rewrite_column(root / DATA_FILE, "action", lambda v: v.__setitem__(4 * 7 + 2, np.nan))
    problems = validate_dataset(root)
    assert len(problems) == 1, problems
    assert "'action' has 1 NaN/inf values" in problems[0] and "frame index 7" in problems[0]


def test_wrong_shape_in_info_json_is_found(digits, tmp_path):
    root = copy(digits, tmp_path)
    info = json.loads((root / "meta/info.json").read_text())
    info["features"]["observation.state"]["shape"] = [3]
    info["features"]["observation.image"]["shape"] = [32, 32, 3]
    (root / "meta/info.json").write_text(json.dumps(info))
    problems = validate_dataset(root)
    assert any("column 'observation.state'" in p and "[3]" in p for p in problems), problems
    assert any("'observation.image' decodes to uint8 (40, 40, 3)" in p for p in problems)


@pytest.mark.parametrize("missing", ["meta/stats.json", "meta/tasks.parquet", DATA_FILE,
                                     EPISODES_FILE, "meta/info.json"])
def test_missing_files_are_found(robot, tmp_path, missing):
    root = copy(robot, tmp_path)
    (root / missing).unlink()
    problems = validate_dataset(root)
    assert problems and any("missing" in p or "no episode metadata" in p for p in problems), \
        problems


def test_inconsistent_episode_ranges_are_found(robot, tmp_path):
    root = copy(robot, tmp_path)
    table = pq.read_table(root / EPISODES_FILE)
    start = table["dataset_from_index"].to_numpy().copy()
    start[2] += 1
    table = table.set_column(table.schema.get_field_index("dataset_from_index"),
                             "dataset_from_index", pa.array(start))
    pq.write_table(table, root / EPISODES_FILE)
    problems = validate_dataset(root)
    assert any("episode 2: length 20 but frames 20..39 (19)" in p for p in problems), problems
    assert any("not contiguous" in p for p in problems)


def test_frame_columns_and_totals_are_checked(robot, tmp_path):
    root = copy(robot, tmp_path)
    table = pq.read_table(root / DATA_FILE)
    frame = table["frame_index"].to_numpy().copy()
    frame[10] = 99
    table = table.set_column(table.schema.get_field_index("frame_index"),
                             table.schema.field("frame_index"), pa.array(frame))
    pq.write_table(table, root / DATA_FILE)
    info = json.loads((root / "meta/info.json").read_text())
    info["total_frames"] += 1
    (root / "meta/info.json").write_text(json.dumps(info))
    problems = validate_dataset(root)
    assert any("frame_index is 99 at global frame 10, expected 5" in p for p in problems)
    assert any("total_frames = 49" in p for p in problems), problems


def edit_info(root, **changes):
    info = json.loads((root / "meta/info.json").read_text())
    for key, value in changes.items():
        if value is KeyError:
            del info[key]
        else:
            info[key] = value
    (root / "meta/info.json").write_text(json.dumps(info))
    return root


@pytest.mark.parametrize("changes,fragment", [
    ({"fps": 0}, "fps = 0 is not a positive integer"),
    ({"fps": -20}, "fps = -20 is not a positive integer"),
    ({"fps": "twenty"}, "fps = 'twenty' is not a positive integer"),
    ({"fps": True}, "fps = True is not a positive integer"),
    ({"fps": 2.5}, "fps = 2.5 is not a positive integer"),
    ({"fps": KeyError}, "lacks fps"),
    ({"chunks_size": 0}, "chunks_size = 0 is not a positive integer"),
    ({"chunks_size": KeyError}, "lacks chunks_size"),
    ({"data_files_size_in_mb": 0}, "data_files_size_in_mb = 0 is not a positive number"),
    ({"video_files_size_in_mb": "big"}, "video_files_size_in_mb = 'big' is not a positive"),
    ({"total_frames": -49}, "total_frames = -49 is not a count"),
    ({"total_episodes": True}, "total_episodes = True is not a count"),
    ({"data_path": "data/{chunk}/{file}.parquet"}, "data_path 'data/{chunk}/{file}.parquet' is "
                                                   "not a template"),
    ({"splits": ["0:4"]}, "splits is not a JSON object"),
])
def test_info_json_fields_a_loader_relies_on_are_named_problems(robot, tmp_path, capsys,
                                                                changes, fragment):
    root = edit_info(copy(robot, tmp_path), **changes)
    problems = validate_dataset(root)
    assert any(fragment in p for p in problems), problems
    assert cli("validate", root) == 1
    out = capsys.readouterr().out
    assert "problem(s):" in out and fragment in out and not out.startswith("OK")


def test_a_missing_video_file_is_a_problem_and_info_names_it(camera, tmp_path, capsys):
    report = check_dataset(camera)
    assert report.problems == [] and report.warnings == []
    assert dataset_info(camera)["video_files"] == 1
    root = copy(camera, tmp_path)
    video = f"videos/{CAMERA}/chunk-000/file-000.mp4"
    (root / video).unlink()
    message = f"video file {video} is missing (episodes 0..1)"
    assert any(message in p for p in validate_dataset(root))
    assert cli("validate", root) == 1 and message in capsys.readouterr().out
    for argv in (["info", root], ["info", root, "--json"]):
        with pytest.raises(NdpError, match=re.escape(message)) as err:
            cli(*argv)
        assert "\n" not in str(err.value)
    assert capsys.readouterr().out == ""  # no summary of files that are not there
    (root / DATA_FILE).unlink()  # a missing data file: the same kind of line
    with pytest.raises(NdpError, match=f"data file {DATA_FILE} is missing"):
        dataset_info(root)


def test_validate_refuses_what_is_not_a_dataset(tmp_path):
    with pytest.raises(NdpError, match="does not exist"):
        validate_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NdpError, match="not a LeRobot dataset"):
        cli("validate", tmp_path / "empty")


# ------------------------------------------------------------------------------ info, plot
def test_info_summarises_the_dataset(digits, robot, capsys):
    info = dataset_info(digits)
    assert (info["episodes"], info["frames"], info["fps"]) == (10, 3010, 100)
    assert info["robot_type"] == "pen_tracer"
    assert info["features"]["observation.image"]["shape"] == [40, 40, 3]
    assert info["features"]["label"]["dtype"] == "int64"
    assert info["tasks"]["count"] == 10 and info["tasks"]["first"][0] == "write the digit 0"
    assert info["splits"] == {"train": "0:8", "test": "8:10"}
    assert len(info["stats"]["observation.state"]["mean"]) == 2
    assert len(info["stats"]["observation.image"]["std"]) == 3
    text = render_info(info)
    assert "10 episodes, 3010 frames" in text and "test 8:10 (2 episodes)" in text
    assert "observation.image" in text and "(40, 40, 3)" in text
    assert cli("info", robot, "--json", "--seed", 1) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episode_length"] == {"min": 5, "max": 20, "mean": 12.0}
    assert summary["features"]["next.done"]["dtype"] == "bool"


@pytest.mark.slow
def test_plots_are_sensible_pngs(digits, robot, tmp_path):
    digits_png = plot_dataset(digits, tmp_path / "digits.png", episodes="0:8")
    image = Image.open(digits_png)
    assert image.format == "PNG" and image.size[0] > 600 and 150 < image.size[1] < 600
    assert cli("plot", robot, "--out", tmp_path / "robot.png", "--episodes", "0,2,3") == 0
    image = Image.open(tmp_path / "robot.png")
    assert image.format == "PNG" and image.size[1] > image.size[0] > 500
    pixels = np.asarray(image.convert("L"))
    assert pixels.std() > 10  # curves were drawn, not a blank canvas
    with pytest.raises(NdpError, match="already exists"):
        plot_dataset(robot, tmp_path / "robot.png")
    with pytest.raises(NdpError, match="outside"):
        plot_dataset(robot, tmp_path / "other.png", episodes=[7])
    assert not (tmp_path / "other.png").exists()


@pytest.mark.slow
def test_a_camera_plot_has_the_curves_and_the_whole_task(camera, tmp_path):
    figure = dataset_figure(camera, "0,1")
    axes = figure.get_axes()
    frames = [ax for ax in axes if ax.images]
    curves = {ax.get_title(): ax for ax in axes if ax.lines}
    assert len(frames) == 2 and set(curves) == {"observation.state", "action"}
    assert len(curves["observation.state"].lines) == 2 * 3  # 2 episodes x 3 dimensions
    assert len(curves["action"].lines) == 2 * 2
    np.testing.assert_array_equal(curves["action"].lines[0].get_xdata(), np.arange(6))
    texts = [figure.get_suptitle(), *(ax.get_title() for ax in axes)]
    assert any(" ".join(t.split()).endswith(LONG_TASK) for t in texts), texts
    figure.savefig(tmp_path / "camera.png")  # lays the figure out: every title is inside it
    box = figure.bbox
    for text in [figure._suptitle, *(ax.title for ax in axes)]:
        extent = text.get_window_extent()
        assert box.x0 - 1 <= extent.x0 and extent.x1 <= box.x1 + 1, text.get_text()
        assert box.y0 - 1 <= extent.y0 and extent.y1 <= box.y1 + 1, text.get_text()
    assert cli("plot", camera, "--out", tmp_path / "cli.png", "--episodes", "1") == 0
    assert Image.open(tmp_path / "cli.png").format == "PNG"


# ------------------------------------------------------------------------- cli and errors
def test_cli_export_import_round_trip(robot, tmp_path, capsys):
    h5_file = tmp_path / "robot.hdf5"
    assert cli("export", robot, "--format", "hdf5", "--out", h5_file, "--seed", 0) == 0
    assert cli("import", h5_file, "--out", tmp_path / "back", "--fps", 20) == 0
    assert cli("validate", tmp_path / "back") == 0
    for name in ("meta/info.json", "meta/stats.json"):
        assert json.loads((tmp_path / "back" / name).read_text()) == \
            json.loads((robot / name).read_text())


def test_every_action_accepts_seed(digits, tmp_path):
    p = parser()
    for argv in (["info", digits], ["validate", digits], ["plot", digits, "--out", "x.png"],
                 ["export", digits, "--out", "x.hdf5"], ["import", "x.hdf5", "--out", "y"]):
        args = p.parse_args(["dataset", *map(str, argv), "--seed", "5"])
        assert args.seed == 5 and args.dataset_command == argv[0]


@pytest.mark.parametrize("case", ["missing", "empty", "not-a-dataset", "truncated", "format"])
def test_bad_input_gives_one_line_errors(digits, tmp_path, case):
    root = tmp_path / "ds"
    argv = ["info", root]
    message = {"missing": "does not exist", "empty": "not a LeRobot dataset",
               "not-a-dataset": "not a LeRobot dataset", "truncated": "cannot read",
               "format": "unknown --format 'zarr'"}[case]
    if case == "empty":
        root.mkdir()
    elif case == "not-a-dataset":
        root.mkdir()
        (root / "notes.txt").write_text("hello")
    elif case == "truncated":
        copy(digits, tmp_path, "ds")
        data = root / DATA_FILE
        data.write_bytes(data.read_bytes()[:3000])
        argv = ["export", root, "--out", tmp_path / "x.hdf5"]
    elif case == "format":
        argv = ["export", digits, "--format", "zarr", "--out", tmp_path / "x.zarr"]
    for action in ([argv] if case in ("truncated", "format") else
                   [argv, ["plot", root, "--out", tmp_path / "p.png"],
                    ["export", root, "--out", tmp_path / "x.hdf5"]]):
        with pytest.raises(NdpError, match=message) as err:
            cli(*action)
        assert "\n" not in str(err.value)
    assert not (tmp_path / "x.hdf5").exists() and not (tmp_path / "p.png").exists()
