"""A run stopped right after an update's checkpoint and resumed equals the uninterrupted run."""

import json

import pytest
import torch
from stable_baselines3 import PPO

from ndp_il.core.errors import OptionError
from ndp_il.rl.training import read_metrics, train_rl, training_commits

TINY = {"n_steps": 64, "batch_size": 32, "n_epochs": 2, "checkpoint_every": 1, "eval_every": 0}


def without_time(rows):
    return [{k: v for k, v in row.items() if k != "time_s"} for row in rows]


@pytest.mark.parametrize(("task", "algo"), [("throw", "ndp"), ("push", "ppo-multi")])
def test_resumed_run_ends_with_the_uninterrupted_weights_and_metrics(tmp_path, task, algo):
    whole, stopped = tmp_path / "whole", tmp_path / "stopped"
    train_rl(task, algo, 192, 5, whole, progress=False, **TINY)
    train_rl(task, algo, 192, 5, stopped, progress=False, stop_after_updates=1, **TINY)
    assert len(read_metrics(stopped)) == 1  # stopped after update 1 of 3
    done = train_rl(task, algo, 192, 5, stopped, progress=False, resume=True, **TINY)
    assert done["steps"] == 192 and done["updates"] == 3
    a = PPO.load(whole / "checkpoint" / "model.zip").policy.state_dict()
    b = PPO.load(stopped / "checkpoint" / "model.zip").policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert without_time(read_metrics(whole)) == without_time(read_metrics(stopped))
    record = json.loads((stopped / "settings.json").read_text())
    assert len(record["resumes"]) == 1 and "resumes" not in json.loads(
        (whole / "settings.json").read_text())
    started, resumed = record["provenance"]["commit"], record["resumes"][0]["commit"]
    assert training_commits(stopped) == list(dict.fromkeys(c for c in (started, resumed) if c))


def test_resume_with_other_options_is_refused_in_one_line(tmp_path):
    run = tmp_path / "run"
    train_rl("throw", "ndp", 64, 5, run, progress=False, **TINY)
    before = (run / "metrics.csv").read_text()
    with pytest.raises(OptionError, match="started with") as err:
        train_rl("throw", "ppo-multi", 64, 5, run, progress=False, resume=True, **TINY)
    assert "\n" not in str(err.value) and "algo 'ndp'" in str(err.value)
    assert (run / "metrics.csv").read_text() == before
