import json

import numpy as np
import pytest
import torch

from ndp_il.core.errors import NdpError
from ndp_il.data.digit_dataset import load_digit_dataset
from ndp_il.evaluation.digits import (
    comparison_table,
    evaluate_checkpoint,
    figure_traced_digits,
    per_class_table,
)
from ndp_il.training.checkpoint import load_model
from ndp_il.training.digit_data import per_sample_px2


def test_metric_is_mean_squared_error_over_points_and_coordinates():
    target = torch.zeros(2, 301, 2)
    predicted = target.clone()
    predicted[0, :, 0] = 2.0  # 4 px^2 on one coordinate of every point -> 2 px^2
    predicted[1, 0, 1] = 301 ** 0.5 * 2  # one point off: 4 * 301 / (301 * 2) = 2 px^2
    assert per_sample_px2(predicted, target).tolist() == pytest.approx([2.0, 2.0])


def test_evaluate_reports_overall_per_class_and_mujoco_tracing(tiny_checkpoints, tiny_digits):
    report = evaluate_checkpoint(tiny_checkpoints["ndp"], tiny_digits, trace_limit=4)
    assert report["model"] == "ndp" and report["epoch"] == 2
    for split, count in (("train", 30), ("test", 10)):
        assert report[split]["samples"] == count
        assert set(report[split]["per_class_px2"]) == {str(c) for c in range(10)}
        per_class = np.mean(list(report[split]["per_class_px2"].values()))
        assert per_class == pytest.approx(report[split]["px2"], rel=1e-9)  # balanced classes
    # smoothness: the demonstrations are min-jerk strokes; every split reports both jerks
    assert 0 < report["test"]["demo_jerk_rms_px_s3"] < float("inf")
    assert report["test"]["jerk_rms_px_s3"] > 0
    mujoco = report["test_mujoco"]
    assert mujoco["traced"] == 4 and 0 < mujoco["lag_ms"] < 100
    assert mujoco["traced_vs_demo_px2"] > 0
    # the tracer follows the prediction closely, so traced error ~ prediction error
    assert mujoco["traced_vs_prediction_px2"] < 0.5 * report["test"]["px2"] + 1.0


@pytest.mark.slow
def test_comparison_table_and_figure(tiny_checkpoints, tiny_digits, tmp_path):
    reports = [evaluate_checkpoint(path, tiny_digits, trace_limit=2)
               for path in tiny_checkpoints.values()]
    table = comparison_table(reports)
    assert table.splitlines()[2].startswith("| ndp | 1 |")
    assert "RMS jerk" in table.splitlines()[0]
    jerk = reports[0]["test"]
    assert f"{jerk['jerk_rms_px_s3']:.0f} ({jerk['demo_jerk_rms_px_s3']:.0f})" in table
    assert "10.42 / 10.59" in table  # the paper's CNN row for reference
    assert "| cnn-dmp |" in per_class_table(reports)
    png = figure_traced_digits(tiny_checkpoints, tiny_digits, tmp_path / "fig.png", count=3)
    from PIL import Image

    assert Image.open(png).size[0] > Image.open(png).size[1] > 200


@pytest.mark.slow
def test_the_figure_title_sits_above_the_column_titles(tiny_checkpoints, tiny_digits, tmp_path,
                                                       monkeypatch):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figures, save = [], Figure.savefig
    monkeypatch.setattr(Figure, "savefig",
                        lambda fig, *args, **kwargs: (figures.append(fig),
                                                      save(fig, *args, **kwargs))[1])
    figure_traced_digits(tiny_checkpoints, tiny_digits, tmp_path / "fig.png", count=10)
    (fig,) = figures  # ten rows, as the demo draws: the height at which the title hit them
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    title = fig._suptitle.get_window_extent(renderer)
    headings = [ax.title.get_window_extent(renderer) for ax in fig.axes if ax.get_title()]
    assert len(headings) == 1 + len(tiny_checkpoints)
    assert not any(title.overlaps(heading) for heading in headings)
    assert all(title.y0 >= heading.y1 for heading in headings)


