"""robomimic 0.3.0's own code (training, datasets, metadata, get_dataset_info) on our exports."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import robomimic.envs.env_base as EB
import robomimic.utils.env_utils as EnvUtils
import robomimic.utils.file_utils as FileUtils
import robomimic.utils.obs_utils as ObsUtils
import torch
from robomimic.config import config_factory
from robomimic.utils.dataset import SequenceDataset

from ndp_il.cli import main
from ndp_il.core.errors import NdpError
from ndp_il.data.digit_dataset import write_digit_dataset
from ndp_il.data.hdf5 import export_hdf5, import_hdf5
from ndp_il.data.writer import LeRobotWriter
from ndp_il.envs.registry import TASK_SPECS

# lerobot's quantile histogram of bool features (next.done) warns that it casts them to uint8
pytestmark = pytest.mark.filterwarnings("ignore:Converting input from bool:RuntimeWarning")
PICK_STEPS = 50
CAMERA = "observation.images.side"
SIM_NAMES = [f"qpos{i}" for i in range(4)] + [f"qvel{i}" for i in range(3)]


@pytest.fixture(scope="module")
def pick(tmp_path_factory):
    """3 episodes of the shipped Pick expert, collected by the CLI (with sim_state)."""
    root = tmp_path_factory.mktemp("robomimic") / "pick"
    assert main(["collect", "--task", "pick", "--episodes", "3", "--seed", "0",
                 "--out", str(root)]) == 0
    return root


@pytest.fixture(scope="module")
def pick_hdf5(pick, tmp_path_factory):
    return export_hdf5(pick, tmp_path_factory.mktemp("robomimic") / "pick.hdf5")


@pytest.fixture(scope="module")
def digits(tmp_path_factory):
    root = tmp_path_factory.mktemp("robomimic") / "digits"
    return write_digit_dataset(root, num=4, seed=0, test_fraction=0.25, progress=False)


@pytest.fixture(scope="module")
def sim_state_dataset(tmp_path_factory):
    """A robot dataset with the per-frame MuJoCo state, as collect records it on main."""
    root = tmp_path_factory.mktemp("robomimic") / "sim"
    rng = np.random.default_rng(1)
    features = {
        "observation.state": {"dtype": "float32", "shape": (5,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "sim_state": {"dtype": "float64", "shape": (7,), "names": SIM_NAMES},
    }
    with LeRobotWriter.create(root, fps=20, features=features, robot_type="jaco",
                              repo_id="local/sim") as writer:
        for n in (6, 9, 4):
            writer.add_episode({
                "observation.state": rng.normal(size=(n, 5)).astype(np.float32),
                "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
                "sim_state": rng.normal(size=(n, 7)),
            }, "pick up the cube and hold it up")
    return root


@pytest.fixture
def robomimic_globals():
    """robomimic's train() sets torch's thread count and the global seeds: put them back."""
    threads, torch_rng, numpy_rng = (torch.get_num_threads(), torch.get_rng_state(),
                                     np.random.get_state())
    yield
    torch.set_num_threads(threads)
    torch.set_rng_state(torch_rng)
    np.random.set_state(numpy_rng)


def robomimic_config(algo, data, out, validate=False):
    """robomimic's default config of ``algo`` on our state, rollouts off, 2 epochs of 3 steps."""
    config = config_factory(algo)
    with config.values_unlocked():
        config.train.data = str(data)
        config.train.output_dir = str(out)
        config.train.hdf5_load_next_obs = True  # robomimic's default (BC's own config: off)
        config.train.num_epochs = 2
        config.train.batch_size = 8
        config.experiment.name = "test"
        config.experiment.epoch_every_n_steps = 3
        config.experiment.validation_epoch_every_n_steps = 2
        config.experiment.rollout.enabled = False
        config.experiment.render_video = False
        config.experiment.logging.log_tb = False
        config.experiment.logging.terminal_output_to_txt = False
        config.experiment.save.every_n_epochs = 2
        config.observation.modalities.obs.low_dim = ["state", "environment_state"]
        config.observation.modalities.obs.rgb = []
        if validate:
            config.experiment.validate = True
            config.train.hdf5_filter_key = "train"
            config.train.hdf5_validation_filter_key = "valid"
    config.lock()
    return config


