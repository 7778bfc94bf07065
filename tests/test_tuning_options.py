"""The options a fair tuning protocol needs: an LR schedule and a validation split carved
from the training split (the test split never seen)."""

import math

import pytest

from ndp_il.core.errors import NdpError
from ndp_il.training.digit_data import DigitDataModule
from ndp_il.training.loop import TrainConfig, epoch_lr, train


def test_cosine_schedule_falls_from_lr_to_near_zero_and_constant_stays():
    config = TrainConfig(epochs=4, lr=1e-3, lr_schedule="cosine")
    assert [epoch_lr(config, e) for e in range(4)] == pytest.approx(
        [1e-3 * (1 + math.cos(math.pi * e / 4)) / 2 for e in range(4)])
    assert epoch_lr(config, 0) == 1e-3 and epoch_lr(config, 3) < 0.2e-3
    assert epoch_lr(TrainConfig(epochs=4, lr=1e-3), 3) == 1e-3
    with pytest.raises(NdpError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")


@pytest.mark.slow
def test_a_cosine_run_resumes_exactly_and_differs_from_a_constant_one(tiny_digits, tmp_path):
    def config(epochs, schedule="cosine"):
        return TrainConfig(epochs=epochs, batch_size=10, eval_every=1, lr_schedule=schedule)

    full = train("cnn", tiny_digits, tmp_path / "full", config(3), progress=False)
    train("cnn", tiny_digits, tmp_path / "part", config(1), progress=False)
    # the schedule is a function of the epoch and the total: a resumed run must say the total
    resumed = train("cnn", tiny_digits, tmp_path / "part", config(3), resume=True,
                    progress=False)
    constant = train("cnn", tiny_digits, tmp_path / "constant", config(3, "constant"),
                     progress=False)
    assert [m["train_loss"] for m in full][:1] == [m["train_loss"] for m in constant][:1]
    assert [m["train_loss"] for m in full][2] != [m["train_loss"] for m in constant][2]
    assert [m["epoch"] for m in resumed] == [1, 2, 3]
    assert [m["train_loss"] for m in resumed] == pytest.approx(
        [m["train_loss"] for m in full], rel=1e-6)


@pytest.mark.slow
def test_validation_is_carved_from_the_training_split_and_test_is_left_alone(tiny_digits,
                                                                             tmp_path):
    data = DigitDataModule(tiny_digits, validation_fraction=0.2)
    assert len(data.train) == 24 and len(data.test) == 6  # of the 30 training digits
    plain = DigitDataModule(tiny_digits)
    assert len(plain.train) == 30 and len(plain.test) == 10
    # the validation digits are the last training digits, not test digits
    assert (data.test.image == plain.train.image[24:]).all()
    metrics = train("ndp", tiny_digits, tmp_path / "tune",
                    TrainConfig(epochs=1, batch_size=10, validation_fraction=0.2),
                    progress=False)
    assert "valid_px2" in metrics[-1] and "test_px2" not in metrics[-1]
    with pytest.raises(NdpError, match="leaves no validation"):
        DigitDataModule(tiny_digits, validation_fraction=0.01)


def test_train_limit_trains_on_the_first_digits_of_the_training_split(tiny_digits, tmp_path):
    data = DigitDataModule(tiny_digits, train_limit=12)
    plain = DigitDataModule(tiny_digits)
    assert len(data.train) == 12 and len(data.test) == 10  # the same test split
    assert (data.train.image == plain.train.image[:12]).all()
    with pytest.raises(NdpError, match="exceeds the 30 training digits"):
        DigitDataModule(tiny_digits, train_limit=31)


def efficiency_tool():
    """The main of ndp_il.studies.digit_data_efficiency (tools/digit_data_efficiency.py), to
    run in this process.

    A subprocess of the tool, or of each ndp-il train it starts, would import torch and the
    dataset libraries again (tens of seconds on a slow machine); ``--in-process`` runs the
    trainings in this process. One run below keeps a subprocess per training, the default.
    """
    from ndp_il.studies.digit_data_efficiency import main

    return main


@pytest.mark.slow
def test_the_digit_data_efficiency_tool_keeps_the_gradient_steps(tiny_digits, tmp_path):
    import json

    out = tmp_path / "eff"
    efficiency_tool()(["--dataset", str(tiny_digits), "--out", str(out), "--models", "cnn",
                       "--sizes", "10", "30", "--seeds", "0", "--epochs", "1", "--in-process"])
    small = json.loads((out / "n10" / "cnn-seed0" / "config.json").read_text())
    assert small["epoch"] == 3 and small["train_config"]["train_limit"] == 10  # 30 / 10 x 1
    full = json.loads((out / "n30" / "cnn-seed0" / "config.json").read_text())
    assert full["epoch"] == 1
    report = json.loads((out / "data_efficiency.json").read_text())
    assert set(report["test_px2"]["cnn"]) == {"10", "30"}
    assert (out / "data_efficiency.png").stat().st_size > 0


@pytest.mark.slow
def test_the_digit_data_efficiency_tool_trains_tuned_settings_and_reuses_full_runs(
        tiny_digits, tmp_path):
    import json

    tool = efficiency_tool()
    tuning = tmp_path / "tuning.json"
    tuning.write_text(json.dumps({"chosen": {"cnn": {
        "trial": 1, "lr": 2e-3, "lr_schedule": "cosine", "model_config": {}}}}))

    def run(out, *extra):
        tool(["--dataset", str(tiny_digits), "--out", str(out), "--models", "cnn", "--seeds",
              "0", "--epochs", "1", *extra])

    run(tmp_path / "a", "--sizes", "30", "--tuning", str(tuning), "--in-process")
    full = tmp_path / "a" / "n30" / "cnn-seed0"
    # the default: each training an ndp-il subprocess (here the one n10 run; n30 is copied)
    run(tmp_path / "b", "--sizes", "10", "30", "--tuning", str(tuning), "--reuse-full",
        str(full.parent))
    copied = tmp_path / "b" / "n30" / "cnn-seed0"
    assert (copied / "model.safetensors").read_bytes() == (full / "model.safetensors").read_bytes()
    small = json.loads((tmp_path / "b" / "n10" / "cnn-seed0" / "config.json").read_text())
    assert small["train_config"]["lr"] == 2e-3
    assert small["train_config"]["lr_schedule"] == "cosine"
    assert (tmp_path / "b" / "n10" / "cnn-seed0.log").stat().st_size > 0  # its output
    report = json.loads((tmp_path / "b" / "data_efficiency.json").read_text())
    assert report["settings"]["cnn"]["lr"] == 2e-3

    # A full run trained with another setting is refused, in one line (a SystemExit with a
    # message: what the script prints as its last stderr line, with no traceback), before
    # anything is copied.
    with pytest.raises(SystemExit) as wrong:
        run(tmp_path / "c", "--sizes", "30", "--reuse-full", str(full.parent), "--in-process")
    message = wrong.value.code
    assert isinstance(message, str) and len(message.splitlines()) == 1  # exit status 1
    assert "lr 0.002 (wanted 0.001)" in message
    assert not (tmp_path / "c" / "n30" / "cnn-seed0").exists()
    with pytest.raises(SystemExit) as bad:
        run(tmp_path / "d", "--sizes", "30", "--tuning", str(tmp_path / "missing.json"),
            "--in-process")
    assert isinstance(bad.value.code, str) and "not a tune_digits tuning.json" in bad.value.code
