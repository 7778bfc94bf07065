import json
import re
import shutil

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.cli import main
from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.data.digit_dataset import write_digit_dataset
from ndp_il.data.hdf5 import export_hdf5, feature_paths, import_hdf5
from ndp_il.data.validate import validate_dataset
from ndp_il.data.writer import LeRobotWriter

ROBOT_FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (7,), "names": [f"q{i}" for i in range(7)]},
    "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "grip"]},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
}
ROBOT_LENGTHS = (5, 12, 20, 8, 17, 9)
# lerobot's quantile histogram of bool features (next.done) warns that it casts them to uint8
pytestmark = pytest.mark.filterwarnings("ignore:Converting input from bool:RuntimeWarning")


def write_robot_dataset(root, lengths=ROBOT_LENGTHS, seed=0):
    """Episodes of varying length; episode 2 switches task half way."""
    rng = np.random.default_rng(seed)
    with LeRobotWriter.create(root, fps=10, features=ROBOT_FEATURES, robot_type="sawyer",
                              repo_id="local/robot") as writer:
        for i, n in enumerate(lengths):
            done = np.zeros((n, 1), bool)
            done[-1] = True
            writer.add_episode({
                "observation.state": rng.normal(size=(n, 7)).astype(np.float32),
                "action": rng.uniform(-1, 1, (n, 4)).astype(np.float32),
                "next.reward": rng.uniform(0, 1, (n, 1)).astype(np.float32),
                "next.success": done & (i % 2 == 0),
                "next.done": done,
            }, "push the puck" if i != 2 else
                ["push the puck"] * (n // 2) + ["reach the goal"] * (n - n // 2))
        writer.set_splits({"train": "0:4", "test": "4:6"})
    return root


@pytest.fixture(scope="module")
def digits(tmp_path_factory):
    root = tmp_path_factory.mktemp("hdf5") / "digits"
    return write_digit_dataset(root, num=6, seed=2, test_fraction=1 / 3, progress=False)


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    return write_robot_dataset(tmp_path_factory.mktemp("hdf5") / "robot")


def load(root):
    return LeRobotDataset("local/x", root=root, video_backend=video_backend())


def assert_same_dataset(a_root, b_root):
    a, b = load(a_root), load(b_root)
    assert (a.num_episodes, a.num_frames) == (b.num_episodes, b.num_frames)
    for i in range(a.num_frames):
        x, y = a[i], b[i]
        assert x.keys() == y.keys()
        for key in x:
            if isinstance(x[key], torch.Tensor):
                assert x[key].dtype == y[key].dtype and torch.equal(x[key], y[key]), (i, key)
            else:
                assert x[key] == y[key], (i, key)
    for name in ("meta/info.json", "meta/stats.json"):
        assert json.loads((a_root / name).read_text()) == json.loads((b_root / name).read_text())
    for name in ("meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet"):
        assert pq.read_table(a_root / name).equals(pq.read_table(b_root / name)), name


@pytest.mark.slow
def test_digits_round_trip_keeps_every_value(digits, tmp_path):
    h5_file = export_hdf5(digits, tmp_path / "digits.hdf5")
    back = import_hdf5(h5_file, tmp_path / "back")
    assert_same_dataset(digits, back)
    assert json.loads((back / "meta/ndp_il.json").read_text()) == \
        json.loads((digits / "meta/ndp_il.json").read_text())
    assert json.loads((back / "meta/info.json").read_text())["splits"] == \
        {"train": "0:4", "test": "4:6"}
    assert validate_dataset(back) == []


def test_digits_file_has_the_robomimic_layout(digits, tmp_path):
    h5_file = export_hdf5(digits, tmp_path / "digits.hdf5")
    with h5py.File(h5_file) as f:
        data = f["data"]
        assert sorted(data) == [f"demo_{i}" for i in range(6)]
        assert int(data.attrs["total"]) == 6 * 301
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "pen_tracer"
        lerobot = env_args["lerobot"]
        assert lerobot["fps"] == 100 and lerobot["splits"] == {"train": "0:4", "test": "4:6"}
        assert lerobot["episode_tasks"][3] == ["write the digit 3"]
        assert lerobot["ndp_il_meta"]["kind"] == "digits"
        assert json.loads(data.attrs["lerobot_feature_paths"])["observation.image"] == "obs/image"
        demo = data["demo_3"]
        assert demo.attrs["num_samples"] == 301 and demo.attrs["task"] == "write the digit 3"
        image = demo["obs/image"]
        assert image.dtype == np.uint8 and image.shape == (301, 40, 40, 3)
        assert image.chunks == (1, 40, 40, 3) and image.compression == "gzip"
        assert image.attrs["lerobot_feature"] == "observation.image"
        assert (image[0] == image[300]).all() and image[0].max() > 200
        state = demo["obs/state"][()]
        assert state.dtype == np.float32 and state.shape == (301, 2)
        assert demo["obs/state"].compression == "gzip"
        assert "states" not in demo  # no simulator state, and no copy of the observation
        np.testing.assert_array_equal(demo["next_obs/state"][()], state[[*range(1, 301), 300]])
        assert demo["next_obs/image"].shape == (301, 40, 40, 3)
        np.testing.assert_array_equal(demo["extra/action"][1:299], state[2:300])  # raw pixels
        offset, scale = data.attrs["action_offset"], data.attrs["action_scale"]
        np.testing.assert_allclose(offset + scale * demo["actions"][()], demo["extra/action"],
                                   rtol=0, atol=1e-5)
        assert json.loads(data.attrs["lerobot_feature_paths"])["action"] == "extra/action"
        assert env_args["type"] == 2 and env_args["env_kwargs"] == {}
        assert demo["rewards"].dtype == np.float32 and not demo["rewards"][()].any()
        assert demo["dones"][()].tolist() == [0] * 300 + [1]
        assert demo["extra/label"][()].reshape(-1).tolist() == [3] * 301
        assert [n.decode() for n in f["mask/train"][()]] == [f"demo_{i}" for i in range(4)]
        assert [n.decode() for n in f["mask/valid"][()]] == ["demo_4", "demo_5"]
        assert [n.decode() for n in f["mask/test"][()]] == ["demo_4", "demo_5"]


@pytest.mark.slow
def test_robot_round_trip_keeps_every_value(robot, tmp_path):
    h5_file = export_hdf5(robot, tmp_path / "robot.hdf5")
    with h5py.File(h5_file) as f:
        demo = f["data/demo_2"]
        assert demo["rewards"].shape == (20,) and demo["rewards"].dtype == np.float32
        assert demo["dones"].dtype == np.uint8 and demo["dones"][()].tolist() == [0] * 19 + [1]
        assert demo["extra/next.success"].dtype == np.uint8
        assert "states" not in demo and demo["obs/state"].shape == (20, 7)
        assert demo["next_obs/state"].shape == (20, 7)
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "sawyer"
        assert f["data"].attrs["action_scale"].tolist() == [1.0] * 4
        assert json.loads(demo.attrs["tasks"]) == ["push the puck", "reach the goal"]
        assert demo["task_index"][()].tolist() == [0] * 10 + [1] * 10
        assert [len(f[f"data/demo_{i}/actions"]) for i in range(6)] == list(ROBOT_LENGTHS)
    back = import_hdf5(h5_file, tmp_path / "back")
    assert_same_dataset(robot, back)
    info = json.loads((back / "meta/info.json").read_text())
    assert info["features"]["next.done"]["dtype"] == "bool"
    assert info["robot_type"] == "sawyer" and info["fps"] == 10
    assert load(back)[5 + 12 + 15]["task"] == "reach the goal"


def test_export_reads_one_episode_at_a_time(robot, tmp_path, monkeypatch):
    reads = []
    read_row_groups, read_table = pq.ParquetFile.read_row_groups, pq.read_table

    def spy(self, row_groups, *args, **kwargs):
        table = read_row_groups(self, row_groups, *args, **kwargs)
        reads.append(table.num_rows)
        return table

    def no_bulk_data_reads(source, *args, **kwargs):
        assert "data/chunk" not in str(source), "export must not read whole data files"
        return read_table(source, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetFile, "read_row_groups", spy)
    monkeypatch.setattr(pq, "read_table", no_bulk_data_reads)
    export_hdf5(robot, tmp_path / "robot.hdf5")
    assert reads == list(ROBOT_LENGTHS)  # one row group (= one episode) per read


def write_robomimic(path, lengths=(6, 4, 7, 5, 3, 4, 3, 5, 4, 6, 3), train=None, valid=None,
                    seed=0, env_name="Lift"):
    rng = np.random.default_rng(seed)
    arrays = []
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for i, n in enumerate(lengths):
            demo = data.create_group(f"demo_{i}")
            values = {
                "obs/agentview_image": rng.integers(0, 256, (n, 8, 6, 3), dtype=np.uint8),
                "obs/robot0_eef_pos": rng.normal(size=(n, 3)),
                "obs/gripper_qpos": rng.normal(size=n),
                "actions": rng.uniform(-1, 1, (n, 7)),
                "rewards": (np.arange(n) == n - 1).astype(np.float64),
                "dones": (np.arange(n) == n - 1).astype(np.int64),
                "states": rng.normal(size=(n, 10)),
                "next_obs/robot0_eef_pos": rng.normal(size=(n, 3)),
            }
            for key, value in values.items():
                demo.create_dataset(key, data=value)
            demo.attrs["num_samples"] = n
            arrays.append(values)
        data.attrs["total"] = sum(lengths)
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1,
                                             "env_kwargs": {"robots": ["Panda"]}})
        names = [f"demo_{i}" for i in range(len(lengths))]
        f.create_dataset("mask/train", data=np.array(train or names[:8], dtype="S"))
        f.create_dataset("mask/valid", data=np.array(valid or names[8:], dtype="S"))
    return arrays


