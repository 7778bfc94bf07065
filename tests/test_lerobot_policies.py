"""The driver of NDP beside LeRobot's policies (tools/lerobot_policies.py): its dry run lists
the collect / lerobot-train / lerobot-eval commands of the setups x policies x seeds grid, with
each run's steps computed from its dataset's frames and --epochs; bad options are one line;
the report reads Table 1's rows from a results file and says how many runs are finished; and
a tiny real run (3 Throw demonstrations, 2 training steps, 2 evaluation episodes) writes
results.json, the tables and the PNG, and a rerun skips every finished step."""

import json
import math
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from ndp_il.studies.lerobot_policies import main

REPO = Path(__file__).resolve().parents[1]
STATE_BATCH = {"ndp": 100, "act": 32, "diffusion": 32}
CAMERA_BATCH = {"ndp": 32, "act": 8, "diffusion": 16}


@pytest.fixture(scope="module")
def tiny_sets(tmp_path_factory):
    """Two-episode Throw, Pick and Push state sets of different lengths, and a Pick camera
    set, collected by ndp-il's own collector: ``(state root, camera root)``."""
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    root = tmp_path_factory.mktemp("lerobot_sets")
    for task, steps in (("throw", 8), ("pick", 6), ("push", 10)):
        collect(task, root / "state" / task, 2, load_expert(task).act, seed=0, max_steps=steps,
                progress=False)
    collect("pick", root / "camera" / "pick", 2, load_expert("pick").act, seed=0, max_steps=3,
            video=True, progress=False)
    return root / "state", root / "camera"


def _frames(dataset: Path) -> int:
    return json.loads((dataset / "meta" / "info.json").read_text())["total_frames"]


def _option(line: str, name: str) -> str | None:
    """The value of ``--name=...`` in a printed command line."""
    for word in shlex.split(line.removeprefix("# finished: ")):
        if word.startswith(f"--{name}="):
            return word.split("=", 1)[1]
    return None