def robomimic_image_config(data, out, epochs=4):
    """robomimic's BC on a camera stream (rgb ``images_side``) and the robot's state: a small
    encoder (ShallowConv, 16 features) on tiny frames, ``epochs`` epochs of 3 steps."""
    config = robomimic_config("bc", data, out)
    with config.values_unlocked():
        config.train.hdf5_load_next_obs = False
        config.train.num_epochs = epochs
        config.experiment.save.every_n_epochs = epochs
        config.observation.modalities.obs.low_dim = ["state"]
        config.observation.modalities.obs.rgb = ["images_side"]
        core = config.observation.encoder.rgb.core_kwargs
        core.backbone_class = "ShallowConv"
        core.backbone_kwargs = {}
        core.feature_dimension = 16
        config.algo.optim_params.policy.learning_rate.initial = 1e-3
    config.lock()
    return config


def epoch_losses(stdout):
    """The ``Loss`` of every ``Train Epoch N`` log robomimic's train() printed, in order."""
    decoder, losses = json.JSONDecoder(), []
    for found in re.finditer(r"^Train Epoch (\d+)$", stdout, flags=re.MULTILINE):
        log, _ = decoder.raw_decode(stdout, found.end() + 1)
        assert int(found.group(1)) == len(losses) + 1
        losses.append(float(log["Loss"]))
    return losses


def robomimic_train(config):
    """robomimic's train.py entry (``train(config, device)``); returns the final checkpoint."""
    from robomimic.scripts.train import train

    train(config, device=torch.device("cpu"))
    checkpoints = list(Path(config.train.output_dir).rglob("*.pth"))
    assert len(checkpoints) == 1
    return checkpoints[0]


@pytest.fixture(scope="module")
def pick_camera_hdf5(tmp_path_factory):
    """2 short Pick expert episodes collected with the side camera (PNG frames), the frames
    cut down to 24 x 32 (every 10th pixel: software rendering and a CPU encoder are slow),
    exported."""
    from ndp_il.data.episodes import DEFAULT_KEYS, episode_feature, iter_episodes
    from ndp_il.data.reader import read_layout

    folder = tmp_path_factory.mktemp("robomimic")
    assert main(["collect", "--task", "pick", "--episodes", "2", "--seed", "0", "--max-steps",
                 "8", "--video", "--image-format", "png", "--out", str(folder / "cam")]) == 0
    layout = read_layout(folder / "cam")
    features = {k: ft for k, ft in layout.features.items() if k not in DEFAULT_KEYS}
    assert features[CAMERA]["shape"] == [240, 320, 3]
    features[CAMERA] = {**features[CAMERA], "shape": (24, 32, 3)}
    small = folder / "small"
    with LeRobotWriter.create(small, fps=layout.info["fps"], features=features,
                              robot_type=layout.info["robot_type"],
                              repo_id="local/small") as writer:
        for episode in iter_episodes(layout, list(features)):
            frames = {key: episode_feature(layout, episode, key) for key in features}
            frames[CAMERA] = np.ascontiguousarray(frames[CAMERA][:, ::10, ::10])
            writer.add_episode(frames, episode.tasks[0])
    (small / "meta/ndp_il.json").write_bytes((folder / "cam/meta/ndp_il.json").read_bytes())
    return export_hdf5(small, folder / "cam.hdf5")


def sequence_dataset(path, **kwargs):
    ObsUtils.initialize_obs_modality_mapping_from_dict({"low_dim": ["state"]})
    options = {"obs_keys": ["state"], "dataset_keys": ["actions", "rewards", "dones"],
               "hdf5_cache_mode": "all", **kwargs}
    return SequenceDataset(path, **options)


def masks(path):
    with h5py.File(path) as f:
        return {name: [n.decode() for n in f["mask"][name][()]] for name in f["mask"]}


# -------------------------------------------------------------------- 5. next_obs, train.py
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["bc", "iql"])
def test_robomimic_trains_on_an_exported_collection(pick_hdf5, tmp_path, algo,
                                                    robomimic_globals):
    checkpoint = robomimic_train(robomimic_config(algo, pick_hdf5, tmp_path / "out"))
    policy, ckpt = FileUtils.policy_from_checkpoint(ckpt_path=str(checkpoint), device="cpu")
    assert ckpt["env_metadata"]["env_name"] == "ndp_il/Pick-v0"
    policy.start_episode()
    with h5py.File(pick_hdf5) as f:
        action = policy(ob={key: f[f"data/demo_0/obs/{key}"][0]
                            for key in ("state", "environment_state")})
    assert action.shape == (7,) and np.all(np.abs(action) <= 1)


