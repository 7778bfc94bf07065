"""One NDP inside and outside LeRobot: one configuration, one feature decision, one loss."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch
from conftest import reach_episodes, write_lerobot_dataset

from ndp_il.cli import main
from ndp_il.core.errors import NdpError, as_lerobot_flag, message
from ndp_il.core.seeding import seed_everything
from ndp_il.models import build_model
from ndp_il.models.ndp_policy import NDPPolicyConfig
from ndp_il.training.robot_data import RobotDataModule


def _plugin():
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    from ndp_il.lerobot.configuration_ndp import NDPConfig

    return NDPConfig


def _plugin_policy(root, seed=0, **options):
    """The plugin's policy and processors made as lerobot-train makes them."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    config = _plugin()(device="cpu", push_to_hub=False, **options)
    meta = LeRobotDatasetMetadata("local/data", root=root)
    seed_everything(seed)
    policy = make_policy(config, ds_meta=meta)
    pre, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    return policy, pre, meta


def _plugin_batch(root, policy, pre, meta):
    """Every frame of the dataset as one preprocessed batch, in index order."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("local/data", root=root,
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    loader = torch.utils.data.DataLoader(dataset, batch_size=len(dataset), shuffle=False)
    return pre(next(iter(loader)))


def _ndp_il_face(root, seed=0, **options):
    data = RobotDataModule(root, validation_fraction=0.0)
    seed_everything(seed)
    model = build_model("ndp", options, "robot", **data.model_context("ndp", options))
    train = data.training_data(model)
    return model, train.batch(torch.arange(len(train)))


def _losses(model, loss_of, steps=3):
    """The loss, then after each of ``steps`` Adam steps on the same batch."""
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(steps + 1):
        loss = loss_of()
        losses.append(float(loss.detach()))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return losses


def test_the_plugin_config_is_the_models_config():
    config_class = _plugin()
    model_fields = {f.name: f.default for f in dataclasses.fields(NDPPolicyConfig)}
    plugin_fields = {f.name: f.default for f in dataclasses.fields(config_class)}
    assert {name: plugin_fields[name] for name in model_fields} == model_fields
    assert plugin_fields["k"] is None  # the task's default_k, as ndp-il train
    with pytest.raises(NdpError, match=r"^NDPPolicyConfig\.n_basis must be"):
        config_class(device="cpu", n_basis=0)
    with pytest.raises(NdpError, match=r"^NDPPolicyConfig\.kernel must be one of"):
        config_class(device="cpu", kernel="box")


@pytest.mark.parametrize("options", [{}, {"k": 3, "n_basis": 4, "hidden": 16}])
def test_same_dataset_and_seed_give_the_same_losses_through_both(foreign_reach, options):
    model, batch = _ndp_il_face(foreign_reach, **options)
    policy, pre, meta = _plugin_policy(foreign_reach, **options)
    assert policy.model.k == model.k == options.get("k", 5) and policy.config.k == model.k
    ours = dict(model.state_dict())
    theirs = dict(policy.model.state_dict())
    for key in ours:  # the same initial weights from the same seed
        if key not in ("obs_mean", "obs_std"):  # y = a: LeRobot's processors normalise there
            torch.testing.assert_close(ours[key], theirs[key])
    plugin_batch = _plugin_batch(foreign_reach, policy, pre, meta)
    ndp_il = _losses(model, lambda: model.loss(batch)[0])
    plugin = _losses(policy.model, lambda: policy.forward(plugin_batch)[0])
    np.testing.assert_allclose(plugin, ndp_il, rtol=1e-4)
    assert ndp_il[-1] < ndp_il[0]


def test_a_task_dataset_gives_the_same_losses_and_the_tasks_k(pick_demos):
    model, batch = _ndp_il_face(pick_demos, hidden=32)
    policy, pre, meta = _plugin_policy(pick_demos, hidden=32)
    assert policy.spec == model.spec and policy.config.y == "task"
    assert policy.config.task == "pick" and policy.config.k == model.k == 5
    torch.testing.assert_close(policy.model.obs_mean, model.obs_mean, rtol=1e-5, atol=1e-6)
    plugin_batch = _plugin_batch(pick_demos, policy, pre, meta)
    ndp_il = _losses(model, lambda: model.loss(batch)[0])
    plugin = _losses(policy.model, lambda: policy.forward(plugin_batch)[0])
    np.testing.assert_allclose(plugin, ndp_il, rtol=1e-4)


def test_the_plugin_on_push_plans_as_ndp_il_does(tmp_path):
    from ndp_il.collection.collect import collect
    from ndp_il.envs.registry import task_spec
    from ndp_il.envs.runner import ScriptedSource

    root = tmp_path / "push"
    collect("push", root, 2, ScriptedSource("push"), seed=0, max_steps=8, progress=False)
    policy, _, _ = _plugin_policy(root, hidden=8)
    # push replans every step (its k is 1); ensembling blends plans of 5 steps (m = 7k)
    assert task_spec("push").default_k == 1 and policy.config.ensemble == 0.01
    assert policy.config.k == 5 and policy.config.m == 35
    model, _ = _ndp_il_face(root, hidden=8)
    assert model.k == policy.config.k and model.m == policy.config.m
    policy.save_pretrained(tmp_path / "saved")
    saved = json.loads((tmp_path / "saved" / "config.json").read_text())
    assert (saved["k"], saved["task"], saved["y"]) == (5, "push", "task")


# -- the same datasets accepted and refused, with the same reasons -------------------------
def _foreign(root, *, cameras=(), action_names=None, extra=None):
    episodes = reach_episodes(3, n_frames=12, image_side=16 if cameras else None)
    write_lerobot_dataset(root, episodes, camera=cameras[0] if cameras else None,
                          action_names=action_names)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    for camera in cameras[1:]:  # a second camera: the first one's frames under another key
        info["features"][f"observation.images.{camera}"] = \
            info["features"][f"observation.images.{cameras[0]}"]
    info["features"].update(extra or {})
    info_path.write_text(json.dumps(info, indent=4))
    return root


def _both_refuse(root, capsys, train_args=(), **plugin_options):
    """The one-line reasons of ``ndp-il train`` and of the plugin, for the same dataset."""
    capsys.readouterr()  # what writing the dataset printed
    assert main(["train", "--model", "ndp", "--dataset", str(root), "--out",
                 str(root.parent / "ck"), "--epochs", "1", *train_args]) == 2
    ours = capsys.readouterr().err.strip().splitlines()
    assert len(ours) == 1, ours
    with pytest.raises(NdpError) as refused:
        _plugin_policy(root, **plugin_options)
    # the plugin's words are lerobot's flags (its one-line hook words them so)
    return ours[0].removeprefix("ndp-il train: error: "), message(refused.value, as_lerobot_flag)


def test_two_cameras_are_refused_naming_each_faces_option(tmp_path, capsys):
    root = _foreign(tmp_path / "two", cameras=("top", "side"))
    ours, plugin = _both_refuse(root, capsys)
    reason = ("the dataset has 2 cameras (observation.images.top, observation.images.side) "
              "and ndp reads one: name it with ")
    assert ours == reason + "--camera" and plugin == reason + "--policy.input_features"


def test_actions_named_as_steps_are_refused_for_ndp_and_taken_by_the_mlp(tmp_path, capsys):
    root = _foreign(tmp_path / "delta", action_names=["delta_x", "delta_y", "delta_z"])
    ours, plugin = _both_refuse(root, capsys)
    assert ours == plugin and ours.startswith("y=action assumes absolute actions, but the "
                                              "dataset names its actions as steps (delta_x")
    assert main(["train", "--model", "mlp", "--dataset", str(root), "--out",
                 str(tmp_path / "mlp"), "--epochs", "1", "--seed", "0"]) == 0


def test_a_non_float_state_is_refused_the_same_way(tmp_path, capsys):
    root = _foreign(tmp_path / "ints")
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["action"]["dtype"] = "int64"
    info_path.write_text(json.dumps(info))
    ours, plugin = _both_refuse(root, capsys)
    assert ours.endswith("'action' must be a float32 or float64 vector, it is int64 of shape "
                         "(3,)")
    assert plugin == "'action' must be a float32 or float64 vector, it is int64 of shape (3,)"


def test_bool_and_int_observations_are_ignored_and_named_by_both(tmp_path, capsys, caplog):
    root = tmp_path / "flags"
    shutil.copytree(_foreign(tmp_path / "plain"), root)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["observation.grasped"] = {"dtype": "bool", "shape": [1], "names": None}
    info["features"]["observation.count"] = {"dtype": "int64", "shape": [1], "names": None}
    info_path.write_text(json.dumps(info))
    stats_path = root / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    stats["observation.grasped"] = {"mean": [0.5], "std": [0.5], "min": [0], "max": [1]}
    stats["observation.count"] = {"mean": [3.0], "std": [1.0], "min": [0], "max": [9]}
    stats_path.write_text(json.dumps(stats))
    ignored = ("ignores observation.grasped (bool, not a float vector), observation.count "
               "(int64, not a float vector)")
    assert main(["train", "--model", "ndp", "--dataset", str(root), "--out",
                 str(tmp_path / "ck"), "--epochs", "1", "--seed", "0"]) == 0
    note = next(line for line in capsys.readouterr().out.splitlines() if "ndp reads" in line)
    assert note.endswith(ignored) and "observation.state (3,)" not in note
    recorded = json.loads((tmp_path / "ck" / "config.json").read_text())["features"]
    assert recorded["used"] == ["observation.state", "observation.environment_state", "action"]
    with caplog.at_level("INFO", logger="ndp_il.lerobot.modeling_ndp"):
        policy, pre, _ = _plugin_policy(root, hidden=8)
    assert any(record.getMessage().endswith(ignored) for record in caplog.records)
    assert set(policy.config.input_features) == {"observation.state",
                                                 "observation.environment_state"}
    batch = {"observation.state": torch.zeros(1, 3),
             "observation.environment_state": torch.zeros(1, 3),
             "observation.grasped": torch.ones(1, 1, dtype=torch.bool),
             "observation.count": torch.ones(1, 1, dtype=torch.int64)}
    assert policy.select_action(pre(batch)).shape == (1, 3)  # the normaliser skips them


def test_the_mlp_says_it_ignores_the_camera_and_camera_picks_one(tmp_path, capsys):
    root = _foreign(tmp_path / "two", cameras=("top", "side"))
    assert main(["train", "--model", "mlp", "--dataset", str(root), "--out",
                 str(tmp_path / "mlp"), "--epochs", "1", "--seed", "0"]) == 0
    out = capsys.readouterr().out
    assert ("ignores observation.images.top (mlp reads the state (inputs=image reads a "
            "camera))") in out
    assert main(["train", "--model", "ndp", "--dataset", str(root), "--camera", "top",
                 "--out", str(tmp_path / "ndp"), "--epochs", "1", "--seed", "0"]) == 0
    note = next(line for line in capsys.readouterr().out.splitlines() if "ndp reads" in line)
    assert note.startswith("note: ndp reads observation.state, observation.environment_state, "
                           "observation.images.top, action; ignores")
    assert note.endswith("observation.images.side (ndp reads one camera, "
                         "observation.images.top)")
    assert json.loads((tmp_path / "ndp" / "config.json").read_text())["camera"] == \
        "observation.images.top"
    assert main(["train", "--model", "ndp", "--dataset", str(root), "--camera", "front",
                 "--out", str(tmp_path / "bad"), "--epochs", "1"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "ndp-il train: error: --camera front: the dataset has no such camera (it has "
        "observation.images.top, observation.images.side)")