def test_the_dry_run_lists_setups_policies_and_seeds_with_steps_from_the_frames(
        tiny_sets, tmp_path, capsys):
    demos, _ = tiny_sets
    out = tmp_path / "out"
    assert main(["--dry-run", "--out", str(out), "--demos", str(demos), "--demo-episodes", "2",
                 "--seeds", "0", "2", "--epochs", "25", "--steps", "push:act=7"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split("--task ")[1].split()[0] for line in lines if "collect" in line] == [
        "throw", "pick", "push"]
    assert all(line.startswith("# finished: ndp-il collect") for line in lines
               if "collect" in line)  # the sets are there
    trains = [line for line in lines if line.startswith("lerobot-train")]
    evals = [line for line in lines if line.startswith("lerobot-eval")]
    assert len(trains) == len(evals) == 3 * 3 * 2
    assert [_option(t, "seed") for t in trains] == ["0"] * 9 + ["2"] * 9  # seed-major
    frames = {setup: _frames(demos / setup) for setup in ("throw", "pick", "push")}
    assert len(set(frames.values())) == 3  # the steps below follow each set's own frames
    for seed in (0, 2):
        for setup in ("throw", "pick", "push"):
            for policy in ("ndp", "act", "diffusion"):
                folder = out / setup / f"{policy}-seed{seed}"
                (train,) = [t for t in trains if _option(t, "output_dir") == str(folder / "train")]
                batch = STATE_BATCH[policy]
                steps = 7 if (setup, policy) == ("push", "act") else \
                    math.ceil(25 * frames[setup] / batch)
                assert _option(train, "steps") == str(steps)
                assert _option(train, "batch_size") == str(batch)
                assert _option(train, "save_freq") == str(math.ceil(steps / 4))
                assert _option(train, "policy.type") == policy
                assert _option(train, "dataset.root") == str(demos / setup)
                assert _option(train, "seed") == str(seed)
                assert _option(train, "policy.input_features") is None  # the set's features
                if policy == "diffusion":
                    assert _option(train, "policy.scheduler_warmup_steps") == str(
                        max(1, steps // 10))
                if policy == "act":
                    assert _option(train, "policy.pretrained_backbone_weights") == "null"
                (evaluation,) = [e for e in evals
                                 if _option(e, "output_dir") == str(folder / "eval")]
                assert _option(evaluation, "env.type") == "ndp_il"
                assert _option(evaluation, "env.task") == setup
                assert _option(evaluation, "env.camera") is None
                assert _option(evaluation, "eval.n_episodes") == "100"
                assert _option(evaluation, "seed") == "1000000"
                assert _option(evaluation, "policy.path") == str(
                    folder / "train" / "checkpoints" / "last" / "pretrained_model")


def test_pick_camera_gives_act_and_diffusion_the_frame_and_the_robot_and_evaluates_with_it(
        tiny_sets, tmp_path, capsys):
    _, camera = tiny_sets
    out = tmp_path / "out"
    assert main(["--dry-run", "--out", str(out), "--camera-demos", str(camera), "--setups",
                 "pick-camera", "--seeds", "1", "--epochs", "4", "--demo-episodes", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    (collect,) = [line for line in lines if "collect" in line]
    assert collect.endswith(f"--out {camera / 'pick'} --video")
    info = json.loads((camera / "pick" / "meta" / "info.json").read_text())
    height, width, channels = info["features"]["observation.images.side"]["shape"]
    trains = [line for line in lines if line.startswith("lerobot-train")]
    evals = [line for line in lines if line.startswith("lerobot-eval")]
    assert len(trains) == len(evals) == 3
    for policy, batch in CAMERA_BATCH.items():
        folder = out / "pick-camera" / f"{policy}-seed1"
        (train,) = [t for t in trains if _option(t, "output_dir") == str(folder / "train")]
        assert _option(train, "batch_size") == str(batch)
        assert _option(train, "steps") == str(math.ceil(4 * info["total_frames"] / batch))
        assert _option(train, "dataset.root") == str(camera / "pick")
        features = _option(train, "policy.input_features")
        if policy == "ndp":
            assert features is None  # its image model reads the robot's entries only
        else:
            assert json.loads(features) == {
                "observation.state": {"type": "STATE",
                                      "shape": info["features"]["observation.state"]["shape"]},
                "observation.images.side": {"type": "VISUAL",
                                            "shape": [channels, height, width]}}
        (evaluation,) = [e for e in evals if _option(e, "output_dir") == str(folder / "eval")]
        assert _option(evaluation, "env.task") == "pick"
        assert _option(evaluation, "env.camera") == "side"
    assert "diffusion-small-96" not in " ".join(trains)  # config names are not options
    assert any("--policy.resize_shape=[96,128]" in t for t in trains if "diffusion" in t)


def test_before_the_sets_exist_the_dry_run_shows_the_steps_formula(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--dry-run", "--out", str(out), "--demos", str(tmp_path / "none")]) == 0
    lines = capsys.readouterr().out.splitlines()
    collects = [line for line in lines if line.startswith("ndp-il collect")]
    assert collects == [f"ndp-il collect --task {task} --episodes 100 --seed 0 --only-success "
                        f"--out {tmp_path / 'none' / task}" for task in ("throw", "pick", "push")]
    trains = [line for line in lines if line.startswith("lerobot-train")]
    assert len(trains) == 3 * 3 * 3  # the default seeds 0 1 2
    for train in trains:
        batch = STATE_BATCH[_option(train, "policy.type")]
        assert _option(train, "steps") == f"<ceil(71 x total_frames / {batch})>"
    assert sorted({_option(t, "output_dir") for t in trains}) == sorted(
        str(out / setup / f"{policy}-seed{seed}" / "train") for setup in ("throw", "pick", "push")
        for policy in ("ndp", "act", "diffusion") for seed in (0, 1, 2))


@pytest.mark.parametrize("option", [["--setups", "push,camera"], ["--tasks", "throw"],
                                    ["--policies", "act,bc"], ["--epochs", "0"],
                                    ["--epochs", "-3"], ["--steps", "pick:act=0"],
                                    ["--steps", "pick-camera:act"], ["--steps", "camera:act=3"],
                                    ["--batch-size", "x=3"], ["--seeds", "0", "-1"],
                                    ["--episodes", "0"], ["--device", "gpu"],
                                    ["--num-workers", "-1"], ["--jobs", "0"]])
def test_a_bad_option_is_one_line_and_exit_2(option, tmp_path, capsys):
    assert main([*option, "--out", str(tmp_path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error:" in err[0]


def test_device_and_workers_reach_lerobot_train_and_eval(tmp_path, capsys):
    assert main(["--dry-run", "--out", str(tmp_path / "out"), "--demos", str(tmp_path / "d"),
                 "--setups", "throw", "--policies", "act", "--seeds", "0", "--device", "cuda",
                 "--num-workers", "4"]) == 0
    lines = capsys.readouterr().out.splitlines()
    (train,) = [line for line in lines if line.startswith("lerobot-train")]
    (evaluation,) = [line for line in lines if line.startswith("lerobot-eval")]
    assert "--policy.device=cuda" in train and "--num_workers=4" in train
    assert "--policy.device=cuda" in evaluation and "--policy.device=cpu" not in train


def _table1(path: Path) -> Path:
    """A small Table 1 results file: Throw's NN at seeds 0 and 1, its NDP at seed 0, Push's."""
    runs = [{"task": "throw", "model": "mlp", "seed": 1, "success_rate": 0.4},
            {"task": "throw", "model": "mlp", "seed": 0, "success_rate": 0.2},
            {"task": "throw", "model": "ndp", "seed": 0, "success_rate": 0.5},
            {"task": "throw", "model": "cnn-dmp", "seed": 0, "success_rate": 0.0},
            {"task": "push", "model": "ndp", "seed": 0, "success_rate": 0.9},
            {"task": "soccer", "model": "ndp", "seed": 0, "success_rate": 0.7}]
    for run in runs:
        run.update(episodes=100, eval_seed=1000000)
    path.write_text(json.dumps({"settings": {"epochs": 71, "batch_size": 100}, "runs": runs}))
    return path


def test_the_report_reads_table1s_rows_from_its_file_and_counts_the_finished_runs(tmp_path):
    out = tmp_path / "out"
    table1 = _table1(tmp_path / "table1.json")
    assert main(["--report-only", "--out", str(out), "--demos", str(tmp_path / "none"),
                 "--setups", "throw,push,pick-camera", "--table1", str(table1)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert (results["finished"], results["total"]) == (0, 27)
    assert results["provenance"] and results["table1_note"] is None
    rows = {(r["setup"], r["policy"]): r for r in results["table1"]}
    assert set(rows) == {("throw", "NN (mlp)"), ("throw", "NDP"), ("push", "NDP")}
    assert rows[("throw", "NN (mlp)")]["seeds"] == [0, 1]
    assert rows[("throw", "NN (mlp)")]["seed_rates"] == [0.2, 0.4]
    assert rows[("throw", "NN (mlp)")]["mean"] == pytest.approx(0.3)
    assert rows[("throw", "NN (mlp)")]["std"] == pytest.approx(0.1)
    table = (out / "lerobot_policies.md").read_text()
    assert ("| throw | state | Table 1 NN (mlp) | ndp-il train | 71 | — | 100 | — | — | "
            "0.30 +- 0.10 (n=2) | 0.20 (seed 0), 0.40 (seed 1) |") in table
    assert "| push | state | Table 1 NDP | ndp-il train | 71 | — | 100 | — | — | 0.90 (n=1) |" \
        in table
    assert not any("Table 1" in line for line in table.splitlines()
                   if line.startswith("| pick-camera"))  # no camera row in Table 1's file
    assert "Partial: 0 of 27 runs finished." in table
    assert (out / "lerobot_policies.png").stat().st_size > 1000

    assert main(["--report-only", "--out", str(out), "--table1", str(tmp_path / "gone.json")]) \
        == 0
    table = (out / "lerobot_policies.md").read_text()
    notes = [line for line in table.splitlines() if "gone.json" in line]
    assert notes == [f"Table 1: {tmp_path / 'gone.json'} not found; no Table 1 rows."]
    assert "Table 1 N" not in table


@pytest.mark.slow
def test_a_tiny_run_writes_the_results_and_a_rerun_skips_finished_steps(tmp_path):
    out = tmp_path / "out"
    table1 = _table1(tmp_path / "table1.json")
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")

    def driver(*extra: str, steps: int = 2) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(REPO / "tools" / "lerobot_policies.py"), "--out", str(out),
             "--setups", "throw", "--policies", "ndp", "--seeds", "0", "--episodes", "2",
             "--steps", str(steps), "--batch-size", "8", "--demo-episodes", "3", "--demos",
             str(tmp_path / "demos"), "--table1", str(table1), *extra],
            cwd=REPO, env=env, capture_output=True, text=True)

    first = driver()
    assert first.returncode == 0, first.stderr[-3000:]
    assert "collect throw: done" in first.stdout
    assert "train throw/ndp-seed0: done" in first.stdout
    results = json.loads((out / "results.json").read_text())
    (row,) = results["runs"]
    for key in ("success_rate", "success_ci95", "steps", "batch_size", "parameters",
                "train_wall_s", "s_per_step", "eval_wall_s", "config_name", "policy_options",
                "episodes", "epochs", "train_loss_last"):
        assert row[key] is not None, key
    assert (row["setup"], row["policy"], row["seed"]) == ("throw", "ndp", 0)
    assert row["steps"] == 2 and row["batch_size"] == 8 and row["episodes"] == 2
    assert row["epochs"] == round(2 * 8 / row["total_frames"], 2)
    assert row["s_per_step"] == pytest.approx(row["train_wall_s"] / 2, rel=0.01)
    assert row["parameters"] > 1000 and row["config_name"] == "ndp-default"
    low, high = row["success_ci95"]
    assert 0 <= low <= row["success_rate"] <= high <= 1
    (cell,) = results["summary"]
    assert cell["seeds"] == [0] and cell["seed_rates"] == [row["success_rate"]]
    assert [r["policy"] for r in results["table1"]] == ["NN (mlp)", "NDP"]
    assert (results["finished"], results["total"]) == (1, 1) and results["provenance"]
    assert (out / "lerobot_policies.png").stat().st_size > 1000
    table = (out / "lerobot_policies.md").read_text()
    assert "NDP (plugin)" in table and "All 1 runs finished." in table
    assert "| throw | state | Table 1 NDP | ndp-il train | 71 | — | 100 | — | — | 0.50 (n=1)" \
        in table
    info = out / "throw" / "ndp-seed0" / "eval" / "eval_info.json"
    stamp = info.stat().st_mtime_ns

    again = driver()
    assert again.returncode == 0, again.stderr[-3000:]
    assert "train throw/ndp-seed0: finished (2 steps)" in again.stdout
    assert "eval throw/ndp-seed0: finished" in again.stdout and "collect" not in again.stdout
    assert info.stat().st_mtime_ns == stamp
    record = json.loads((out / "throw" / "ndp-seed0" / "run.json").read_text())
    assert len(record["train_segments_s"]) == 1 and record["train_segment_steps"] == [2]

    partial = driver("--report-only", "--seeds", "0", "1")
    assert partial.returncode == 0, partial.stderr[-3000:]
    assert not (out / "throw" / "ndp-seed1").exists()  # the report runs nothing
    assert "Partial: 1 of 2 runs finished." in (out / "lerobot_policies.md").read_text()
    assert "Not finished yet: throw/ndp-seed1." in (out / "lerobot_policies.md").read_text()

    other = driver(steps=3)
    assert other.returncode == 1 and "other settings (--steps=3 differs" in other.stderr


@pytest.mark.parametrize("jobs", [1, 2])
def test_jobs_runs_that_many_at_a_time_in_the_grid_s_order(jobs, tmp_path, monkeypatch):
    import threading
    import time

    from ndp_il.studies import lerobot_policies as study

    active, most, started, reports = [0], [0], [], []
    lock = threading.Lock()

    def fake_train(s, run):
        with lock:
            started.append(run.name)
            active[0] += 1
            most[0] = max(most[0], active[0])
        time.sleep(0.5)
        with lock:
            active[0] -= 1

    monkeypatch.setattr(study, "ensure_dataset", lambda s, setup: None)
    monkeypatch.setattr(study, "check_record", lambda s, run: None)
    monkeypatch.setattr(study, "train", fake_train)
    monkeypatch.setattr(study, "evaluate", lambda s, run: None)
    monkeypatch.setattr(study, "write_report", lambda s, failures: reports.append(1))
    settings = study.settings_from(["--out", str(tmp_path), "--setups", "throw,push",
                                    "--policies", "ndp", "--seeds", "0", "1",
                                    "--jobs", str(jobs)])
    assert study.run(settings) == {}
    assert most[0] == jobs and len(reports) == 4
    order = ["throw/ndp-seed0", "push/ndp-seed0", "throw/ndp-seed1", "push/ndp-seed1"]
    assert started == order if jobs == 1 else sorted(started) == sorted(order)