def test_foreign_robomimic_file_is_mapped_to_lerobot_features(tmp_path):
    arrays = write_robomimic(tmp_path / "lift.hdf5")
    root = import_hdf5(tmp_path / "lift.hdf5", tmp_path / "lift")
    info = json.loads((root / "meta/info.json").read_text())
    features = {k: (ft["dtype"], tuple(ft["shape"])) for k, ft in info["features"].items()}
    assert features["observation.agentview_image"] == ("image", (8, 6, 3))
    assert features["observation.robot0_eef_pos"] == ("float32", (3,))
    assert features["observation.gripper_qpos"] == ("float32", (1,))
    assert features["action"] == ("float32", (7,))
    assert features["next.reward"] == ("float32", (1,))
    assert features["next.done"] == ("bool", (1,))
    assert features["states"] == ("float32", (10,))
    assert info["fps"] == 20 and info["robot_type"] == "Panda"
    assert info["splits"] == {"train": "0:8", "test": "8:11"}
    ds = load(root)
    assert ds.num_episodes == 11 and ds.num_frames == sum(len(a["actions"]) for a in arrays)
    frame = 0
    for episode, values in enumerate(arrays):  # demo_10 comes after demo_9, not demo_1
        for t in range(len(values["actions"])):
            item = ds[frame]
            assert int(item["episode_index"]) == episode and item["task"] == "Lift"
            image = (item["observation.agentview_image"] * 255).round().to(torch.uint8)
            assert torch.equal(image.permute(1, 2, 0),
                               torch.from_numpy(values["obs/agentview_image"][t]))
            assert torch.equal(item["observation.robot0_eef_pos"], torch.from_numpy(
                values["obs/robot0_eef_pos"][t].astype(np.float32)))
            assert float(item["observation.gripper_qpos"]) == \
                np.float32(values["obs/gripper_qpos"][t])
            assert torch.equal(item["action"],
                               torch.from_numpy(values["actions"][t].astype(np.float32)))
            assert torch.equal(item["states"],
                               torch.from_numpy(values["states"][t].astype(np.float32)))
            assert bool(item["next.done"]) == bool(values["dones"][t])
            assert float(item["next.reward"]) == values["rewards"][t]
            frame += 1
    meta = json.loads((root / "meta/ndp_il.json").read_text())
    assert meta["kind"] == "hdf5_import" and meta["masks"]["valid"] == [8, 9, 10]
    assert meta["skipped"] == ["next_obs"] and "observation.next_obs" not in info["features"]
    assert validate_dataset(root) == []


