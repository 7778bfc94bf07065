"""ndp_il.studies.digit_tuning (tools/tune_digits.py): trials on validation only, the choice,
final runs, resumable."""

import json

import pytest

from ndp_il.studies.digit_tuning import draw_settings, main


def test_every_model_gets_the_same_budget_with_its_defaults_first():
    for model in ("ndp", "cnn", "cnn-dmp"):
        settings = draw_settings(model, 5, seed=0)
        assert len(settings) == 5 and settings[0] == {"lr": 1e-3, "lr_schedule": "constant",
                                                      "model_config": {}}
        assert all(1e-4 <= s["lr"] <= 3e-3 for s in settings)
        assert draw_settings(model, 5, seed=0) == settings  # seeded
        assert draw_settings(model, 5, seed=1) != settings
    assert set(draw_settings("ndp", 3, 0)[1]["model_config"]) == {"w_scale", "n_basis"}
    assert set(draw_settings("cnn-dmp", 3, 0)[1]["model_config"]) == {"fit_ridge"}


@pytest.mark.slow
def test_tuning_chooses_on_validation_and_reports_on_test(tiny_digits, tmp_path):
    # In this process (the study's main, and each ndp-il train / compare through
    # --in-process): a subprocess would import torch and the dataset libraries again per run.
    # The subprocess path of the runs is exercised by test_tuning_options.py.
    out = tmp_path / "tune"
    command = ["--dataset", str(tiny_digits), "--out", str(out), "--models", "cnn",
               "--trials", "2", "--seeds", "0", "--epochs", "1", "--eval-every", "1",
               "--validation-fraction", "0.2", "--trace-limit", "2", "--in-process"]
    main(command)
    report = json.loads((out / "tuning.json").read_text())
    scores = [t["valid_px2"] for t in report["trials"]["cnn"]]
    assert len(scores) == 2 and None not in scores and scores[0] != scores[1]
    assert report["chosen"]["cnn"]["trial"] == scores.index(min(scores))
    for i in range(2):  # tuning never saw the test split
        metrics = (out / "trials" / "cnn" / f"trial{i}" / "metrics.jsonl").read_text()
        assert "valid_px2" in metrics and "test_px2" not in metrics
    final = json.loads((out / "final" / "cnn-seed0" / "config.json").read_text())
    assert final["train_config"]["validation_fraction"] == 0.0
    assert final["train_config"]["lr"] == report["chosen"]["cnn"]["lr"]
    text = (out / "tuning.md").read_text()
    assert "Tuned Table 2" in text and "robot with limits" in text
    limited = json.loads((out / "compare_robot_limits" / "reports.json").read_text())
    assert all(r["test_mujoco"]["robot_limits"] for r in limited["reports"])
    before = (out / "final" / "cnn-seed0" / "model.safetensors").stat().st_mtime_ns
    main(command)  # resumes: every run is finished, none is trained again
    assert (out / "final" / "cnn-seed0" / "model.safetensors").stat().st_mtime_ns == before
