"""The README's result tables are rendered from, and checked against, their results files."""

import json
from pathlib import Path

import pytest

from ndp_il.core.errors import NdpError
from ndp_il.studies.readme_results import blocks, render, render_rl, render_table1, updated

ROOT = Path(__file__).resolve().parent.parent


def _results(missing=()):
    cell = lambda mean, std: {"mean": mean, "std": std, "n": 2}  # noqa: E731
    return {"summary": {"throw": {"mlp": cell(0.261, 0.13), "ndp": cell(0.404, 0.07)},
                        "pick": {"mlp": cell(0.95, 0.04), "ndp": cell(0.951, 0.03)}},
            "experts": {"throw": 0.91, "pick": 1.0},
            "paper": {"throw": {"nn": [0.528, 0.262], "ndp": [0.642, 0.246]}},
            "runs": [{"seed": 0}, {"seed": 1}, {"seed": 0}],
            "provenance": {"commit": "0123456789abcdef", "command": "ndp-il report --grid g",
                           "machine": "Linux x86_64, 2 cores"},
            "commits": ["0123456789abcdef"], "missing": list(missing)}


def test_table1_bolds_the_best_mean_and_names_commit_command_and_machine():
    lines = render_table1(_results()).splitlines()
    assert lines[0] == "| task | expert | NN | NDP | paper NN | paper NDP |"
    assert lines[2] == ("| throw | 0.91 | 0.26 +- 0.13 | **0.40** +- 0.07 | 0.528 +- 0.262 | "
                        "0.642 +- 0.246 |")
    assert lines[3] == "| pick | 1.00 | **0.95** +- 0.04 | **0.95** +- 0.03 | - | - |"  # a tie
    assert lines[-2:] == ["Training seeds 0, 1; measured at commit 0123456 by `ndp-il report "
                          "--grid g` on Linux x86_64, 2", "cores."]  # wrapped at 100
    assert all(len(line) <= 100 for line in lines[-2:])


def test_runs_of_several_commits_say_which_model_ran_at_which():
    results = _results()
    results["runs"] = [{"seed": 0, "model": "mlp", "commit": "aaaaaaa111"},
                       {"seed": 0, "model": "ndp", "commit": "bbbbbbb222"},
                       {"seed": 1, "model": "ndp", "commit": "bbbbbbb222"}]
    results["commits"] = ["aaaaaaa111", "bbbbbbb222"]
    text = " ".join(render_table1(results).splitlines()[-2:])
    assert "measured at commits aaaaaaa (NN), bbbbbbb (NDP) by `ndp-il report" in text


def test_unfinished_runs_are_said():
    assert render_table1(_results(missing=["push/ndp-seed0"])).splitlines()[-1].endswith(
        "; 1 runs not finished.")


def test_a_block_is_rewritten_from_its_file_and_the_rest_is_kept(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps(_results()))
    readme = ("intro\n<!-- results: table1 r.json -->\n| stale |\n<!-- end results -->\n"
              "after\n")
    new = updated(readme, tmp_path)
    assert new.startswith("intro\n<!-- results: table1 r.json -->\n| task |")
    assert new.endswith("2\ncores.\n<!-- end results -->\nafter\n")
    assert updated(new, tmp_path) == new and "| stale |" not in new
    assert [(b["kind"], b["path"]) for b in blocks(new)] == [("table1", "r.json")]


def test_an_unknown_kind_or_a_bad_file_is_one_line(tmp_path):
    with pytest.raises(NdpError, match="unknown results block 'tabel1'"):
        render("tabel1", tmp_path / "r.json")
    (tmp_path / "r.json").write_text("{not json")
    with pytest.raises(NdpError, match="^results file .*r.json: Expecting"):
        render("table1", tmp_path / "r.json")