@pytest.mark.slow
def test_foreign_options_and_non_contiguous_masks(tmp_path):
    names = [f"demo_{i}" for i in range(11)]
    write_robomimic(tmp_path / "lift.hdf5", train=names[::2], valid=names[1::2])
    root = import_hdf5(tmp_path / "lift.hdf5", tmp_path / "lift", fps=15, task="lift the cube")
    info = json.loads((root / "meta/info.json").read_text())
    assert info["fps"] == 15 and info["splits"] == {"train": "0:11"}
    meta = json.loads((root / "meta/ndp_il.json").read_text())
    assert meta["masks"]["train"] == list(range(0, 11, 2))
    assert meta["masks"]["valid"] == list(range(1, 11, 2))
    assert "not contiguous" in meta["note"]
    assert load(root)[0]["task"] == "lift the cube"


def no_leftovers(folder, keep):
    return sorted(p.name for p in folder.iterdir()) == sorted(keep)


@pytest.mark.parametrize("damage", ["missing", "text", "no-data", "no-demos", "lengths", "nan",
                                    "obs-nan", "bad-mask"])
def test_bad_hdf5_input_gives_one_line_errors_and_no_output(tmp_path, damage):
    path = tmp_path / "in.hdf5"
    messages = {"missing": "does not exist", "text": "not an HDF5 file",
                "no-data": "no 'data' group", "no-demos": "no demo_<i> groups",
                "lengths": "demo_2 has mismatched lengths", "nan": "actions contains NaN",
                "obs-nan": "obs/robot0_eef_pos contains NaN", "bad-mask": "not demos in data"}
    if damage == "text":
        path.write_text("hello")
    elif damage == "no-data":
        with h5py.File(path, "w") as f:
            f.create_dataset("x", data=np.zeros(3))
    elif damage == "no-demos":
        with h5py.File(path, "w") as f:
            f.create_group("data").attrs["total"] = 0
    elif damage != "missing":
        write_robomimic(path, valid=["demo_8", "demo_99"] if damage == "bad-mask" else None)
        with h5py.File(path, "a") as f:
            demo = f["data/demo_2"]
            if damage == "lengths":
                del demo["actions"]
                demo.create_dataset("actions", data=np.zeros((6, 7)))
            elif damage == "nan":
                demo["actions"][3, 1] = np.nan
            elif damage == "obs-nan":
                demo["obs/robot0_eef_pos"][0, 0] = np.inf
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(NdpError, match=messages[damage]) as err:
        import_hdf5(path, tmp_path / "out")
    assert "\n" not in str(err.value)
    assert no_leftovers(tmp_path, before)


