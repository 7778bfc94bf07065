"""The BC / DART / DAgger study (tools/run_compounding.py) on a tiny budget: every method's
runs finish, DART's noise scale is the validation argmax, the curve is drawn, a rerun redoes
nothing and contradicting settings are one line."""

import json

import pytest

from ndp_il.studies.compounding import main

TINY = ["--tasks", "throw", "--models", "ndp", "--train-seeds", "0", "--demo-episodes", "2",
        "--episodes", "2", "--validation-episodes", "2", "--epochs", "1", "--noise-scales",
        "0.05", "0.5", "--dagger-demos", "1", "--dagger-rounds", "1",
        "--dagger-episodes-per-round", "1", "--curve-tasks", "throw", "--no-progress"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("compounding")
    args = ["--out", str(root / "study"), "--demos", str(root / "demos"), *TINY]
    assert main(args) == 0
    return root, args


@pytest.mark.slow
def test_every_method_finishes_and_dart_takes_the_validation_argmax(study):
    root, _ = study
    results = json.loads((root / "study" / "results.json").read_text())
    rows = {r["method"]: r for r in results["rows"]}
    assert set(rows) == {"bc", "dart", "dagger"}
    assert all(0.0 <= r["success_rate"] <= 1.0 for r in rows.values())
    scores = results["dart_validation"]["throw"]["ndp"]
    # at noise 0.5 the expert lands no throw in the 5 attempts per episode: unusable
    assert scores["0.5"] == "unusable"
    unusable = root / "study" / "dart" / "noise0.5" / "throw" / "unusable.json"
    assert "succeeds too rarely" in json.loads(unusable.read_text())["reason"]
    assert 0.0 <= scores["0.05"] <= 1.0 and results["dart_chosen"]["throw"]["ndp"] == 0.05
    dart_meta = json.loads((root / "study" / "dart" / "datasets" / "noise0.05" / "throw"
                            / "meta" / "ndp_il.json").read_text())
    assert dart_meta["action_noise"] == [0.05] * 7
    # DAgger: 1 demonstration + 1 round of 1 episode, every round scored for the curve
    assert [p["round"] for p in rows["dagger"]["rounds"]] == [0, 1]
    assert rows["dagger"]["rounds"][1]["labelled_steps"] == 2 * \
        rows["dagger"]["rounds"][0]["labelled_steps"]
    assert (root / "study" / "compounding_throw.png").stat().st_size > 5_000
    assert "DAgger NDP" in (root / "study" / "compounding.md").read_text()


@pytest.mark.slow
def test_a_rerun_redoes_nothing(study):
    root, args = study
    logs = {p: p.stat().st_size for p in (root / "study").rglob("*.log")}
    assert len(logs) >= 4
    assert main(args) == 0
    assert {p: p.stat().st_size for p in (root / "study").rglob("*.log")} == logs


@pytest.mark.slow
def test_other_settings_on_the_same_study_are_one_line(study, capsys):
    root, args = study
    assert main([*args, "--epochs", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--epochs 2 contradicts the study" in err[0]


@pytest.mark.parametrize("option, fragment", [
    (["--tasks", "nope"], "unknown task 'nope'"),
    (["--models", "nope"], "nope"),
    (["--noise-scales", "0"], "--noise-scales must be one or more numbers > 0"),
])
def test_bad_options_are_one_line(option, fragment, tmp_path, capsys):
    assert main(["--out", str(tmp_path / "s"), "--no-run", *option]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_a_labels_study_reuses_the_dart_datasets_and_trains_on_the_labels(study):
    root, args = study
    labels = root / "labels"
    assert main(["--out", str(labels), "--demos", str(root / "demos"), *TINY, "--methods",
                 "dart", "dagger", "--previous-actions", "labels", "--dart-datasets",
                 str(root / "study" / "dart" / "datasets")]) == 0
    assert not (labels / "dart" / "datasets").exists()  # read, not collected again
    # the scale the first study gave up on is given up here too, from its short dataset
    assert (labels / "dart" / "noise0.5" / "throw" / "unusable.json").is_file()
    dart_run = labels / "dart" / "noise0.05" / "throw" / "ndp-seed0" / "config.json"
    assert json.loads(dart_run.read_text())["train_config"]["previous_actions"] == "labels"
    dagger = json.loads((labels / "dagger" / "throw" / "ndp-seed0" / "dagger.json").read_text())
    assert dagger["settings"]["previous_actions"] == "labels"
    results = json.loads((labels / "results.json").read_text())
    assert {r["method"] for r in results["rows"] if r["success_rate"] is not None} == \
        {"dart", "dagger"}
    # a study recorded before the option existed had the executed actions
    settings = root / "study" / "settings.json"
    recorded = json.loads(settings.read_text())
    assert recorded.pop("previous_actions") == "executed"
    settings.write_text(json.dumps(recorded))
    assert main([*args, "--no-run"]) == 0