def test_table2_summarises_compare_s_reports_per_model(tmp_path):
    from ndp_il.studies.table2 import summarise_compare

    reports = [{"model": m, "checkpoint": f"{m}-seed{s}", "test": {"px2": px2},
                "train": {"px2": px2 / 2}}
               for m, values in (("ndp", (0.4, 0.36)), ("cnn", (0.25, 0.23))) for s, px2 in
               enumerate(values)]
    (tmp_path / "reports.json").write_text(json.dumps({"reports": reports}))
    results = summarise_compare(tmp_path / "reports.json")
    assert results["summary"]["ndp"]["mean"] == pytest.approx(0.38)
    assert results["summary"]["ndp"]["std"] == pytest.approx(0.02)
    assert results["summary"]["cnn"]["paper_test_px2"] == 10.59
    results["settings"] = {"seeds": [0, 1]}
    lines = render("table2", _write(tmp_path / "t2.json", results)).splitlines()
    assert lines[:4] == ["| model | ours | paper |", "|---|---:|---:|",
                         "| NDP | 0.38 +- 0.02 | 0.74 |", "| CNN | 0.24 +- 0.01 | 10.59 |"]
    assert " ".join(lines[5:]).startswith("Training seeds 0, 1; measured at commit ")
    # checkpoints that name the commit that trained them are named under the table
    (tmp_path / "ndp-seed1").mkdir()
    (tmp_path / "ndp-seed1" / "config.json").write_text(json.dumps(
        {"trained_by": [{"commit": "abcdef0123456"}, {"commit": "abcdef0123456"}]}))
    for report in reports:
        report["checkpoint"] = str(tmp_path / report["checkpoint"])
    (tmp_path / "reports.json").write_text(json.dumps({"reports": reports}))
    results = summarise_compare(tmp_path / "reports.json")
    assert results["summary"]["ndp"]["trained_at"] == [[], ["abcdef0123456"]]
    results["settings"] = {"seeds": [0, 1]}
    text = " ".join(render("table2", _write(tmp_path / "t2.json", results)).splitlines()[5:])
    assert text.startswith("Training seeds 0, 1; trained at commit abcdef0 (3 checkpoints from "
                           "before checkpoints recorded their commit); measured at commit ")


def _rl_results(finished=3, total=6):
    stats = lambda mean, std, n: {"mean": mean, "std": std, "n": n}  # noqa: E731
    cell = lambda final, auc, seeds: {"final": stats(*final, len(seeds)),  # noqa: E731
                                      "auc": stats(*auc, len(seeds)), "seeds": seeds}
    return {"summary": {"throw": {"ppo": cell((0.30, 0.05), (0.12, 0.01), [0, 1]),
                                  "ndp": cell((0.451, 0.1), (0.10, 0.02), [0, 1])},
                        "pick": {"ppo": cell((0.0, 0.0), (0.0, 0.0), [0])}},
            "settings": {"steps": 1000000, "episodes": 100},
            "finished": finished, "total": total, "commits": ["0123456789abcdef"],
            "provenance": {"command": "ndp-il rl compare --grid g", "machine": "Linux, 2 cores"}}


def test_the_rl_table_bolds_the_best_of_final_and_auc_and_says_how_far_the_grid_got():
    lines = render_rl(_rl_results()).splitlines()
    assert lines[0] == ("| task | seeds | PPO final | PPO-multi final | NDP final | PPO AUC | "
                        "PPO-multi AUC | NDP AUC |")
    assert lines[2] == ("| throw | 0, 1 | 0.30 +- 0.05 | - | **0.45** +- 0.10 | **0.12** +- 0.01 | "
                        "- | 0.10 +- 0.02 |")
    assert lines[3] == "| pick | 0 | **0.00** | - | - | **0.00** | - | - |"  # one seed: no spread
    text = " ".join(lines[5:])
    assert text.startswith("1,000,000 environment steps per run; final success on 100 evaluation")
    assert "at commit 0123456 by `ndp-il rl compare --grid g`" in text
    assert text.endswith("; partial: 3 of 6 runs of the grid finished.")
    assert not render_rl(_rl_results(6, 6)).rstrip().endswith("finished.")
    going = _rl_results()
    going["in_progress"] = [{"run": "pick/ndp-seed0", "checkpoint_steps": 250_000,
                             "steps": 1_000_000}]
    assert " ".join(render_rl(going).splitlines()[5:]).endswith(
        "; partial: 3 of 6 runs of the grid finished (in progress: pick/ndp-seed0 at 250k of 1M "
        "steps).")


def _write(path, data):
    path.write_text(json.dumps(data))
    return path


def test_every_readme_table_equals_its_committed_results_file():
    readme = (ROOT / "README.md").read_text()
    found = blocks(readme)
    assert [b["kind"] for b in found] == ["table1", "table2", "rl"]
    for block in found:
        assert (ROOT / block["path"]).is_file(), block["path"]
        assert block["body"] == render(block["kind"], ROOT / block["path"]), (
            f"README's {block['kind']} table differs from {block['path']}: run "
            f"python tools/update_readme_results.py")
