"""``ndp-il train`` data-parallel under ``accelerate launch`` (2 CPU processes, gloo), resumes
across process counts, and accelerate's mixed precision."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ndp_il.training.distributed import Processes

ACCELERATE = Path(sys.executable).parent / "accelerate"
ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl",
           OMP_NUM_THREADS="1")


def losses(out):
    return [json.loads(line)["train_loss"]
            for line in (Path(out) / "metrics.jsonl").read_text().splitlines()]


def ndp_il_train(args, processes=1):
    launch = [str(ACCELERATE), "launch", "--multi_gpu", f"--num_processes={processes}",
              "--num_machines=1", "--mixed_precision=no", "--dynamo_backend=no", "-m",
              "ndp_il.cli"] if processes > 1 else [sys.executable, "-m", "ndp_il.cli"]
    run = subprocess.run([*launch, "train", *map(str, args)], env=ENV, capture_output=True,
                         text=True)
    return run


def test_each_rank_takes_a_disjoint_share_of_every_global_batch():
    batch = torch.tensor([7, 3, 9, 1, 4])
    shares = [Processes(None, rank, 2, torch.device("cpu")).share(batch) for rank in (0, 1)]
    assert shares[0][0].tolist() == [7, 9, 4] and shares[1][0].tolist() == [3, 1]
    # the weights make the mean over ranks the loss of the whole batch
    assert shares[0][1] == pytest.approx(6 / 5) and shares[1][1] == pytest.approx(4 / 5)
    # a rank with nothing left joins with a zero-weight sample (no rank skips the all-reduce)
    index, weight = Processes(None, 1, 2, torch.device("cpu")).share(torch.tensor([5]))
    assert index.tolist() == [5] and weight == 0.0
    assert Processes(None, 0, 1, torch.device("cpu")).share(batch) == (batch, 1.0)


@pytest.mark.slow
def test_two_processes_train_like_one_and_the_checkpoint_loads_and_evaluates(pick_demos,
                                                                             tmp_path):
    common = ["--model", "ndp", "--dataset", pick_demos, "--epochs", 3, "--batch-size", 64,
              "--eval-every", 3, "--seed", 0]
    one = ndp_il_train([*common, "--out", tmp_path / "one"])
    assert one.returncode == 0, one.stderr[-2000:]
    two = ndp_il_train([*common, "--out", tmp_path / "two"], processes=2)
    assert two.returncode == 0, two.stderr[-2000:]
    # rank 0 alone reports and writes: one summary line, one checkpoint
    assert two.stdout.count("checkpoint") == 1
    config = json.loads((tmp_path / "two" / "config.json").read_text())
    assert config["processes"] == 2
    a, b = losses(tmp_path / "one"), losses(tmp_path / "two")
    # same global batch: the first epoch's mean loss within 2 % (the masked loss of a share
    # is normalised by its own unmasked count), and the loss falls
    assert b[0] == pytest.approx(a[0], rel=0.02) and b[-1] < b[0]
    from ndp_il.evaluation.robots import evaluate_robot_checkpoint
    from ndp_il.training.checkpoint import load_model

    load_model(tmp_path / "two")
    report = evaluate_robot_checkpoint(tmp_path / "two", episodes=1, workers=1,
                                       progress=False)
    assert len(report["per_episode"]) == 1


@pytest.mark.slow
def test_a_run_resumes_across_process_counts(tiny_digits, tmp_path):
    out = tmp_path / "run"
    common = ["--model", "cnn", "--dataset", tiny_digits, "--batch-size", 10, "--eval-every",
              1, "--seed", 1, "--out", out]
    assert ndp_il_train([*common, "--epochs", 1], processes=2).returncode == 0
    resumed = ndp_il_train([*common, "--epochs", 2, "--resume"])  # one process
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    again = ndp_il_train([*common, "--epochs", 3, "--resume"], processes=2)
    assert again.returncode == 0, again.stderr[-2000:]
    record = losses(out)
    assert len(record) == 3 and record[-1] < record[0]
    assert json.loads((out / "config.json").read_text())["epoch"] == 3


@pytest.mark.slow
def test_bf16_is_accelerates_cpu_autocast_and_fp16_on_the_cpu_is_one_line(tiny_digits,
                                                                           tmp_path):
    from ndp_il.core.errors import NdpError
    from ndp_il.training.loop import TrainConfig, train

    config = TrainConfig(epochs=3, batch_size=10, eval_every=3, mixed_precision="bf16")
    metrics = train("ndp", tiny_digits, tmp_path / "bf16", config, progress=False)
    record = [m["train_loss"] for m in metrics]
    assert all(torch.isfinite(torch.tensor(record))) and record[-1] < record[0]
    saved = json.loads((tmp_path / "bf16" / "config.json").read_text())
    assert saved["train_config"]["mixed_precision"] == "bf16"
    with pytest.raises(NdpError, match="mixed_precision=.fp16. needs CUDA"):
        train("ndp", tiny_digits, tmp_path / "fp16",
              TrainConfig(epochs=1, mixed_precision="fp16"), progress=False)
    assert not (tmp_path / "fp16").exists()


def _ranks_of(launcher, timeout=120.0):
    """The launcher's two ``ndp_il.cli`` ranks (its descendants), once both have started."""
    import time

    import psutil

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ranks = []
        for child in psutil.Process(launcher.pid).children(recursive=True):
            try:
                if "ndp_il.cli" in child.cmdline():
                    ranks.append(child)
            except psutil.NoSuchProcess:
                pass
        if len(ranks) == 2:
            return ranks
        time.sleep(0.2)
    raise AssertionError("the launch did not start two ranks")


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["accelerate", "processes"])
def test_kill_9_of_the_launcher_stops_both_ranks_and_frees_the_output(launcher, tiny_digits,
                                                                      tmp_path):
    import signal
    import time

    import psutil

    from ndp_il.cli import main
    from ndp_il.core.atomic import lock_output

    out = tmp_path / "run"
    args = ["train", "--model", "cnn", "--dataset", str(tiny_digits), "--epochs", "100000",
            "--batch-size", "10", "--eval-every", "1", "--out", str(out)]
    command = ([str(ACCELERATE), "launch", "--multi_gpu", "--num_processes=2",
                "--num_machines=1", "--mixed_precision=no", "--dynamo_backend=no", "-m",
                "ndp_il.cli", *args] if launcher == "accelerate" else
               [sys.executable, "-m", "ndp_il.cli", *args, "--processes", "2"])
    run = subprocess.Popen(command, env=ENV, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        ranks = _ranks_of(run)
        deadline = time.monotonic() + 180
        while not (out / "metrics.jsonl").is_file():  # training has started
            assert run.poll() is None and time.monotonic() < deadline, "training never began"
            time.sleep(0.2)
        run.send_signal(signal.SIGKILL)
        run.wait()
        gone, alive = psutil.wait_procs(ranks, timeout=90)
        assert not alive, f"ranks outlived their launcher: {[p.pid for p in alive]}"
    finally:
        for child in psutil.Process().children(recursive=True):
            if child.pid == run.pid or "ndp_il.cli" in " ".join(child.cmdline()):
                child.kill()
        run.wait()
    with lock_output(out):  # released: a second train is not refused as locked
        pass
    assert main([*args[:5], "--epochs", "1", "--batch-size", "10", "--out", str(out),
                 "--overwrite"]) == 0


def test_train_processes_refuses_an_input_error_in_one_line_before_any_rank(tiny_digits,
                                                                            tmp_path):
    for bad in (["--model", "cnn", "--epochs", "0"], ["--model", "cnn", "--device", "tpu"]):
        run = ndp_il_train([*bad, "--dataset", tiny_digits, "--out", tmp_path / "run",
                            "--processes", 2])
        assert run.returncode == 2, run.stderr[-2000:]
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and "error:" in lines[0], run.stderr[-2000:]
        assert "Traceback" not in run.stderr and not (tmp_path / "run").exists()
    assert "unknown device 'tpu'" in lines[0]  # the library's check, in the launcher


def test_a_rank_failure_is_rank_0s_one_line_and_exit_2(tmp_path):
    # the ranks themselves refuse (no check in the launcher here): rank 0's line, once
    code = ("import sys; from ndp_il.core.launch import run_ranks; "
            f"sys.exit(run_ranks(['train', '--model', 'cnn', '--dataset', "
            f"{str(tmp_path / 'missing')!r}, '--out', {str(tmp_path / 'run')!r}], 2))")
    run = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 2, run.stderr[-2000:]
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ndp-il train: error:"), run.stderr[-2000:]
    assert "missing" in lines[0] and "ChildFailedError" not in run.stderr