@pytest.mark.slow
def test_robomimic_trains_image_bc_on_a_camera_export(pick_camera_hdf5, tmp_path, capsys,
                                                      robomimic_globals):
    with h5py.File(pick_camera_hdf5) as f:
        image = f["data/demo_0/obs/images_side"]
        assert image.dtype == np.uint8 and image.shape == (8, 24, 32, 3)
        assert image.attrs["lerobot_feature"] == CAMERA
        assert all("." not in key for key in f["data/demo_0/obs"])  # robomimic module names
        first = {key: f[f"data/demo_0/obs/{key}"][0] for key in ("state", "images_side")}
    config = robomimic_image_config(pick_camera_hdf5, tmp_path / "out")
    # robomimic's train.py prints a failed run and exits 0; train() itself raises
    checkpoint = robomimic_train(config)
    losses = epoch_losses(capsys.readouterr().out)
    assert len(losses) == 4 and all(math.isfinite(loss) for loss in losses), losses
    assert losses[-1] < 0.7 * losses[0], losses  # it learned
    policy, ckpt = FileUtils.policy_from_checkpoint(ckpt_path=str(checkpoint), device="cpu")
    assert sorted(ckpt["shape_metadata"]["all_obs_keys"]) == ["images_side", "state"]
    assert ckpt["env_metadata"]["env_kwargs"]["camera"] == "side"
    policy.start_episode()  # robomimic's env wrappers hand images over as CHW floats in [0, 1]
    action = policy(ob=ObsUtils.process_obs_dict(first))
    assert action.shape == (7,) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)


def test_next_obs_is_the_next_frame_and_the_last_repeats(pick_hdf5):
    with h5py.File(pick_hdf5) as f:
        for i in range(3):
            obs, nxt = f[f"data/demo_{i}/obs/state"][()], f[f"data/demo_{i}/next_obs/state"][()]
            assert nxt.dtype == obs.dtype and nxt.shape == obs.shape == (PICK_STEPS, 29)
            np.testing.assert_array_equal(nxt[:-1], obs[1:])
            np.testing.assert_array_equal(nxt[-1], obs[-1])
            assert f[f"data/demo_{i}/dones"][-1] == 1
        first = f["data/demo_0/obs/state"][()]
    data = sequence_dataset(pick_hdf5, load_next_obs=True)
    assert len(data) == 3 * PICK_STEPS
    for t in (0, 17, PICK_STEPS - 1):
        item = data[t]
        np.testing.assert_array_equal(item["obs"]["state"][0], first[t])
        np.testing.assert_array_equal(item["next_obs"]["state"][0],
                                      first[min(t + 1, PICK_STEPS - 1)])


def test_image_streams_get_next_obs_and_a_constant_one_is_a_link(tmp_path):
    root = tmp_path / "cam"
    frames = np.arange(3 * 4 * 5 * 3, dtype=np.uint8).reshape(3, 4, 5, 3)
    still = np.repeat(frames[:1], 4, axis=0)
    with LeRobotWriter.create(root, fps=10, features={
            "observation.images.side": {"dtype": "image", "shape": (4, 5, 3),
                                        "names": ["height", "width", "channels"]},
            "action": {"dtype": "float32", "shape": (1,), "names": None}},
            repo_id="local/cam") as writer:
        for images in (frames, still):
            writer.add_episode({"observation.images.side": images,
                                "action": np.zeros((len(images), 1), np.float32)}, "look")
    path = export_hdf5(root, tmp_path / "cam.hdf5")
    with h5py.File(path) as f:
        moving, linked = f["data/demo_0"], f["data/demo_1"]
        nxt = moving["next_obs/images_side"]
        assert nxt.dtype == np.uint8 and nxt.chunks == (1, 4, 5, 3)
        np.testing.assert_array_equal(nxt[()], frames[[1, 2, 2]])
        assert "lerobot_feature" not in nxt.attrs and nxt.id != moving["obs/images_side"].id
        assert linked["next_obs/images_side"].id == linked["obs/images_side"].id  # no copy
        np.testing.assert_array_equal(linked["next_obs/images_side"][()], still)
    back = import_hdf5(path, tmp_path / "back")
    assert pq.read_table(back / "data/chunk-000/file-000.parquet").equals(
        pq.read_table(root / "data/chunk-000/file-000.parquet"))


