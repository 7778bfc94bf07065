"""``rl compare --plan`` / ``rl ablate --plan``: parseable lines; bad grid options are one line."""

import re
import shlex

import pytest

from ndp_il.cli import build_parser, main

SMALL = ["--seeds", "0", "1", "--steps", "128", "--eval-every", "64", "--eval-episodes", "2",
         "--episodes", "3", "--n-steps", "64", "--batch-size", "32", "--no-progress"]


def ndp_il_commands(text):
    """Every ``ndp-il ...`` command of a plan's shell lines, as argument lists."""
    return [shlex.split(m)[1:] for m in re.findall(r"ndp-il [^;&|>()]+", text)]


@pytest.mark.parametrize("study", [["compare", "--tasks", "throw", "push"],
                                   ["ablate", "--tasks", "throw", "--vary", "k", "goal_only"]])
def test_the_plan_writes_lines_whose_commands_parse(tmp_path, study, capsys):
    plan, grid = tmp_path / "plan", tmp_path / "grid"
    assert main(["rl", *study, "--grid", str(grid), *SMALL, "--plan", str(plan)]) == 0
    names = sorted(p.name for p in plan.iterdir() if not p.name.startswith("."))
    assert names == ["run_line.sh", "slurm.sh", "stage1.txt", "stage2.txt"]
    stage1 = (plan / "stage1.txt").read_text().splitlines()
    expected = 2 * 2 * 3 if study[0] == "compare" else 2 * (1 + 4 + 1)
    assert len(stage1) == expected
    parser = build_parser()
    commands = ndp_il_commands((plan / "stage1.txt").read_text())
    assert len(commands) == 3 * len(stage1)  # train fresh, train resumed, eval
    for words in commands:
        args = parser.parse_args(words)
        assert args.command in ("rl", "eval")
    report = ndp_il_commands((plan / "stage2.txt").read_text())
    assert len(report) == 1 and report[0][:2] == ["rl", study[0]] and "--no-run" in report[0]
    parser.parse_args(report[0])
    assert f"--array=1-{len(stage1)}" in (plan / "slurm.sh").read_text()
    assert (grid / "grid.json").is_file()  # recorded: every machine's steps agree with it


@pytest.mark.parametrize("bad", [
    ["compare", "--tasks", "nope"],
    ["compare", "--algos", "sac"],
    ["compare", "--steps", "0"],
    ["compare", "--seed", "2000000"],  # the final evaluation on validation seeds
    ["compare", "--seed", "-1"],
    ["ablate", "--vary", "alpha_x"],
    ["compare", "--no-run", "--plan", "PLAN"],
])
def test_bad_grid_options_are_one_line_and_write_nothing(tmp_path, bad, capsys):
    words = [str(tmp_path / "plan") if w == "PLAN" else w for w in bad]
    assert main(["rl", *words, "--grid", str(tmp_path / "grid"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "error" in err
    assert list(tmp_path.iterdir()) == []


def test_a_plan_into_an_existing_folder_is_refused(tmp_path, capsys):
    (tmp_path / "plan").mkdir()
    assert main(["rl", "compare", "--grid", str(tmp_path / "grid"), *SMALL, "--plan",
                 str(tmp_path / "plan")]) == 2
    assert "exists" in capsys.readouterr().err
    assert not (tmp_path / "grid").exists()
