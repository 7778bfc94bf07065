"""DAgger with the shipped experts (``ndp-il dagger``, ndp_il/studies/dagger.py): the dataset
grows by the rolled-out episodes, every label is the expert's action in the visited state,
a killed run resumes at the right round, and each round's loss falls."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ndp_il.core.errors import NdpError
from ndp_il.data.reader import read_columns, read_layout, vector_frames
from ndp_il.data.robot_dataset import load_robot_dataset
from ndp_il.studies.dagger import DaggerSettings, run_dagger

ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
TINY = {"task": "pick", "rounds": 2, "episodes_per_round": 2, "demos": 2, "epochs": 4,
        "batch_size": 32, "validation_episodes": 1}


def frame_column(root, name, dtype):
    layout = read_layout(root)
    return vector_frames(read_columns(layout, [name])[name], dtype).reshape(-1)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["mlp", "ndp"])
def test_the_aggregated_dataset_holds_expert_labels_of_the_visited_states(model, tmp_path):
    from ndp_il.experts import load_expert

    out = tmp_path / "run"
    record = run_dagger(out, DaggerSettings(model=model, **TINY), progress=False)
    assert [r["round"] for r in record["rounds"]] == [0, 1, 2]
    assert [r["episodes"] for r in record["rounds"]] == [2, 4, 6]  # grows by the rollouts
    demos = load_robot_dataset(out / "dataset")
    assert len(demos) == 6 and demos.executed is not None
    rounds = frame_column(out / "dataset", "dagger_round", "int64")
    expert_acted = frame_column(out / "dataset", "expert_acted", "bool")
    assert sorted(set(rounds.tolist())) == [0, 1, 2]
    expert = load_expert("pick")
    states, labels = np.concatenate(demos.states), np.concatenate(demos.actions)
    executed = np.concatenate(demos.executed)
    # every visited state is labelled with the expert's action there
    np.testing.assert_allclose(labels, expert.act(states), atol=1e-6)
    # the expert executed round 0 alone; later, the policy's own steps differ from the label
    assert expert_acted[rounds == 0].all()
    learner = (rounds > 0) & ~expert_acted
    assert learner.any() and (np.abs(executed[learner] - labels[learner]).max(1) > 1e-6).any()
    np.testing.assert_array_equal(executed[expert_acted], labels[expert_acted])
    # the rollout seeds continue after the demonstrations'; the round checkpoints are ordinary
    assert sorted(demos.seeds.tolist()) == list(range(6))
    for r in record["rounds"]:
        assert r["train_loss"] < r["first_train_loss"]  # each round's loss falls
        assert (out / r["checkpoint"] / "model.safetensors").is_file()
    assert record["final_checkpoint"] == "round_002" and (out / "dagger_success.png").is_file()
    ran = subprocess.run([sys.executable, "-m", "ndp_il.cli", "eval", "--checkpoint",
                          str(out / "round_002"), "--episodes", "1", "--workers", "1"],
                         env=ENV, capture_output=True, text=True)
    assert ran.returncode == 0, ran.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.parametrize("model, camera, model_config", [
    ("cnn-dmp", None, {}),  # one DMP per episode: the samples are whole episodes
    ("ndp", "side", {"inputs": "image"}),  # a camera variant: frames + the robot's entries
    ("cnn", "side", {}),  # the per-step image policy
])
def test_every_robot_policy_runs_dagger(model, camera, model_config, tmp_path):
    from ndp_il.experts import load_expert

    out = tmp_path / "run"
    record = run_dagger(out, DaggerSettings(model=model, camera=camera,
                                            model_config=model_config, **TINY),
                        progress=False)
    assert [r["episodes"] for r in record["rounds"]] == [2, 4, 6]
    demos = load_robot_dataset(out / "dataset")
    np.testing.assert_allclose(np.concatenate(demos.actions),
                               load_expert("pick").act(np.concatenate(demos.states)),
                               atol=1e-5)  # acting on the stored float32 states
    features = read_layout(out / "dataset").features
    if camera is None:
        assert not any(k.startswith("observation.images.") for k in features)
    else:  # the frames the image policy acted on are recorded, one per step
        assert demos.camera == f"observation.images.{camera}"
        from ndp_il.data.robot_dataset import load_camera_frames

        frames = load_camera_frames(out / "dataset", 64)
        assert [len(f) for f in frames] == [len(s) for s in demos.states]
    for r in record["rounds"]:
        assert r["train_loss"] < r["first_train_loss"]


@pytest.mark.slow
def test_a_killed_run_resumes_at_the_round_it_stopped_in(tmp_path, monkeypatch):
    import ndp_il.training.loop as loop

    out = tmp_path / "run"
    real_train = loop.train

    def killed_in_round_2(model, dataset, folder, *args, **kwargs):
        if folder.name == "round_002":
            raise KeyboardInterrupt  # as Ctrl-C or a kill between two steps
        return real_train(model, dataset, folder, *args, **kwargs)

    monkeypatch.setattr(loop, "train", killed_in_round_2)
    settings = DaggerSettings(model="mlp", **TINY)
    with pytest.raises(KeyboardInterrupt):
        run_dagger(out, settings, progress=False)
    saved = json.loads((out / "dagger.json").read_text())
    assert [r["round"] for r in saved["rounds"]] == [0, 1]
    assert read_layout(out / "dataset").num_episodes == 6  # round 2's rollouts were appended
    first = (out / "round_000" / "model.safetensors").stat().st_mtime_ns
    monkeypatch.setattr(loop, "train", real_train)
    with pytest.raises(NdpError, match="already exists"):
        run_dagger(out, settings, progress=False)  # not without --resume
    with pytest.raises(NdpError, match="--beta 0.9 contradicts the run being resumed"):
        run_dagger(out, DaggerSettings(model="mlp", **{**TINY, "beta": 0.9}), resume=True,
                   progress=False)
    record = run_dagger(out, settings, resume=True, progress=False)
    assert [r["round"] for r in record["rounds"]] == [0, 1, 2]
    assert (out / "round_000" / "model.safetensors").stat().st_mtime_ns == first  # not redone
    assert read_layout(out / "dataset").num_episodes == 6
    more = run_dagger(out, DaggerSettings(model="mlp", **{**TINY, "rounds": 3}), resume=True,
                      progress=False)  # more rounds on resume
    assert [r["episodes"] for r in more["rounds"]] == [2, 4, 6, 8]


def test_bad_dagger_settings_are_one_line():
    with pytest.raises(NdpError, match=r"--beta must be in \[0, 1\]"):
        DaggerSettings(model="mlp", task="pick", beta=1.5)
    with pytest.raises(NdpError, match="--episodes-per-round must be an integer >= 1"):
        DaggerSettings(model="mlp", task="pick", episodes_per_round=0)
    run = subprocess.run([sys.executable, "-m", "ndp_il.cli", "dagger", "--model", "lstm",
                          "--task", "pick", "--out", "/tmp/never-written-dagger"],
                         env=ENV, capture_output=True, text=True)
    assert run.returncode == 2 and "unknown model 'lstm'" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_run_stopped_in_round_0_resumes_and_a_run_dagger_wrote_is_overwritten(
        tmp_path, monkeypatch, capsys):
    import ndp_il.training.loop as loop
    from ndp_il.cli import main

    out = tmp_path / "run"
    real_train = loop.train
    tiny = {**TINY, "rounds": 1, "validation_episodes": 0}
    settings = DaggerSettings(model="mlp", **tiny)

    def killed_in_round_0(model, dataset, folder, *args, **kwargs):
        raise KeyboardInterrupt  # as a kill during round 0's training

    monkeypatch.setattr(loop, "train", killed_in_round_0)
    with pytest.raises(KeyboardInterrupt):
        run_dagger(out, settings, progress=False)
    saved = json.loads((out / "dagger.json").read_text())  # recorded before round 0 trained
    assert saved["rounds"] == [] and saved["settings"]["rounds"] == 1
    monkeypatch.setattr(loop, "train", real_train)
    record = run_dagger(out, settings, resume=True, progress=False)
    assert [r["round"] for r in record["rounds"]] == [0, 1]
    with pytest.raises(NdpError, match=r"--rounds 0 is fewer than the 1 rounds .* already "
                                       r"holds \(round 1 is its result\); pass --rounds 1"):
        run_dagger(out, DaggerSettings(model="mlp", **{**tiny, "rounds": 0}), resume=True,
                   progress=False)
    # the finished run is dagger's own: --overwrite replaces it (through the CLI's guard too)
    argv = ["dagger", "--model", "mlp", "--task", "pick", "--rounds", "0", "--demos", "2",
            "--episodes-per-round", "2", "--epochs", "2", "--batch-size", "32",
            "--validation-episodes", "0", "--out", str(out), "--overwrite"]
    assert main(argv) == 0, capsys.readouterr().err
    again = json.loads((out / "dagger.json").read_text())
    assert [r["round"] for r in again["rounds"]] == [0] and not (out / "round_001").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary left
    (out / "notes.txt").write_text("the user's own\n")  # but never a file of the user's
    capsys.readouterr()
    assert main(argv) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and "holds files ndp-il did not write (notes.txt)" in lines[0]


@pytest.mark.slow
def test_a_run_killed_in_round_0_is_overwritten(tmp_path, monkeypatch):
    import ndp_il.training.loop as loop

    out = tmp_path / "run"
    settings = DaggerSettings(model="mlp", **{**TINY, "rounds": 0, "validation_episodes": 0})
    real_train = loop.train

    def killed_in_round_0(model, dataset, folder, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(loop, "train", killed_in_round_0)
    with pytest.raises(KeyboardInterrupt):
        run_dagger(out, settings, progress=False)
    monkeypatch.setattr(loop, "train", real_train)
    record = run_dagger(out, settings, overwrite=True, progress=False)
    assert [r["round"] for r in record["rounds"]] == [0]
