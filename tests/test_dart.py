"""DART (``collect --action-noise S``): the expert's action plus Gaussian noise is executed, the
clean expert action is the label, the executed one is kept beside it; seeded, resumable, and
the data module feeds the executed actions as the previous ones."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ndp_il.collection.collect import collect
from ndp_il.collection.sources import NOISE_STREAM, ExpertSource
from ndp_il.core.errors import NdpError
from ndp_il.data.robot_dataset import load_robot_dataset

ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
SCALE = 0.05


def dart(out, episodes=2, **options):
    return collect("pick", out, episodes, ExpertSource("pick"), progress=False,
                   action_noise=options.pop("action_noise", SCALE), **options)


@pytest.mark.slow
def test_the_label_is_the_clean_expert_action_and_the_executed_one_adds_the_noise(tmp_path):
    from ndp_il.experts import load_expert

    dart(tmp_path / "d")
    demos = load_robot_dataset(tmp_path / "d")
    meta = json.loads((tmp_path / "d" / "meta" / "ndp_il.json").read_text())
    assert meta["action_noise"] == [SCALE] * 7
    expert = load_expert("pick")
    for states, labels, executed, seed in zip(demos.states, demos.actions, demos.executed,
                                              demos.seeds, strict=True):
        np.testing.assert_allclose(labels, expert.act(states), atol=1e-6)
        rng = np.random.default_rng([NOISE_STREAM, int(seed)])
        noise = rng.standard_normal(labels.shape) * SCALE
        np.testing.assert_allclose(executed, np.clip(labels + noise, -1, 1), atol=1e-5)
        assert np.abs(executed - labels).max() > 1e-3  # the noise is really executed
    # the data module's previous actions are the executed ones (what the robot did)
    from ndp_il.training.robot_data import StepChunks

    chunks = StepChunks(demos, 1)
    np.testing.assert_array_equal(chunks.previous_action[1].numpy(), demos.executed[0][0])


def test_the_policy_is_asked_once_per_step_and_its_answer_is_the_label(tmp_path):
    calls = []

    def policy(s):  # a function of the state: a label of the visited state
        calls.append(np.array(s))
        return np.tanh(np.asarray(s[:7], dtype=np.float32))

    collect("pick", tmp_path / "d", 2, policy, progress=False, action_noise=SCALE,
            max_steps=6, background_writer=False)
    demos = load_robot_dataset(tmp_path / "d")
    assert len(calls) == sum(len(a) for a in demos.actions) == 12
    labels = np.concatenate(demos.actions)
    np.testing.assert_array_equal(labels, np.tanh(np.stack(calls)[:, :7]))
    assert np.abs(np.concatenate(demos.executed) - labels).max() > 1e-3


@pytest.mark.slow
def test_same_seed_same_dataset_and_any_worker_count(tmp_path):
    dart(tmp_path / "a", seed=3)
    dart(tmp_path / "b", seed=3)
    dart(tmp_path / "c", seed=3, workers=2)
    a, b, c = (load_robot_dataset(tmp_path / n) for n in "abc")
    for other in (b, c):
        for x, y in zip(a.executed + a.actions, other.executed + other.actions, strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_a_resume_keeps_the_noise_and_refuses_another(tmp_path):
    dart(tmp_path / "d", episodes=1)
    with pytest.raises(NdpError, match="^action_noise .* contradicts the collection"):
        dart(tmp_path / "d", episodes=2, resume=True, action_noise=0.2)
    collect("pick", tmp_path / "d", 2, ExpertSource("pick"), progress=False, resume=True)
    resumed = load_robot_dataset(tmp_path / "d")
    dart(tmp_path / "whole", episodes=2)
    whole = load_robot_dataset(tmp_path / "whole")
    for x, y in zip(resumed.executed, whole.executed, strict=True):
        np.testing.assert_array_equal(x, y)
    plain = tmp_path / "plain"
    collect("pick", plain, 1, ExpertSource("pick"), progress=False)
    with pytest.raises(NdpError, match=r"contradicts the collection being resumed "
                                       r"\(action_noise off\)"):
        dart(plain, episodes=2, resume=True)


@pytest.mark.parametrize("value, message", [
    ("-0.1", "must be finite and >= 0"), ("0.1,0.2", "one scale or one per action entry (7)"),
    ("a", "must be numbers"), ("nan", "must be finite"),
    ("1e9", "--action-noise scale 1e+09 is above 1: actions live in [-1, 1]"),
    ("0.1,0.1,0.1,2,0.1,0.1,0.1", "--action-noise scale 2 is above 1")])
def test_bad_noise_is_one_line(value, message, tmp_path, capsys):
    from ndp_il.cli import main

    assert main(["collect", "--task", "pick", "--episodes", "1", "--out", str(tmp_path / "x"),
                 "--action-noise", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and not (tmp_path / "x").exists()


@pytest.mark.slow
def test_max_attempts_bounds_an_only_success_collection(tmp_path, capsys):
    from ndp_il.cli import main

    out = tmp_path / "loud"
    assert main(["collect", "--task", "throw", "--episodes", "2", "--only-success",
                 "--max-attempts", "3", "--action-noise", "0.5", "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines()
           if line.strip() and "%|" not in line and not line.startswith("collect ")]
    assert len(err) == 1 and "gave up after 3 attempts" in err[-1], err
    assert not out.exists()


@pytest.mark.slow
def test_a_camera_dart_dataset_trains_an_image_policy(tmp_path):
    from ndp_il.training.config import TrainConfig
    from ndp_il.training.loop import train

    dart(tmp_path / "d", video=True, camera="side")
    demos = load_robot_dataset(tmp_path / "d")
    assert demos.camera == "observation.images.side" and demos.executed is not None
    metrics = train("ndp", tmp_path / "d", tmp_path / "ck",
                    TrainConfig(epochs=4, batch_size=32), {"inputs": "image"}, progress=False)
    assert metrics[-1]["train_loss"] < metrics[0]["train_loss"]
    config = json.loads((tmp_path / "ck" / "config.json").read_text())
    assert config["camera"] == "observation.images.side"


@pytest.mark.slow
def test_previous_actions_may_be_the_labels_and_the_checkpoint_keeps_the_choice(tmp_path):
    from ndp_il.training.robot_data import StepChunks

    dart(tmp_path / "d")
    demos = load_robot_dataset(tmp_path / "d")
    executed = StepChunks(demos, 5, previous="executed")
    labels = StepChunks(demos, 5, previous="labels")
    first = demos.actions[0]
    np.testing.assert_array_equal(labels.previous_action[1:3].numpy(), first[:2])
    np.testing.assert_array_equal(labels.action_before[2].numpy(), first[0])
    np.testing.assert_array_equal(executed.previous_action[1].numpy(), demos.executed[0][0])
    assert not np.array_equal(labels.previous_action.numpy(), executed.previous_action.numpy())
    np.testing.assert_array_equal(labels.action.numpy(), executed.action.numpy())  # same labels

    def train(*extra):
        return subprocess.run([sys.executable, "-m", "ndp_il.cli", "train", "--model", "ndp",
                               "--dataset", str(tmp_path / "d"), "--out", str(tmp_path / "ck"),
                               "--batch-size", "32", *extra], env=ENV, capture_output=True,
                              text=True)

    ran = train("--epochs", "2", "--previous-actions", "labels")
    assert ran.returncode == 0, ran.stderr[-2000:]
    config = json.loads((tmp_path / "ck" / "config.json").read_text())
    assert config["train_config"]["previous_actions"] == "labels"
    refused = train("--epochs", "3", "--previous-actions", "executed", "--resume")
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines()[-1].endswith(
        "--previous-actions executed contradicts the run being resumed (labels)")


def test_previous_actions_of_a_digit_run_are_refused(tiny_digits, tmp_path):
    run = subprocess.run([sys.executable, "-m", "ndp_il.cli", "train", "--model", "ndp",
                          "--dataset", str(tiny_digits), "--out", str(tmp_path / "ck"),
                          "--previous-actions", "labels"], env=ENV, capture_output=True,
                         text=True)
    assert run.returncode == 2 and not (tmp_path / "ck").exists()
    assert "--previous-actions is for robot datasets" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def test_the_library_names_parameters_and_the_command_line_its_flags(tmp_path, capsys):
    from ndp_il.cli import main
    from ndp_il.core.errors import OptionError

    with pytest.raises(OptionError) as caught:
        dart(tmp_path / "x", action_noise=2.0)
    assert str(caught.value).startswith("action_noise scale 2 is above 1")
    assert main(["collect", "--task", "pick", "--episodes", "1", "--out", str(tmp_path / "y"),
                 "--action-noise", "2"]) == 2
    assert capsys.readouterr().err.strip().startswith(
        "ndp-il collect: error: --action-noise scale 2 is above 1")
