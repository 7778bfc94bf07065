"""Any LeRobot dataset trains in ndp-il: one written by lerobot's own writer, with no ndp-il
metadata, is read from its features; robot NDP then uses ``y = a`` (absolute actions)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import reach_episodes, write_lerobot_dataset

from ndp_il.core.errors import NdpError
from ndp_il.data.robot_dataset import dataset_kind, load_robot_dataset
from ndp_il.envs.policy_spec import resolve_policy_spec
from ndp_il.envs.registry import DMPState
from ndp_il.training.checkpoint import load_model
from ndp_il.training.loop import TrainConfig, train
from ndp_il.training.robot_data import previous_actions

ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")


def test_a_dataset_of_no_task_is_read_from_its_features(foreign_reach):
    assert dataset_kind(foreign_reach) == "robot"
    demos = load_robot_dataset(foreign_reach)
    assert demos.task is None and demos.demo_seeds is None and len(demos) == 8
    assert demos.layout == {"state_dim": 3, "environment_dim": 3, "act_dim": 3,
                            "max_steps": 30, "action_names": []}
    # s = [observation.state, observation.environment_state]
    episode = reach_episodes(8)[0]
    np.testing.assert_array_equal(demos.states[0][:, :3], episode["state"])
    np.testing.assert_array_equal(demos.states[0][:, 3:], episode["environment"])
    np.testing.assert_array_equal(demos.actions[0], episode["action"])


def test_y_equal_to_the_action_starts_at_the_previous_action_with_its_velocity():
    y = DMPState.absolute(3)
    previous, before = torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[0.5, 2.0, 4.0]])
    u, du = y.start(torch.zeros(1, 6), previous, before)
    torch.testing.assert_close(u, previous)
    torch.testing.assert_close(du, previous - before)
    path = torch.randn(1, 4, 3)
    torch.testing.assert_close(y.actions(u, path), path)  # the identity controller
    torch.testing.assert_close(y.path(u, path), path)
    # the data module's a_{t-1} / a_{t-2}: the rest action, then a_{t-2} = a_{t-1} at t = 1
    actions = np.arange(12, dtype=np.float32).reshape(4, 3)
    rest = np.full(3, -1.0, dtype=np.float32)
    np.testing.assert_array_equal(previous_actions(actions, rest)[:2], [rest, actions[0]])
    np.testing.assert_array_equal(previous_actions(actions, rest, lag=2),
                                  [rest, actions[0], actions[0], actions[1]])


@pytest.mark.slow
@pytest.mark.parametrize("model", ["mlp", "ndp", "cnn-dmp"])
def test_every_robot_model_trains_on_a_foreign_dataset_and_the_loss_falls(
        model, foreign_reach, tmp_path):
    out = tmp_path / model
    config = TrainConfig(epochs=12, batch_size=32, eval_every=12, seed=0, lr=1e-3)
    metrics = train(model, foreign_reach, out, config, progress=False)
    losses = [m["train_loss"] for m in metrics]
    assert losses[-1] < 0.5 * losses[0], losses
    saved = json.loads((out / "config.json").read_text())
    assert saved["task"] is None and saved["model_config"]["y"] == "action"
    assert saved["policy_spec"]["y_source"] == "action" and not saved["policy_spec"]["clip"]
    # the checkpoint rebuilds the same policy: same actions for the same inputs
    policy, _, _ = load_model(out)
    demos = load_robot_dataset(foreign_reach)
    state = torch.from_numpy(demos.states[0][:1])
    policy.reset()
    first = policy.select_action({"state": state})
    # a trained policy acts in the dataset's units: near the demonstrated absolute target
    assert float((first - torch.tensor(demos.actions[0][:1])).abs().max()) < 0.6


@pytest.mark.slow
@pytest.mark.parametrize("model, options", [("cnn", {}), ("ndp", {"inputs": "image"})])
def test_camera_variants_train_on_a_foreign_image_feature(model, options, tmp_path):
    data = write_lerobot_dataset(tmp_path / "reach_images",
                                 reach_episodes(4, n_frames=20, image_side=48), camera="front")
    metrics = train(model, data, tmp_path / model,
                    TrainConfig(epochs=6, batch_size=16, eval_every=6, seed=0, lr=1e-3),
                    options, progress=False)
    assert metrics[-1]["train_loss"] < metrics[0]["train_loss"]
    saved = json.loads((tmp_path / model / "config.json").read_text())
    assert saved["camera"] == "observation.images.front"


def test_the_y_choice_is_refused_where_its_assumption_cannot_hold(foreign_reach, pick_demos,
                                                                  tmp_path):
    config = TrainConfig(epochs=1, batch_size=32)
    with pytest.raises(NdpError, match="y=task needs a dataset of one of the tasks"):
        train("ndp", foreign_reach, tmp_path / "a", config, {"y": "task"}, progress=False)
    with pytest.raises(NdpError, match=r"y=action assumes absolute actions, but pick's a\[:6\]"):
        train("ndp", pick_demos, tmp_path / "b", config, {"y": "action"}, progress=False)
    layout = {"state_dim": 3, "environment_dim": 0, "act_dim": 2, "max_steps": 9,
              "action_names": ["delta_x", "delta_y"]}
    with pytest.raises(NdpError, match="names its actions as steps"):
        resolve_policy_spec("auto", None, layout)
    with pytest.raises(NdpError, match="unknown y 'joint'"):
        resolve_policy_spec("joint", None, layout)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # y=auto keeps the task's own y on a dataset of a task
    assert resolve_policy_spec("auto", "pick", None).y_source == "task"


@pytest.mark.slow
def test_a_policy_of_no_task_is_evaluated_only_in_a_named_task_whose_features_match(
        pick_demos, tmp_path):
    from ndp_il.evaluation.robots import evaluate_robot_checkpoint

    demos = load_robot_dataset(pick_demos)
    from ndp_il.envs.registry import task_spec

    spec = task_spec("pick")
    robot, environment = list(spec.robot_index), list(spec.environment_index)
    episodes = [{"state": s[:, robot], "environment": s[:, environment], "action": a}
                for s, a in zip(demos.states, demos.actions, strict=True)]
    data = write_lerobot_dataset(tmp_path / "pick_copy", episodes, fps=20,
                                 task="lift the block")
    assert load_robot_dataset(data).task is None
    train("mlp", data, tmp_path / "mlp", TrainConfig(epochs=1, batch_size=64), progress=False)
    with pytest.raises(NdpError, match="trained on a dataset of no task: name the task"):
        evaluate_robot_checkpoint(tmp_path / "mlp", episodes=2, workers=1, progress=False)
    with pytest.raises(NdpError, match="features do not match push"):
        evaluate_robot_checkpoint(tmp_path / "mlp", task="push", episodes=2, workers=1,
                                  progress=False)
    report = evaluate_robot_checkpoint(tmp_path / "mlp", task="pick", episodes=2, workers=1,
                                       progress=False)
    assert report["task"] == "pick" and len(report["per_episode"]) == 2


@pytest.mark.slow
def test_a_dataset_without_action_is_one_line_from_the_cli(tmp_path):
    data = write_lerobot_dataset(tmp_path / "no_action",
                                 [{"state": e["state"]} for e in reach_episodes(2, 5)])
    run = subprocess.run([sys.executable, "-m", "ndp_il.cli", "train", "--model", "ndp",
                          "--dataset", str(data), "--out", str(tmp_path / "ck")],
                         env=ENV, capture_output=True, text=True)
    assert run.returncode != 0
    assert "nor a robot dataset (observation.state, action)" in run.stderr
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1