@pytest.mark.slow
def test_robot_limits_are_reported_with_how_often_they_saturate(tiny_checkpoints, tiny_digits):
    plain = evaluate_checkpoint(tiny_checkpoints["cnn"], tiny_digits, trace_limit=3)
    limited = evaluate_checkpoint(tiny_checkpoints["cnn"], tiny_digits, trace_limit=3,
                                  robot_limits=True)
    assert not plain["test_mujoco"]["robot_limits"] and limited["test_mujoco"]["robot_limits"]
    assert limited["test_mujoco"]["torque_limits_nm"] == [1.5, 0.75]
    for key in ("saturated_step_fraction", "saturated_trace_fraction"):
        assert 0.0 <= limited["test_mujoco"][key] <= 1.0
    assert limited["test_mujoco"]["saturated_step_fraction"] >= \
        plain["test_mujoco"]["saturated_step_fraction"]
    row = comparison_table([limited]).splitlines()[2].split("|")
    assert row[7].strip() == f"{100 * limited['test_mujoco']['saturated_step_fraction']:.2f}"


def test_evaluating_something_that_is_not_a_checkpoint_fails_clearly(tmp_path, tiny_digits):
    with pytest.raises(NdpError, match="does not exist"):
        evaluate_checkpoint(tmp_path / "missing", tiny_digits)
    (tmp_path / "empty").mkdir()
    with pytest.raises(NdpError, match="not an ndp-il checkpoint"):
        evaluate_checkpoint(tmp_path / "empty", tiny_digits)


def test_checkpoint_of_another_model_is_refused(tiny_checkpoints, tmp_path):
    import shutil

    fake = tmp_path / "fake"
    shutil.copytree(tiny_checkpoints["cnn"], fake)
    config = json.loads((fake / "config.json").read_text())
    config["model"], config["model_config"] = "ndp", {}
    (fake / "config.json").write_text(json.dumps(config))
    with pytest.raises(NdpError, match="weights do not fit model 'ndp'"):
        load_model(fake)


def test_split_loading_is_consistent(tiny_digits):
    splits = load_digit_dataset(tiny_digits)
    assert splits["test"].episode_index.tolist() == list(range(30, 40))


@pytest.mark.slow
def test_a_checkpoint_evaluates_from_any_folder_and_names_a_missing_dataset(
        tiny_digits, tmp_path, monkeypatch, capsys):
    import json
    import shutil

    from ndp_il.cli import main

    work = tmp_path / "work"
    work.mkdir()
    shutil.copytree(tiny_digits, work / "ds")
    monkeypatch.chdir(work)
    assert main(["train", "--model", "cnn", "--dataset", "ds", "--out", "ck", "--epochs",
                 "1"]) == 0  # a relative --dataset, as a user types it
    config = json.loads((work / "ck" / "config.json").read_text())
    assert config["dataset"] == str((work / "ds").resolve())
    assert config["dataset_relative"] == "../ds" and len(config["dataset_fingerprint"]) == 16
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(work / "ck"), "--no-trace"]) == 0
    assert "cnn test:" in capsys.readouterr().out
    moved = tmp_path / "moved"  # the checkpoint and its dataset moved together
    shutil.move(str(work), str(moved))
    assert main(["eval", "--checkpoint", str(moved / "ck"), "--no-trace"]) == 0
    shutil.rmtree(moved / "ds")
    capsys.readouterr()
    assert main(["eval", "--checkpoint", str(moved / "ck"), "--no-trace"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and f"was trained on the dataset {work / 'ds'}" in err[0]
    assert "which is gone; pass --dataset" in err[0]
    assert main(["eval", "--checkpoint", str(moved / "ck"), "--no-trace", "--dataset",
                 str(tiny_digits)]) == 0


def test_the_comparison_figure_shows_every_class_once(tiny_digits):
    from ndp_il.data.digit_dataset import load_digit_dataset
    from ndp_il.evaluation.digits import figure_rows

    labels = np.repeat(np.arange(10), 3)[::-1].copy()  # classes 9..0, three each
    rows = figure_rows(labels, 10)
    assert sorted(labels[rows].tolist()) == list(range(10))
    assert labels[rows].tolist() == list(range(10))  # in class order
    test = load_digit_dataset(tiny_digits)["test"]
    assert sorted(set(test.label[figure_rows(test.label, 10)].tolist())) == \
        sorted(set(test.label.tolist()))