# --------------------------------------------------------------------- 6. env_args, states
def test_env_args_have_robomimic_fields_and_build_our_env(pick, pick_hdf5):
    import gymnasium

    from ndp_il.envs.registry import register_envs

    env_meta = FileUtils.get_env_metadata_from_dataset(str(pick_hdf5))
    assert EnvUtils.get_env_type(env_meta=env_meta) == EB.EnvType.GYM_TYPE
    assert not EnvUtils.is_robosuite_env(env_meta=env_meta)
    assert env_meta["env_name"] == "ndp_il/Pick-v0"
    assert env_meta["env_kwargs"] == {"max_steps": PICK_STEPS}
    assert env_meta["lerobot"]["ndp_il_meta"]["task"] == "pick"
    register_envs()
    env = gymnasium.make(env_meta["env_name"], **env_meta["env_kwargs"])
    with h5py.File(pick_hdf5) as f:
        seed = int(f["data/demo_1/extra/episode_seed"][0, 0])
        robot, objects = (f[f"data/demo_1/obs/{key}"][0] for key in ("state",
                                                                       "environment_state"))
    obs, _ = env.reset(seed=seed)  # the collection reset episode 1 with this seed
    env.close()
    spec = TASK_SPECS["pick"]
    np.testing.assert_array_equal(obs[list(spec.robot_index)], robot)
    np.testing.assert_array_equal(obs[list(spec.environment_index)], objects)


def test_camera_collections_name_the_camera_in_env_kwargs(tmp_path):
    from ndp_il.data.hdf5 import _robomimic_env

    info = {"robot_type": "metaworld", "features": {"observation.images.corner": {}}}
    project = {"kind": "robot", "task": "push", "max_steps": 30, "camera": "corner"}
    assert _robomimic_env(info, project, []) == {
        "env_name": "ndp_il/Push-v0", "type": 2,
        "env_kwargs": {"max_steps": 30, "render_mode": "rgb_array", "camera_name": "corner"}}
    jaco = _robomimic_env({"robot_type": "jaco", "features": {"observation.images.wide": {}}},
                          {"kind": "robot", "task": "throw", "camera": "wide"}, [])
    assert jaco["env_kwargs"] == {"render_mode": "rgb_array", "camera": "wide"}
    # no meta/ndp_il.json (an imported dataset): the task text, the robot type and features
    # that fit the task still tell; features of other data name no task
    from ndp_il.envs.registry import task_spec

    spec = task_spec("pick")
    fits = {"observation.state": {"shape": (len(spec.robot_index),)},
            "observation.environment_state": {"shape": (len(spec.environment_index),)},
            "action": {"shape": (len(spec.action_names),)}}
    text = ["pick up the cube and hold it up"]
    assert _robomimic_env({"robot_type": "jaco", "features": fits}, None, text) \
        == {"env_name": "ndp_il/Pick-v0", "type": 2, "env_kwargs": {}}
    other = {**fits, "action": {"shape": (2,)}}
    assert _robomimic_env({"robot_type": "jaco", "features": other}, None, text)["env_name"] \
        == "jaco"


def test_digits_name_no_env_but_robomimic_reads_the_type(digits, tmp_path):
    path = export_hdf5(digits, tmp_path / "digits.hdf5")
    env_meta = FileUtils.get_env_metadata_from_dataset(str(path))
    assert EnvUtils.get_env_type(env_meta=env_meta) == EB.EnvType.GYM_TYPE
    assert env_meta["env_name"] == "pen_tracer" and env_meta["env_kwargs"] == {}


