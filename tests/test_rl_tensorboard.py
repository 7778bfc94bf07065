"""``rl train`` writes TensorBoard scalars to OUT/tensorboard, beside an unchanged metrics.csv.

Where tensorboard is importable a run's metrics rows, SB3's ``train/`` values and the
validation rows are scalars against the control steps; without it nothing is written and
nothing said. A resumed run's events purge what followed its checkpoint, so TensorBoard
shows each step once, with the uninterrupted run's values.
"""

import shutil
import sys

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from ndp_il.rl.training import read_eval, read_metrics, train_rl

STEPS, SEED = 128, 5  # 2 updates of 64 samples
TINY = {"n_steps": 64, "batch_size": 32, "n_epochs": 2, "checkpoint_every": 1,
        "eval_every": 64, "eval_episodes": 1}
OPTIONS = {"progress": False, "env_kwargs": {"max_steps": 10}, **TINY}


def scalars(run):
    """``{tag: [(step, value), ...]}`` of a run's TensorBoard folder, as TensorBoard reads it."""
    board = EventAccumulator(str(run / "tensorboard"))
    board.Reload()
    return {tag: [(e.step, e.value) for e in board.Scalars(tag)]
            for tag in board.Tags()["scalars"]}


def without_time(rows):
    return [{k: v for k, v in row.items() if k != "time_s"} for row in rows]


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    run = tmp_path_factory.mktemp("tensorboard") / "whole"
    train_rl("throw", "ndp", STEPS, SEED, run, **OPTIONS)
    return run


@pytest.mark.slow
def test_a_two_update_run_writes_its_metrics_and_validation_as_scalars(whole):
    assert list((whole / "tensorboard").glob("events.out.tfevents.*"))
    board, rows = scalars(whole), read_metrics(whole)
    assert [int(r["steps"]) for r in rows] == [64, 128]
    assert [step for step, _ in board["rollout/success_rate"]] == [64, 128]
    for column, tag in (("success_rate", "rollout/success_rate"),
                        ("mean_return", "rollout/mean_return"), ("episodes", "rollout/episodes"),
                        ("loss", "train/loss"), ("value_loss", "train/value_loss"),
                        ("policy_loss", "train/policy_gradient_loss"),
                        ("approx_kl", "train/approx_kl"), ("std", "train/std")):
        assert [v for _, v in board[tag]] == pytest.approx(
            [float(r[column]) for r in rows], rel=1e-6), tag
    assert "train/explained_variance" in board and "train/clip_fraction" in board
    validation = read_eval(whole)
    assert [s for s, _ in board["eval/success_rate"]] == [int(r["steps"]) for r in validation]
    assert [s for s, _ in board["eval/success_rate"]] == [0, 64, 128]
    assert [v for _, v in board["eval/mean_return"]] == pytest.approx(
        [float(r["mean_return"]) for r in validation], rel=1e-6)


@pytest.mark.slow
def test_without_tensorboard_nothing_is_written_or_said_and_the_metrics_are_the_same(
        whole, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails
    run = tmp_path / "run"
    train_rl("throw", "ndp", STEPS, SEED, run, **OPTIONS)
    assert not (run / "tensorboard").exists()
    said = capsys.readouterr()
    assert "tensorboard" not in (said.out + said.err).lower()
    assert without_time(read_metrics(run)) == without_time(read_metrics(whole))
    assert read_eval(run) == read_eval(whole)


@pytest.mark.slow
def test_a_resume_after_a_kill_past_its_checkpoint_shows_each_step_once(whole, tmp_path):
    run = tmp_path / "run"
    train_rl("throw", "ndp", STEPS, SEED, run, stop_after_updates=1, **OPTIONS)
    shutil.copytree(run / "checkpoint", tmp_path / "first")
    train_rl("throw", "ndp", STEPS, SEED, run, resume=True, **OPTIONS)
    # killed after update 2 was logged, before its checkpoint: the last one is update 1's
    shutil.rmtree(run / "checkpoint")
    shutil.copytree(tmp_path / "first", run / "checkpoint")
    train_rl("throw", "ndp", STEPS, SEED, run, resume=True, **OPTIONS)
    assert len(list((run / "tensorboard").glob("events.out.tfevents.*"))) == 3
    resumed, uninterrupted = scalars(run), scalars(whole)
    assert resumed.keys() == uninterrupted.keys()
    for tag in uninterrupted:
        if tag != "time/time_s":
            assert resumed[tag] == uninterrupted[tag], tag
    assert [s for s, _ in resumed["time/time_s"]] == [64, 128]
