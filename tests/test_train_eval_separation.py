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