def test_states_are_the_simulator_state_and_round_trip(sim_state_dataset, tmp_path):
    path = export_hdf5(sim_state_dataset, tmp_path / "sim.hdf5")
    raw = pq.read_table(sim_state_dataset / "data/chunk-000/file-000.parquet")
    sim = np.stack(raw["sim_state"].to_numpy(zero_copy_only=False))
    with h5py.File(path) as f:
        states = np.concatenate([f[f"data/demo_{i}/states"][()] for i in range(3)])
        assert f["data/demo_1/states"].dtype == np.float64
        assert f["data/demo_1/states"].attrs["lerobot_feature"] == "sim_state"
        assert "extra" not in f["data/demo_1"]  # no second copy
        names = json.loads(f["data"].attrs["env_args"])["lerobot"]["features"]["sim_state"]
        assert names["names"] == SIM_NAMES
    np.testing.assert_array_equal(states, sim)
    data = sequence_dataset(path, dataset_keys=["actions", "states"], load_next_obs=False)
    # robomimic hands its batches out as float32
    np.testing.assert_array_equal(data[6 + 2]["states"][0], sim[6 + 2].astype(np.float32))
    back = import_hdf5(path, tmp_path / "back")
    for name in ("meta/info.json", "meta/stats.json"):
        assert json.loads((back / name).read_text()) == \
            json.loads((sim_state_dataset / name).read_text())
    assert pq.read_table(back / "data/chunk-000/file-000.parquet").equals(raw)


def test_a_collection_exports_its_mujoco_state_as_states(pick, pick_hdf5):
    raw = pq.read_table(pick / "data/chunk-000/file-000.parquet")
    sim = np.stack(raw["sim_state"].to_numpy(zero_copy_only=False))
    with h5py.File(pick_hdf5) as f:
        states = np.concatenate([f[f"data/demo_{i}/states"][()] for i in range(3)])
    assert states.shape == (3 * PICK_STEPS, 31)  # Jaco: nq 16 + nv 15
    np.testing.assert_array_equal(states, sim)


def test_without_sim_state_there_are_no_states(digits, tmp_path):
    path = export_hdf5(digits, tmp_path / "digits.hdf5")
    with h5py.File(path) as f:
        assert all("states" not in f[f"data/{demo}"] for demo in f["data"])


# ------------------------------------------------------------------------- 7. masks, splits
def test_only_non_empty_masks_are_written(pick_hdf5, digits, tmp_path):
    assert masks(pick_hdf5) == {"train": ["demo_0", "demo_1", "demo_2"]}  # no empty valid
    assert masks(export_hdf5(digits, tmp_path / "digits.hdf5")) == {
        "train": ["demo_0", "demo_1", "demo_2"], "valid": ["demo_3"], "test": ["demo_3"]}


@pytest.mark.slow
@pytest.mark.parametrize(("fraction", "valid"), [(0.3, 1), (0.34, 2), (0.5, 2)])
def test_valid_fraction_holds_out_the_last_demos(pick, tmp_path, fraction, valid):
    path = tmp_path / "pick.hdf5"
    assert main(["dataset", "export", str(pick), "--out", str(path),
                 "--valid-fraction", str(fraction)]) == 0
    assert valid == math.ceil(fraction * 3)
    names = [f"demo_{i}" for i in range(3)]
    assert masks(path) == {"train": names[:3 - valid], "valid": names[3 - valid:]}
    for key, count in (("train", 3 - valid), ("valid", valid)):
        assert len(sequence_dataset(path, filter_by_attribute=key)) == count * PICK_STEPS
    back = import_hdf5(path, tmp_path / "back")  # the dataset's own splits come back
    assert json.loads((back / "meta/info.json").read_text())["splits"] == \
        json.loads((pick / "meta/info.json").read_text())["splits"]


def test_valid_fraction_keeps_other_splits(digits, tmp_path):
    path = export_hdf5(digits, tmp_path / "digits.hdf5", valid_fraction=0.5)
    assert masks(path) == {"train": ["demo_0", "demo_1"], "valid": ["demo_2", "demo_3"],
                           "test": ["demo_3"]}


def test_robomimic_validates_on_the_valid_mask(pick, tmp_path, robomimic_globals):
    path = export_hdf5(pick, tmp_path / "pick.hdf5", valid_fraction=0.3)
    checkpoint = robomimic_train(robomimic_config("bc", path, tmp_path / "out", validate=True))
    assert checkpoint.stat().st_size > 0  # train() raises when validation fails


@pytest.mark.parametrize("fraction", [0.9, 1.0, 0.0, -0.5])
def test_bad_valid_fractions_are_refused_in_one_line(pick, tmp_path, fraction, capsys):
    with pytest.raises(NdpError, match="^valid_fraction") as err:
        export_hdf5(pick, tmp_path / "x.hdf5", valid_fraction=fraction)
    assert "\n" not in str(err.value) and not (tmp_path / "x.hdf5").exists()
    status = main(["dataset", "export", str(pick), "--out", str(tmp_path / "x.hdf5"),
                   "--valid-fraction", str(fraction)])
    assert status == 2 and "valid-fraction" in capsys.readouterr().err
    assert not (tmp_path / "x.hdf5").exists()


