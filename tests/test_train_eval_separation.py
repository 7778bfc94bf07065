"""Training and evaluation data stay separate, or the user is told.

A resumed run keeps the episodes it began with when its dataset has grown since, so that its
validation episodes never move into training; a checkpoint that records no demonstration seeds
is evaluated with a warning that its evaluation seeds could not be checked.
"""

import json
import shutil

import pytest

from ndp_il.cli import main

pytestmark = pytest.mark.slow  # every test here trains, rolls out or runs a subprocess


def test_a_resumed_run_keeps_its_split_when_the_dataset_grew(tmp_path, capsys):
    data, ck = tmp_path / "pick", tmp_path / "ck"
    assert main(["collect", "--task", "pick", "--episodes", "4", "--max-steps", "10",
                 "--out", str(data)]) == 0
    assert main(["train", "--model", "mlp", "--dataset", str(data), "--out", str(ck),
                 "--epochs", "1"]) == 0
    began = json.loads((ck / "config.json").read_text())
    assert (began["train_episodes"], began["val_episodes"]) == (3, 1)
    assert main(["collect", "--task", "pick", "--episodes", "7", "--max-steps", "10",
                 "--out", str(data), "--resume"]) == 0  # the dataset grows to 7 episodes
    capsys.readouterr()
    assert main(["train", "--model", "mlp", "--out", str(ck), "--epochs", "2",
                 "--resume"]) == 0
    err = capsys.readouterr().err
    assert "has grown from 4 to 7 episodes since the run began" in err
    resumed = json.loads((ck / "config.json").read_text())
    assert resumed["epoch"] == 2
    assert (resumed["train_episodes"], resumed["val_episodes"]) == (3, 1)


def test_a_checkpoint_without_demonstration_seeds_is_evaluated_with_a_warning(
        tmp_path, capsys, pick_demos):
    data, ck = tmp_path / "pick", tmp_path / "ck"
    shutil.copytree(pick_demos, data)
    assert main(["train", "--model", "mlp", "--dataset", str(data), "--out", str(ck),
                 "--epochs", "1"]) == 0
    unknown = tmp_path / "unknown"
    shutil.copytree(ck, unknown)
    config = json.loads((unknown / "config.json").read_text())
    config["demo_seeds"] = None  # as from a dataset without episode_seed
    (unknown / "config.json").write_text(json.dumps(config))
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(ck), "--episodes", "1", "--workers", "1"]) == 0
    assert "warning" not in capsys.readouterr().err
    out = tmp_path / "report.json"
    assert main(["eval", "--checkpoint", str(unknown), "--episodes", "1", "--workers", "1",
                 "--out", str(out)]) == 0
    assert "records no demonstration seeds" in capsys.readouterr().err
    assert json.loads(out.read_text())["seed_overlap_checked"] is False


@pytest.mark.parametrize("output_dir", ["outputs/run", "run"])
def test_a_lerobot_checkpoint_trained_with_a_relative_root_finds_its_dataset(
        tmp_path, monkeypatch, output_dir):
    """lerobot-train records ``dataset.root`` and ``output_dir`` as given (relative to where
    it ran); evaluated from another folder, the dataset is found from the checkpoint's path."""
    from ndp_il.lerobot.evaluate import training_dataset, training_seeds

    ran_in = tmp_path / "lab"
    (ran_in / "data/pick/meta").mkdir(parents=True)
    (ran_in / "data/pick/meta/ndp_il.json").write_text(json.dumps(
        {"seed": 100, "next_attempt": 40}))
    folder = ran_in / output_dir / "checkpoints" / "last" / "pretrained_model"
    folder.mkdir(parents=True)
    (folder / "train_config.json").write_text(json.dumps(
        {"dataset": {"root": "data/pick"}, "output_dir": output_dir}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert training_dataset(folder) == ran_in / "data/pick"
    assert training_seeds(folder) == [100, 140]
    (folder / "train_config.json").write_text(json.dumps(  # no output_dir to go by
        {"dataset": {"root": "data/pick"}}))
    assert training_dataset(folder) == elsewhere / "data/pick"
    assert training_seeds(folder) is None
