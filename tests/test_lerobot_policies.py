"""The driver of NDP beside LeRobot's policies (tools/lerobot_policies.py): its dry run lists the
collect / lerobot-train / lerobot-eval commands of the grid, bad options are one line, and a
tiny real run (3 Throw demonstrations, 2 training steps, 2 evaluation episodes) writes
results.json, the table and the PNG, and a rerun skips every finished step."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ndp_il.studies.lerobot_policies import main

REPO = Path(__file__).resolve().parents[1]


def test_the_dry_run_lists_every_command_of_the_grid(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--dry-run", "--out", str(out), "--demos", str(tmp_path / "d"),
                 "--camera-demos", str(tmp_path / "v"), "--steps", "act=7,pick:diffusion=9",
                 "--batch-size", "4"]) == 0
    lines = capsys.readouterr().out.splitlines()
    collect = [line for line in lines if line.startswith("ndp-il collect")]
    assert collect == [
        f"ndp-il collect --task throw --episodes 100 --seed 0 --only-success --out "
        f"{tmp_path / 'd' / 'throw'}",
        f"ndp-il collect --task pick --episodes 100 --seed 0 --only-success --out "
        f"{tmp_path / 'v' / 'pick'} --video"]
    trains = [line for line in lines if line.startswith("lerobot-train")]
    evals = [line for line in lines if line.startswith("lerobot-eval")]
    assert len(trains) == len(evals) == 6
    for task in ("throw", "pick"):
        for policy in ("ndp", "act", "diffusion"):
            train = next(t for t in trains if f"--output_dir={out / task / policy / 'train'}" in t)
            assert f"--policy.type={policy}" in train and "--seed=0" in train
            assert "--batch_size=4" in train and "--num_workers=0" in train
            assert "--dataset.video_backend=pyav" in train
            if policy == "act" or (task, policy) == ("pick", "diffusion"):
                assert f"--steps={7 if policy == 'act' else 9} " in train
            if policy == "act":
                assert "--policy.pretrained_backbone_weights=null" in train
            evaluation = next(e for e in evals if f"{out / task / policy / 'eval'}" in e)
            assert "--env.type=ndp_il" in evaluation and f"--env.task={task}" in evaluation
            assert "--eval.n_episodes=100" in evaluation and "--seed=1000000" in evaluation
            assert ("--env.camera=side" in evaluation) == (task == "pick")
    assert "input_features" not in " ".join(t for t in trains if "local/throw" in t)
    pick_act = next(t for t in trains if "local/pick" in t and "type=act" in t)
    assert "--policy.input_features=" in pick_act  # the frame and the robot, not the cube
    assert not any("input_features" in t for t in trains if "type=ndp" in t)


@pytest.mark.parametrize("option", [["--tasks", "push"], ["--policies", "act,bc"],
                                    ["--steps", "pick:act=0"], ["--batch-size", "x=3"],
                                    ["--episodes", "0"]])
def test_a_bad_option_is_one_line_and_exit_2(option, tmp_path, capsys):
    assert main([*option, "--out", str(tmp_path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error:" in err[0]


@pytest.mark.slow
def test_a_tiny_run_writes_the_results_and_a_rerun_skips_finished_steps(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")

    def driver(steps: int = 2) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(REPO / "tools" / "lerobot_policies.py"), "--out", str(out),
             "--tasks", "throw", "--policies", "ndp", "--episodes", "2", "--steps", str(steps),
             "--batch-size", "8", "--demo-episodes", "3", "--demos", str(tmp_path / "demos")],
            cwd=REPO, env=env, capture_output=True, text=True)

    first = driver()
    assert first.returncode == 0, first.stderr[-3000:]
    assert "collect throw: done" in first.stdout and "train throw/ndp: done" in first.stdout
    results = json.loads((out / "results.json").read_text())
    (row,) = results["runs"]
    for key in ("success_rate", "success_ci95", "steps", "batch_size", "parameters",
                "train_wall_s", "eval_wall_s", "config_name", "policy_options", "episodes"):
        assert row[key] is not None, key
    assert row["steps"] == 2 and row["batch_size"] == 8 and row["episodes"] == 2
    assert row["parameters"] > 1000 and row["config_name"] == "ndp-default"
    low, high = row["success_ci95"]
    assert 0 <= low <= row["success_rate"] <= high <= 1
    assert [r["policy"] for r in results["table1"]] == ["NN (mlp)", "NDP"]
    assert (out / "lerobot_policies.png").stat().st_size > 1000
    assert "NDP (plugin)" in (out / "lerobot_policies.md").read_text()
    info = out / "throw" / "ndp" / "eval" / "eval_info.json"
    stamp = info.stat().st_mtime_ns

    again = driver()
    assert again.returncode == 0, again.stderr[-3000:]
    assert "train throw/ndp: finished (2 steps)" in again.stdout
    assert "eval throw/ndp: finished" in again.stdout and "collect" not in again.stdout
    assert info.stat().st_mtime_ns == stamp
    record = json.loads((out / "throw" / "ndp" / "run.json").read_text())
    assert len(record["train_segments_s"]) == 1

    other = driver(steps=3)
    assert other.returncode == 1 and "other settings (--steps=3 differs" in other.stderr
