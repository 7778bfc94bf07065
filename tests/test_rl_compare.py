"""``ndp-il rl compare``: a tiny grid writes its table, curves, results; a rerun redoes nothing."""

import json

import pytest

from ndp_il.cli import main

GRID = ["--tasks", "throw", "--algos", "ndp", "ppo", "--seeds", "0", "--steps", "128",
        "--eval-every", "64", "--eval-episodes", "2", "--episodes", "3", "--n-steps", "64",
        "--batch-size", "32", "--n-epochs", "1", "--no-progress"]


@pytest.mark.slow
def test_a_tiny_grid_writes_its_report_and_a_rerun_redoes_nothing(tmp_path, capsys):
    grid = tmp_path / "grid"
    assert main(["rl", "compare", "--grid", str(grid), *GRID]) == 0
    for name in ("rl_table.md", "rl_curves.png", "results.json", "grid.json"):
        assert (grid / name).is_file(), name
    results = json.loads((grid / "results.json").read_text())
    assert (results["finished"], results["total"], results["missing"]) == (2, 2, [])
    runs = {r["algo"]: r for r in results["runs"]}
    assert set(runs) == {"ndp", "ppo"}
    assert runs["ndp"]["curve_steps"] == [0, 64, 128] and runs["ndp"]["episodes"] == 3
    assert runs["ndp"]["eval_seed"] == 1_000_000 and 0.0 <= runs["ndp"]["auc"] <= 1.0
    assert results["summary"]["throw"]["ppo"]["final"]["n"] == 1
    assert "commit" in results["provenance"] or results["provenance"]
    trained = json.loads((grid / "throw" / "ndp-seed0" / "settings.json").read_text())
    assert runs["ndp"]["train_commits"] == [trained["provenance"]["commit"]]
    assert set(results["commits"]) == {trained["provenance"]["commit"], runs["ndp"]["commit"]}
    table = (grid / "rl_table.md").read_text()
    assert "| throw |" in table and "Area under the validation curve" in table
    logs = {p: p.read_text() for p in grid.glob("throw/*.log")}
    reports = {p: p.stat().st_mtime_ns for p in grid.glob("throw/*.eval.json")}
    capsys.readouterr()
    assert main(["rl", "compare", "--grid", str(grid), *GRID]) == 0  # nothing to redo
    assert {p: p.read_text() for p in grid.glob("throw/*.log")} == logs
    assert {p: p.stat().st_mtime_ns for p in grid.glob("throw/*.eval.json")} == reports
    (grid / "throw" / "ppo-seed0.eval.json").unlink()  # as if that run had not finished
    capsys.readouterr()
    assert main(["rl", "compare", "--grid", str(grid), *GRID, "--no-run"]) == 0
    out = capsys.readouterr().out
    assert "1 of 2 runs finished" in out
    partial = json.loads((grid / "results.json").read_text())
    assert partial["missing"] == ["throw/ppo-seed0"]
    # how far the unfinished run got: its checkpoint's steps (trained, not yet evaluated)
    assert partial["in_progress"] == [{"run": "throw/ppo-seed0", "checkpoint_steps": 128,
                                       "steps": 128}]
    assert ("in progress (its last checkpoint): throw/ppo-seed0 at 128 of 128 steps."
            in (grid / "rl_table.md").read_text())


def test_a_rerun_with_other_settings_is_refused_in_one_line(tmp_path, capsys):
    grid = tmp_path / "grid"
    grid.mkdir()
    (grid / "grid.json").write_text(json.dumps({
        "study": "compare", "steps": 128, "eval_every": 64, "eval_episodes": 2, "episodes": 3,
        "eval_seed": 1_000_000, "n_steps": 64, "batch_size": 32, "n_epochs": 1,
        "max_steps": None}))
    before = sorted(p.name for p in grid.iterdir())
    other = [("256" if w == "128" else w) for w in GRID]
    assert main(["rl", "compare", "--grid", str(grid), *other]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--steps 256 contradicts the grid" in err
    assert sorted(p.name for p in grid.iterdir()) == before
    assert main(["rl", "ablate", "--grid", str(grid), *GRID[5:]]) == 2
    assert "not an rl ablate one" in capsys.readouterr().err


def test_area_under_the_curve_is_the_mean_success_over_training():
    from ndp_il.studies.rl_compare import area_under_curve

    assert area_under_curve([0, 10, 20], [0.0, 1.0, 1.0]) == pytest.approx(0.75)
    assert area_under_curve([0], [1.0]) is None


def test_curve_ticks_read_in_thousands_and_millions_of_steps():
    from ndp_il.studies.rl_compare import steps_label

    assert [steps_label(x) for x in (0, 500, 50_000, 81_920, 250_000, 1e6, 1_001_472, 1.5e6)] == [
        "0", "500", "50k", "81.9k", "250k", "1M", "1M", "1.5M"]