# ----------------------------------------------------------------- 8. actions in [-1, 1]
def get_dataset_info(path):
    return subprocess.run([sys.executable, "-m", "robomimic.scripts.get_dataset_info",
                           "--dataset", str(path)], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_get_dataset_info_accepts_digits_and_the_scale_gives_the_raw_actions(digits, tmp_path):
    path = export_hdf5(digits, tmp_path / "digits.hdf5")
    result = get_dataset_info(path)
    assert result.returncode == 0, result.stderr
    assert "action min: -1.0" in result.stdout and "action max: 1.0" in result.stdout
    raw = pq.read_table(digits / "data/chunk-000/file-000.parquet")
    action = np.stack(raw["action"].to_numpy(zero_copy_only=False)).astype(np.float32)
    with h5py.File(path) as f:
        offset, scale = f["data"].attrs["action_offset"], f["data"].attrs["action_scale"]
        assert offset.shape == scale.shape == (2,) and (scale > 1).all()
        normalised = np.concatenate([f[f"data/demo_{i}/actions"][()] for i in range(4)])
        kept = np.concatenate([f[f"data/demo_{i}/extra/action"][()] for i in range(4)])
        assert normalised.dtype == np.float32 and np.abs(normalised).max() == 1
    np.testing.assert_array_equal(kept, action)  # raw values kept exactly (import is exact)
    np.testing.assert_allclose(offset + scale * normalised, action, rtol=0, atol=1e-5)


def test_actions_within_bounds_are_kept_with_an_identity_scale(pick, pick_hdf5):
    raw = pq.read_table(pick / "data/chunk-000/file-000.parquet")
    action = np.stack(raw["action"].to_numpy(zero_copy_only=False))
    with h5py.File(pick_hdf5) as f:
        assert f["data"].attrs["action_offset"].tolist() == [0.0] * 7
        assert f["data"].attrs["action_scale"].tolist() == [1.0] * 7
        np.testing.assert_array_equal(
            np.concatenate([f[f"data/demo_{i}/actions"][()] for i in range(3)]), action)
        assert "action" not in f["data/demo_0"].get("extra", {})
    assert get_dataset_info(pick_hdf5).returncode == 0


@pytest.mark.parametrize("stats", [True, False])
def test_only_dimensions_out_of_bounds_are_normalised(tmp_path, stats):
    root = tmp_path / "mixed"
    actions = np.array([[0.5, 10.0, 3.0], [-0.25, 30.0, 3.0], [0.0, 20.0, 3.0]], np.float32)
    with LeRobotWriter.create(root, fps=10, features={
            "action": {"dtype": "float32", "shape": (3,), "names": None}},
            repo_id="local/mixed") as writer:
        writer.add_episode({"action": actions}, "move")
    if not stats:  # without meta/stats.json the export reads the action column once
        (root / "meta/stats.json").unlink()
    with h5py.File(export_hdf5(root, tmp_path / "mixed.hdf5")) as f:
        assert f["data"].attrs["action_offset"].tolist() == [0.0, 20.0, 3.0]
        assert f["data"].attrs["action_scale"].tolist() == [1.0, 10.0, 1.0]
        np.testing.assert_array_equal(f["data/demo_0/actions"][()],
                                      [[0.5, -1, 0], [-0.25, 1, 0], [0, 0, 0]])


@pytest.mark.parametrize("claim", ["narrower", "inside"])
def test_stale_action_statistics_are_refused(digits, tmp_path, claim):
    import shutil

    root = shutil.copytree(digits, tmp_path / "stale")
    stats = json.loads((root / "meta/stats.json").read_text())
    if claim == "narrower":  # normalised with too small a scale
        stats["action"]["max"] = [v - 1 for v in stats["action"]["max"]]
    else:  # claims the pixels are in [-1, 1]: they would be written as they are
        stats["action"]["min"], stats["action"]["max"] = [-1, -1], [1, 1]
    (root / "meta/stats.json").write_text(json.dumps(stats))
    with pytest.raises(NdpError, match="stale statistics") as err:
        export_hdf5(root, tmp_path / "x.hdf5")
    assert "\n" not in str(err.value) and not (tmp_path / "x.hdf5").exists()