def test_existing_outputs_are_refused_and_kept(robot, tmp_path):
    out = tmp_path / "robot.hdf5"
    out.write_bytes(b"keep")
    with pytest.raises(NdpError, match="already exists"):
        export_hdf5(robot, out)
    assert out.read_bytes() == b"keep"
    export_hdf5(robot, out, overwrite=True)
    assert h5py.is_hdf5(out)
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "notes.txt").write_text("keep")  # an empty folder may be filled
    with pytest.raises(NdpError, match="already exists"):
        import_hdf5(out, tmp_path / "ds")
    assert (tmp_path / "ds" / "notes.txt").read_text() == "keep"
    with pytest.raises(NdpError, match="does not exist"):
        export_hdf5(tmp_path / "nothing", tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists()


@pytest.mark.slow
def test_collected_robot_dataset_round_trip_keeps_every_value(tmp_path):
    from ndp_il.collection.collect import collect

    rng = np.random.default_rng(0)
    collect("pick", tmp_path / "collected", 2, lambda obs: rng.uniform(-1, 1, 7), seed=3,
            max_steps=8, progress=False)
    export_hdf5(tmp_path / "collected", tmp_path / "collected.hdf5")
    import_hdf5(tmp_path / "collected.hdf5", tmp_path / "back")
    assert_same_dataset(tmp_path / "collected", tmp_path / "back")
    assert validate_dataset(tmp_path / "back") == []


# ------------------------------------------------------- issue 21: names, NaN, task checks
IMAGE = {"dtype": "image", "shape": (4, 5, 3), "names": ["height", "width", "channels"]}
VECTOR = {"dtype": "float32", "shape": (2,), "names": None}


def test_observation_names_have_no_dots_and_stay_unique():
    paths = feature_paths({
        "observation.images.side": IMAGE, "observation.images_side": IMAGE,
        "observation.state": VECTOR, "observation.environment_state": VECTOR,
        "observation.a/b.c": VECTOR, "action": VECTOR, "next.success": VECTOR})
    assert paths == {
        "observation.images.side": "obs/images_side_2",  # images_side is a feature already
        "observation.images_side": "obs/images_side", "observation.state": "obs/state",
        "observation.environment_state": "obs/environment_state",
        "observation.a/b.c": "obs/a%2Fb_c", "action": "actions",
        "next.success": "extra/next.success"}


@pytest.fixture(scope="module")
def camera(tmp_path_factory):
    """Two episodes of a camera stream and a state, PNG frames."""
    root = tmp_path_factory.mktemp("hdf5") / "camera"
    rng = np.random.default_rng(4)
    with LeRobotWriter.create(root, fps=10, features={
            "observation.images.side": IMAGE, "observation.state": VECTOR,
            "action": VECTOR}, repo_id="local/camera") as writer:
        for n in (3, 5):
            writer.add_episode({
                "observation.images.side": rng.integers(0, 256, (n, 4, 5, 3), dtype=np.uint8),
                "observation.state": rng.normal(size=(n, 2)).astype(np.float32),
                "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32)}, "look")
    return root


def test_camera_export_uses_robomimic_safe_names_and_round_trips(camera, tmp_path):
    path = export_hdf5(camera, tmp_path / "camera.hdf5")
    with h5py.File(path) as f:
        assert sorted(f["data/demo_1/obs"]) == ["images_side", "state"]
        assert sorted(f["data/demo_1/next_obs"]) == ["images_side", "state"]
        assert f["data/demo_1/obs/images_side"].attrs["lerobot_feature"] == \
            "observation.images.side"
        assert json.loads(f["data"].attrs["lerobot_feature_paths"])[
            "observation.images.side"] == "obs/images_side"
    assert_same_dataset(camera, import_hdf5(path, tmp_path / "back"))


def test_older_exports_with_dotted_names_still_import_exactly(camera, tmp_path):
    path = export_hdf5(camera, tmp_path / "old.hdf5")
    with h5py.File(path, "a") as f:  # what the export wrote before the names lost their dots
        for demo in f["data"].values():
            for group in ("obs", "next_obs"):
                demo[group].move("images_side", "images.side")
        data = f["data"]
        paths = json.loads(data.attrs["lerobot_feature_paths"])
        paths["observation.images.side"] = "obs/images.side"
        data.attrs["lerobot_feature_paths"] = json.dumps(paths)
        env_args = json.loads(data.attrs["env_args"])
        env_args["lerobot"]["feature_paths"] = paths
        data.attrs["env_args"] = json.dumps(env_args)
    assert_same_dataset(camera, import_hdf5(path, tmp_path / "back"))


def test_a_copy_without_env_args_keeps_the_recorded_feature_names(camera, tmp_path):
    path = export_hdf5(camera, tmp_path / "bare.hdf5")
    with h5py.File(path, "a") as f:
        del f["data"].attrs["env_args"]
        images = f["data/demo_1/obs/images_side"][()]
    root = import_hdf5(path, tmp_path / "bare", task="look")
    features = json.loads((root / "meta/info.json").read_text())["features"]
    assert "observation.images.side" in features and "observation.images_side" not in features
    assert "observation.state" in features
    item = load(root)[3 + 2]
    pixels = (item["observation.images.side"] * 255).round().to(torch.uint8).permute(1, 2, 0)
    assert torch.equal(pixels, torch.from_numpy(images[2]))


def with_bad_value(source, root, feature, row, value):
    """A copy of a dataset with one value of ``feature`` replaced (LeRobotWriter refuses NaN)."""
    shutil.copytree(source, root)
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    column = table.column(feature)
    values = np.stack(column.to_numpy(zero_copy_only=False)).astype(np.float32)
    values[row, 1] = value
    index = table.schema.get_field_index(feature)
    table = table.set_column(index, table.schema.field(index),
                             pa.array(list(values), type=column.type))
    pq.write_table(table, path)
    return root


@pytest.mark.parametrize(("feature", "value", "stats"), [
    ("action", np.nan, True), ("action", np.inf, False), ("observation.state", -np.inf, True)])
def test_non_finite_values_are_refused_on_export_and_nothing_is_written(
        robot, tmp_path, capsys, feature, value, stats):
    root = with_bad_value(robot, tmp_path / "bad", feature, ROBOT_LENGTHS[0] + 3, value)
    if not stats:  # the action range then comes from a pass over the actions
        (root / "meta/stats.json").unlink()
    out = tmp_path / "out" / "bad.hdf5"
    out.parent.mkdir()
    fragment = f"episode 1: feature '{feature}' contains NaN or inf (frame 3)"
    with pytest.raises(NdpError, match=re.escape(fragment)) as err:
        export_hdf5(root, out)
    assert "\n" not in str(err.value) and "robomimic cannot train on it" in str(err.value)
    assert main(["dataset", "export", str(root), "--out", str(out)]) == 2
    lines = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines()
             if line.strip() and "%|" not in line]
    assert len(lines) == 1 and fragment in lines[0], lines
    assert list(out.parent.iterdir()) == []


@pytest.fixture(scope="module")
def pick_hdf5(tmp_path_factory):
    from ndp_il.collection.collect import collect

    folder = tmp_path_factory.mktemp("hdf5")
    rng = np.random.default_rng(0)
    collect("pick", folder / "pick", 2, lambda obs: rng.uniform(-1, 1, 7), seed=3,
            max_steps=4, progress=False)
    return export_hdf5(folder / "pick", folder / "pick.hdf5")


def refused_task(path, out, task):
    with pytest.raises(NdpError, match="env metadata names task") as err:
        import_hdf5(path, out, task=task)
    assert "\n" not in str(err.value) and not out.exists()
    assert not list(out.parent.glob(".*.ndp-*"))
    return str(err.value)


@pytest.mark.slow
def test_an_export_imports_only_as_its_recorded_task(pick_hdf5, tmp_path):
    message = refused_task(pick_hdf5, tmp_path / "push", "push")
    assert message == f"{pick_hdf5}'s env metadata names task pick (ndp_il/Pick-v0), not push; " \
        "refusing to import it as push"
    for other in ("ndp_il/Push-v0", "pick up the cube and throw it into the bin", "digits"):
        refused_task(pick_hdf5, tmp_path / "x", other)  # another task, or any other text
    for same in ("pick", "ndp_il/Pick-v0", "PICK", "pick up the cube and hold it up"):
        import_hdf5(pick_hdf5, tmp_path / same.replace("/", "_"), task=same)
    assert_same_dataset(pick_hdf5.parent / "pick", tmp_path / "pick")  # still exact


def renamed_task(source, target, task, env_id):
    """A copy of an export whose env metadata (env_name, recorded task) says ``task``."""
    shutil.copy(source, target)
    with h5py.File(target, "a") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        env_args["env_name"] = env_id
        env_args["lerobot"]["ndp_il_meta"]["task"] = task
        f["data"].attrs["env_args"] = json.dumps(env_args)
    return target


@pytest.mark.slow
def test_an_export_whose_env_metadata_contradicts_its_features_is_refused(pick_hdf5, tmp_path,
                                                                          capsys):
    push = renamed_task(pick_hdf5, tmp_path / "push.hdf5", "push", "ndp_il/Push-v0")
    expected = (f"{push}'s env metadata names task push (ndp_il/Push-v0), but its features are "
                f"not push's: observation.state has shape (29,), push's has (8,); correct the "
                f"file's env_args before importing it")
    for task in (None, "push"):
        with pytest.raises(NdpError) as err:
            import_hdf5(push, tmp_path / "out", task=task)
        assert str(err.value) == expected
    assert main(["dataset", "import", str(push), "--out", str(tmp_path / "out")]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and expected in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["push.hdf5"]  # nothing written
    # pick's shapes with another entry name: a feature of another robot
    with h5py.File(renamed_task(pick_hdf5, tmp_path / "env.hdf5", "pick", "ndp_il/Pick-v0"),
                   "a") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        env_args["lerobot"]["features"]["action"]["names"][0] = "gripper"
        f["data"].attrs["env_args"] = json.dumps(env_args)
    with pytest.raises(NdpError, match=r"action entry 0 is 'gripper', pick's is "
                                       r"'arm_target_step0'"):
        import_hdf5(tmp_path / "env.hdf5", tmp_path / "out")
    # an existing dataset that says push over pick's data is not valid
    root = import_hdf5(pick_hdf5, tmp_path / "pick")
    meta = json.loads((root / "meta/ndp_il.json").read_text())
    (root / "meta/ndp_il.json").write_text(json.dumps({**meta, "task": "push"}))
    assert "meta/ndp_il.json names task push, but the features are not push's: " \
        "observation.state has shape (29,), push's has (8,)" in validate_dataset(root)


def test_the_digits_export_names_no_robot_task(digits, tmp_path):
    path = export_hdf5(digits, tmp_path / "digits.hdf5")
    assert "names task pen_tracer, not pick" in refused_task(path, tmp_path / "d", "pick")
    assert main(["dataset", "import", str(path), "--out", str(tmp_path / "d"),
                 "--task", "pick"]) == 2


@pytest.mark.slow
def test_a_foreign_file_is_refused_as_one_of_our_tasks(tmp_path):
    write_robomimic(tmp_path / "lift.hdf5")
    for ours in ("pick", "ndp_il/Push-v0", "Pick up the cube and hold it up"):
        assert f"names task Lift, not {ours}" in refused_task(tmp_path / "lift.hdf5",
                                                              tmp_path / "x", ours)
    write_robomimic(tmp_path / "ours.hdf5", lengths=(3, 4), train=["demo_0"], valid=["demo_1"],
                    env_name="ndp_il/Pick-v0")
    assert "names task pick (ndp_il/Pick-v0), not push" in refused_task(
        tmp_path / "ours.hdf5", tmp_path / "x", "push")
    root = import_hdf5(tmp_path / "ours.hdf5", tmp_path / "pick", task="pick")
    assert load(root)[0]["task"] == "pick"
    with h5py.File(tmp_path / "lift.hdf5", "a") as f:  # nothing names a task: any --task goes
        del f["data"].attrs["env_args"]
    assert load(import_hdf5(tmp_path / "lift.hdf5", tmp_path / "any", task="pick"))[0][
        "task"] == "pick"
