"""An ``rl train`` run is a policy elsewhere: ``ndp-il eval`` scores it, ``collect`` uses it."""

import json

import pytest

from ndp_il.cli import main

TINY = ["--n-steps", "64", "--batch-size", "32", "--n-epochs", "1", "--eval-every", "0",
        "--no-progress"]


@pytest.fixture(scope="module")
def throw_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rl") / "throw_ndp"
    assert main(["rl", "train", "--task", "throw", "--algo", "ndp", "--steps", "64",
                 "--seed", "1", "--out", str(out), *TINY]) == 0
    return out


def test_ndp_il_eval_scores_an_rl_run_on_the_evaluation_seeds(throw_run, tmp_path, capsys):
    report = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(throw_run), "--episodes", "3", "--workers", "1",
                 "--out", str(report)]) == 0
    r = json.loads(report.read_text())
    assert (r["model"], r["algo"], r["task"], r["seed"], r["episodes"]) == \
        ("rl-ndp", "ndp", "throw", 1_000_000, 3)
    assert [e["seed"] for e in r["per_episode"]] == [1_000_000, 1_000_001, 1_000_002]
    assert r["steps"] == 64 and r["finished"] and r["seed_overlap_checked"]
    again = tmp_path / "again.json"  # deterministic: the same episodes again, in 2 workers
    assert main(["eval", "--checkpoint", str(throw_run), "--episodes", "3", "--workers", "2",
                 "--out", str(again)]) == 0
    assert json.loads(again.read_text())["per_episode"] == r["per_episode"]
    assert "rl-ndp on throw: success" in capsys.readouterr().out


def test_eval_of_an_rl_run_refuses_another_task_in_one_line(throw_run, capsys):
    assert main(["eval", "--checkpoint", str(throw_run), "--task", "pick",
                 "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "RL run on throw" in err


def test_collect_uses_an_rl_run_as_its_demonstrator(throw_run, tmp_path):
    out = tmp_path / "demos"
    assert main(["collect", "--task", "throw", "--expert", str(throw_run), "--episodes", "2",
                 "--out", str(out)]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2
    assert json.loads((out / "meta" / "ndp_il.json").read_text())["policy"] == str(throw_run)


def test_collect_refuses_an_rl_run_of_another_task(throw_run, tmp_path, capsys):
    out = tmp_path / "demos"
    assert main(["collect", "--task", "pick", "--expert", str(throw_run), "--episodes", "1",
                 "--out", str(out)]) == 2
    assert "RL run on throw, not on pick" in capsys.readouterr().err
    assert not out.exists()


def test_an_evaluation_seed_a_training_episode_used_is_refused(throw_run):
    from ndp_il.core.errors import NdpError
    from ndp_il.rl.acting import check_training_seeds, training_seeds

    used = min(training_seeds(throw_run))
    check_training_seeds(throw_run, 1_000_000, 100)  # the default block is free
    with pytest.raises(NdpError, match="training episode"):
        check_training_seeds(throw_run, used, 1)
