"""The NDP design study: its variants per task, the commands it builds, a tiny resumable run."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ndp_il.cli import build_parser
from ndp_il.core.errors import NdpError, OptionError
from ndp_il.models.ndp_policy import NDPPolicy, NDPPolicyConfig
from ndp_il.studies.ndp_design import (
    DIVERGES,
    ONE_AT_A_TIME,
    STUDY_BASELINE,
    TASKS,
    VARIANT_NAMES,
    VARIANTS,
    DesignSettings,
    check_settings,
    combined,
    describe,
    design_cell,
    design_markdown,
    diverges,
    matched_hidden,
    parameter_count,
    plan,
)

ROOT = Path(__file__).resolve().parent.parent


def _configs(task):
    return {r.name.rsplit("-seed", 1)[0]: r for r in plan(DesignSettings(tasks=(task,)))}


def test_each_variant_changes_one_thing_and_a_default_duplicate_is_not_run():
    push, throw = _configs("push"), _configs("throw")  # default k: 1 and 5
    assert push["default"].model_config == STUDY_BASELINE and push["nn"].model_config == {}
    base = STUDY_BASELINE  # every NDP variant spells out the NDP it changes one thing of
    assert throw["m-3k"].model_config == {**base, "m": 15}
    assert throw["m-15k"].model_config == {**base, "m": 75}
    assert throw["alpha-z-50"].model_config == {**base, "alpha_z": 50.0}  # m = 35 > 50 / 4
    assert push["k-5"].model_config == {**base, "k": 5} and "k-5" not in throw  # throw's own
    assert push["ensemble"].model_config == {**base, "k": 5, "ensemble": 0.01}
    assert throw["start-labels"].train_args == ("--previous-actions", "labels")
    for run in push.values():  # every option is one the policy's config accepts
        if run.model == "ndp":
            NDPPolicyConfig.from_dict(run.model_config)
    # m Euler steps diverge unless m > alpha_z / 4: m = 1, 3 and alpha_z = 50 at m = 7 on push
    assert set(ONE_AT_A_TIME) - set(push) == {"m-1k", "m-3k", "alpha-z-50"}
    assert set(ONE_AT_A_TIME) - set(throw) == {"m-1k", "k-5"}  # m = 5


@pytest.mark.parametrize("task", TASKS)
def test_the_study_skips_exactly_the_variants_the_ndp_refuses(task):
    for variant in VARIANTS:
        config = variant.config(task)
        if variant.model != "ndp" or config is None:
            continue
        ndp = NDPPolicyConfig.from_dict({**STUDY_BASELINE, **config})
        try:
            NDPPolicy(ndp, task=task)
            refused = False
        except OptionError as error:
            refused = "diverge" in str(error)
        assert refused == diverges(variant, task), (variant.name, task)


def test_a_diverging_variant_reads_div_in_the_report_not_the_default_s_figure():
    settings = DesignSettings(tasks=("push",), variants=("default", "nn", "m-1k"))
    cell = {"rates": [0.9], "mean": 0.9, "std": 0.0, "n": 1}
    results = {"settings": {"tasks": ["push"]}, "missing": [],
               "variants": {"default": {"config": {"push": {}}},
                            "nn": {"config": {"push": {}}},
                            "m-1k": {"config": {"push": {"m": 1}}, "diverges": ["push"]}},
               "summary": {"100": {"push": {"default": cell, "nn": cell}}}}
    assert design_cell(results, results["summary"]["100"], "m-1k", "push") == DIVERGES
    row = next(line for line in design_markdown(results).splitlines()
               if line.startswith("| m-1k"))
    assert row == "| m-1k | div. | 0.00 | 0 |"
    assert [r.name for r in plan(settings)] == ["default-seed0", "nn-seed0"]


def test_a_combination_merges_its_parts_options_and_is_run_only_when_asked_for():
    both = combined("loss-positions", "ensemble")
    assert both.name == "loss-positions+ensemble" and both.name in VARIANT_NAMES
    assert both.config("push") == {"target": "positions", "k": 5, "ensemble": 0.01}
    assert combined("k-5").config("throw") is None  # k = 5 is throw's own
    assert combined("start-labels", "m-3k").config("throw") == {"m": 15}
    assert combined("start-labels", "k-5").train_args == ("--previous-actions", "labels")
    assert both.name not in _configs("push")


def test_confirmed_variants_get_more_seeds_with_the_default_and_the_nn_beside_them():
    settings = DesignSettings(tasks=("push",), variants=("default", "n-basis-3"),
                              confirm=("loss-positions+ensemble",), confirm_seeds=(1, 2))
    names = {r.name for r in plan(settings)}
    assert names == {"default-seed0", "n-basis-3-seed0", "nn-seed0",
                     "loss-positions+ensemble-seed0",
                     *(f"{v}-seed{s}" for v in ("default", "nn", "loss-positions+ensemble")
                       for s in (1, 2))}
    with pytest.raises(NdpError, match="unknown variant 'bogus'"):
        check_settings(DesignSettings(confirm=("bogus",)))


def test_the_capacity_variant_has_the_nn_s_parameter_count():
    config = matched_hidden("pick")
    nn, ndp = parameter_count("pick", "mlp", {}), parameter_count("pick", "ndp", config)
    assert abs(ndp - nn) / nn < 0.02 and config["hidden"] < 256
    assert parameter_count("pick", "ndp", {}) > 1.05 * nn  # the default is larger


def test_every_planned_command_parses_with_ndp_il_s_parser():
    parser = build_parser()
    rows = describe(DesignSettings())
    assert {row["demos"] for row in rows} == {100, 10}
    for row in rows:
        with contextlib.redirect_stderr(io.StringIO()):
            args = parser.parse_args(row["command"])
        assert args.epochs == (71 if row["demos"] == 100 else 710)  # the same gradient steps
        if row["name"].startswith("start-labels"):
            assert args.previous_actions == "labels"


@pytest.mark.parametrize(("options", "fragment"), [
    ({"variants": ("default", "bigger")}, "unknown variant 'bigger'; choose from default, nn"),
    ({"eval_seed": 1_000}, "validation seeds 1000..1049 must lie between"),
    ({"eval_seed": 999_990}, "must lie between the demonstrations' and Table 1's"),
    ({"seeds": ()}, "give at least one seed"),
])
def test_bad_settings_are_one_line(options, fragment):
    with pytest.raises(NdpError, match=fragment):
        check_settings(DesignSettings(**options))


@pytest.mark.slow
def test_a_tiny_study_writes_its_report_and_a_rerun_redoes_nothing(tmp_path):
    argv = [sys.executable, str(ROOT / "tools/run_ndp_design.py"), "--out", str(tmp_path / "d"),
            "--demos", str(tmp_path / "demos"), "--tasks", "pick", "--variants", "default",
            "nn", "ensemble", "--demo-counts", "3", "--episodes", "2", "--epochs", "1"]
    first = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    results = json.loads((tmp_path / "d/results.json").read_text())
    assert sorted(r["variant"] for r in results["runs"]) == ["default", "ensemble", "nn"]
    assert {r["eval_seed"] for r in results["runs"]} == {500_000}  # validation, never eval
    assert results["missing"] == [] and results["provenance"]["command"].startswith("python")
    assert (tmp_path / "d/design.png").stat().st_size > 0
    assert "| ensemble |" in (tmp_path / "d/design.md").read_text()
    run = tmp_path / "d/demos3/pick/ensemble-seed0"
    stamp = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    again = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == stamp  # not retrained
    bad = subprocess.run([*argv[:2], "--variants", "bigger"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
    assert "unknown variant 'bigger'" in bad.stderr


def test_a_committed_results_file_restores_its_finished_runs(tmp_path):
    from ndp_il.studies.ndp_design import restore
    from ndp_il.studies.table1 import collect_rows

    s = DesignSettings(out=tmp_path / "d", tasks=("pick",), variants=("default", "nn"))
    row = {"task": "pick", "name": "nn-seed0", "demos": 10, "success_rate": 0.7,
           "success_ci95": [0.5, 0.8], "mean_return": 3.0, "episodes": 50,
           "eval_seed": 500_000, "commit": "abc"}
    committed = tmp_path / "committed.json"
    committed.write_text(json.dumps({"settings": {"episodes": 50, "eval_seed": 500_000,
                                                  "epochs": 71}, "runs": [row]}))
    assert restore(s, committed) == 1 and restore(s, committed) == 0  # kept, not rewritten
    rows, missing = collect_rows(s.grid(10), plan(s))
    assert [(r["name"], r["success_rate"], r["commit"]) for r in rows] == [("nn-seed0", 0.7,
                                                                            "abc")]
    assert [r.name for r in missing] == ["default-seed0"]  # still to run
    with pytest.raises(NdpError, match="measured with episodes 50, not 30"):
        restore(DesignSettings(out=tmp_path / "e", episodes=30), committed)
    committed.write_text("[]")
    with pytest.raises(NdpError, match="not a design results file"):
        restore(s, committed)
