"""``ndp-il rl train``: two PPO updates on Throw and Push with a finite loss; bad options."""

import json
import math

import pytest

from ndp_il.cli import main

TINY = ["--steps", "128", "--n-steps", "64", "--batch-size", "32", "--n-epochs", "2",
        "--eval-every", "0", "--no-progress"]


@pytest.mark.parametrize(("task", "algo"), [("throw", "ndp"), ("push", "ndp"),
                                            ("throw", "ppo-multi"), ("throw", "ppo")])
def test_rl_train_runs_two_updates_with_a_finite_loss(tmp_path, task, algo, capsys):
    out = tmp_path / "run"
    assert main(["rl", "train", "--task", task, "--algo", algo, "--seed", "2",
                 "--out", str(out), *TINY]) == 0
    rows = (out / "metrics.csv").read_text().splitlines()
    header, values = rows[0].split(","), [dict(zip(rows[0].split(","), r.split(","),
                                                   strict=True)) for r in rows[1:]]
    assert "loss" in header and len(values) == 2
    assert all(math.isfinite(float(v["loss"])) for v in values)
    settings = json.loads((out / "settings.json").read_text())["settings"]
    assert (settings["k"], settings["critic_heads"]) == ((1, 1) if algo == "ppo" else (5, 5))
    assert settings["m"] == 35 and settings["learning_rate"] == 3e-4
    assert settings["fresh_reward"] is False
    assert (out / "checkpoint" / "model.zip").is_file()
    assert "2 updates" in capsys.readouterr().out


@pytest.mark.parametrize("bad", [
    ["--task", "nope", "--algo", "ndp"],
    ["--task", "throw", "--algo", "sac"],
    ["--task", "throw", "--algo", "ndp", "--steps", "0"],
    ["--task", "throw", "--algo", "ppo", "--k", "3"],
    ["--task", "throw", "--algo", "ndp", "--critic-heads", "3"],
    ["--task", "throw", "--algo", "ndp", "--resume"],
    ["--task", "throw", "--algo", "ndp", "--resume", "--overwrite"],
    ["--task", "throw", "--algo", "ndp", "--device", "tpu"],
])
def test_bad_options_are_one_line_and_write_nothing(tmp_path, bad, capsys):
    out = tmp_path / "run"
    assert main(["rl", "train", *bad, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "error" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_resume_with_other_options_is_one_line_and_leaves_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["rl", "train", "--task", "throw", "--algo", "ndp", "--out", str(out),
                 "--steps", "64", "--n-steps", "64", "--batch-size", "32", "--n-epochs", "1",
                 "--no-progress"]) == 0
    before = sorted(p.name for p in out.iterdir()), (out / "metrics.csv").read_text()
    capsys.readouterr()
    assert main(["rl", "train", "--task", "throw", "--algo", "ndp", "--out", str(out),
                 "--steps", "64", "--n-steps", "64", "--batch-size", "32", "--n-epochs", "1",
                 "--k", "3", "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--k 5 (given 3)" in err
    assert (sorted(p.name for p in out.iterdir()), (out / "metrics.csv").read_text()) == before


def test_the_parser_names_match_the_library_and_stay_torch_free():
    import subprocess
    import sys

    from ndp_il.cli.rl import ALGO_NAMES, DEVICE_NAMES, DMP_MODE_NAMES, KERNEL_NAMES
    from ndp_il.dmp.basis import KERNELS
    from ndp_il.dmp.layer import MODES
    from ndp_il.rl.settings import ALGOS, DEVICES, DMP_MODES

    assert (ALGO_NAMES, DEVICE_NAMES) == (ALGOS, DEVICES)
    assert DMP_MODE_NAMES == DMP_MODES == MODES and KERNEL_NAMES == KERNELS
    check = ("import sys; from ndp_il.cli import build_parser; build_parser(); "
             "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
