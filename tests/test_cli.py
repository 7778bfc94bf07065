import subprocess
import sys

import pytest
from PIL import Image

from ndp_il.cli import main
from ndp_il.core.atomic import MANIFEST


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ndp_il.cli", *args], capture_output=True,
                          text=True)


def test_help_lists_subcommands():
    out = run_cli("--help")
    assert out.returncode == 0
    assert "dmp-demo" in out.stdout


@pytest.mark.slow
def test_dmp_demo_writes_a_png_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "demo.png"
    assert main(["dmp-demo", "--out", str(out), "--num", "3", "--seed", "1"]) == 0
    image = Image.open(out)
    assert image.format == "PNG" and image.size[0] > image.size[1] > 100
    before = out.read_bytes()
    result = run_cli("dmp-demo", "--out", str(out))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "already exists" in result.stderr
    assert "Traceback" not in result.stderr
    assert out.read_bytes() == before


@pytest.mark.slow
def test_dmp_demo_is_reproducible(tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    main(["dmp-demo", "--out", str(a), "--seed", "7"])
    main(["dmp-demo", "--out", str(b), "--seed", "7"])
    assert Image.open(a).tobytes() == Image.open(b).tobytes()


def test_bad_values_give_one_line_errors(tmp_path):
    result = run_cli("dmp-demo", "--out", str(tmp_path / "x.png"), "--num", "0")
    assert result.returncode == 2 and "argument --num: must be >= 1" in result.stderr
    assert result.stderr.count("\n") == 1
    assert "Traceback" not in result.stderr
    result = run_cli("dmp-demo", "--kernel", "cubic")
    assert result.returncode == 2 and "invalid choice" in result.stderr
    assert not (tmp_path / "x.png").exists()


def assert_one_line_error(result, fragment):
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0], result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_digit_commands_reject_bad_input_in_one_line(tmp_path, tiny_digits, tiny_checkpoints):
    assert_one_line_error(run_cli("train", "--model", "bogus", "--dataset", str(tiny_digits),
                                  "--out", str(tmp_path / "c")), "unknown model 'bogus'")
    assert_one_line_error(run_cli("train", "--model", "ndp", "--dataset", str(tmp_path / "no"),
                                  "--out", str(tmp_path / "c")), "does not exist")
    assert_one_line_error(run_cli("train", "--model", "ndp", "--dataset", str(tiny_digits),
                                  "--out", str(tmp_path / "c"), "--model-config", "{bad"),
                          "--model-config is not valid JSON")
    assert_one_line_error(run_cli("eval", "--checkpoint", str(tmp_path / "none")),
                          "does not exist")
    assert_one_line_error(run_cli("synth-digits", "--num", "5", "--out", str(tiny_digits)),
                          "already exists")
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
def test_eval_and_compare_from_the_command_line(tmp_path, tiny_digits, tiny_checkpoints):
    report = tmp_path / "report.json"
    result = run_cli("eval", "--checkpoint", str(tiny_checkpoints["ndp"]), "--dataset",
                     str(tiny_digits), "--trace-limit", "3", "--out", str(report))
    assert result.returncode == 0, result.stderr
    assert "ndp test:" in result.stdout and "MuJoCo tracing of 3 test predictions" in result.stdout
    assert report.is_file()
    out = tmp_path / "compare"
    result = run_cli("compare", "--checkpoints", *map(str, tiny_checkpoints.values()),
                     "--dataset", str(tiny_digits), "--trace-limit", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "| ndp | 1 |" in result.stdout
    assert {p.name for p in out.iterdir()} == {"table.md", "reports.json", "traced_digits.png",
                                               MANIFEST}


def test_parser_names_match_the_registries_and_stay_torch_free():
    from ndp_il.cli import KERNEL_NAMES, MODEL_NAMES
    from ndp_il.dmp import KERNELS
    from ndp_il.models import MODEL_REGISTRY

    assert set(MODEL_NAMES) == set(MODEL_REGISTRY)
    from ndp_il.cli import build_parser
    from ndp_il.cli.report import ROBOT_MODELS
    from ndp_il.envs.registry import TASKS, task_names
    from ndp_il.models.registry import models_for

    report = build_parser()._subparsers._group_actions[0].choices["report"]
    tasks = next(a for a in report._actions if a.dest == "tasks")
    assert tuple(tasks.choices) == task_names() and tuple(tasks.default) == TASKS
    assert set(ROBOT_MODELS) == set(models_for("robot"))
    from ndp_il.core.inputs import KINDS as LIGHT_KINDS
    from ndp_il.models.registry import KINDS

    assert LIGHT_KINDS == KINDS
    assert tuple(KERNEL_NAMES) == tuple(KERNELS)
    check = ("import sys; from ndp_il.cli import build_parser; build_parser(); "
             "print(sorted(m for m in ('torch', 'lerobot') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_every_option_with_a_default_states_it_in_its_help():
    import argparse

    from ndp_il.cli import build_parser
    from ndp_il.cli.args import iter_parsers

    missing = []
    for path, parser in iter_parsers(build_parser()):
        for action in parser._actions:
            if not action.option_strings or action.required or action.nargs == 0:
                continue
            if action.default is None or action.default is argparse.SUPPRESS:
                continue
            if "default" not in (action.help or ""):
                missing.append(f"{' '.join(path)} {action.option_strings[0]}")
    assert missing == []


@pytest.mark.slow
def test_a_failed_demo_overwrite_keeps_the_old_demo(tmp_path, monkeypatch):
    import ndp_il.studies.demo as demo

    out = tmp_path / "demo"
    with demo.atomic_output(out, kind="folder") as tmp:  # an earlier demo (with its manifest)
        tmp.mkdir()
        (tmp / "table.md").write_text("old table\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def crash(*args, **kwargs):
        raise RuntimeError("training crashed")

    monkeypatch.setattr(demo, "train", crash)  # after the new digits are written
    with pytest.raises(RuntimeError, match="training crashed"):
        demo.run_digit_pipeline(out, num=20, epochs=1, overwrite=True, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no temporary left
