"""``rl train``'s periodic validation: rows at the right steps, frozen statistics, resume."""

import numpy as np
import pytest

from ndp_il.rl.training import read_eval, read_metrics, train_rl

TINY = {"n_steps": 64, "batch_size": 32, "n_epochs": 2, "checkpoint_every": 1,
        "eval_every": 128, "eval_episodes": 2}


def test_eval_rows_appear_at_step_zero_each_multiple_and_the_end(tmp_path):
    train_rl("throw", "ndp", 320, 3, tmp_path / "run", progress=False, **TINY)
    rows = read_eval(tmp_path / "run")
    # updates end at 64, 128, ..., 320: the first at or past 128 and 256, then the end
    assert [int(r["steps"]) for r in rows] == [0, 128, 256, 320]
    assert all(int(r["episodes"]) == 2 and 0.0 <= float(r["success_rate"]) <= 1.0
               for r in rows)
    assert len(read_metrics(tmp_path / "run")) == 5


def test_a_resumed_run_has_the_uninterrupted_eval_rows_and_weights(tmp_path):
    import torch
    from stable_baselines3 import PPO

    whole, stopped = tmp_path / "whole", tmp_path / "stopped"
    train_rl("throw", "ndp", 256, 4, whole, progress=False, **TINY)
    train_rl("throw", "ndp", 256, 4, stopped, progress=False, stop_after_updates=2, **TINY)
    assert [int(r["steps"]) for r in read_eval(stopped)] == [0, 128]
    with open(stopped / "eval.csv", "a") as f:  # a row written after the checkpoint, then killed
        f.write("192,0.5,1.0,2\n")
    train_rl("throw", "ndp", 256, 4, stopped, progress=False, resume=True, **TINY)
    assert read_eval(stopped) == read_eval(whole)
    assert [int(r["steps"]) for r in read_eval(stopped)] == [0, 128, 256]
    a = PPO.load(whole / "checkpoint" / "model.zip").policy.state_dict()
    b = PPO.load(stopped / "checkpoint" / "model.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_eval_every_zero_writes_no_rows(tmp_path):
    train_rl("throw", "ppo", 64, 0, tmp_path / "run", progress=False,
             **{**TINY, "eval_every": 0})
    assert read_eval(tmp_path / "run") == []


@pytest.mark.parametrize("algo", ["ndp", "ppo-multi"])
def test_the_actor_repeats_the_trained_policy_s_deterministic_actions(tmp_path, algo):
    """ChunkActor on a plain env == SB3's deterministic predict on ChunkEnv, frozen stats."""
    from ndp_il.envs.registry import make_env
    from ndp_il.rl.acting import ChunkActor, load_rl_policy
    from ndp_il.rl.chunk_env import ChunkEnv

    train_rl("throw", algo, 64, 1, tmp_path / "run", progress=False, **TINY)
    policy, z, _ = load_rl_policy(tmp_path / "run")
    chunk, plain = ChunkEnv("throw", 5, True, 0), make_env("throw")
    obs, _ = chunk.env.reset(seed=7)
    chunk._reset_bookkeeping(np.asarray(obs, np.float32))
    s, _ = plain.reset(seed=7)
    actor = ChunkActor(policy, z, plain.action_space.low, plain.action_space.high)
    for _ in range(12):
        o = chunk.observation()
        o["s"] = z(o["s"])
        expected = np.clip(policy.predict(o, deterministic=True)[0],
                           plain.action_space.low, plain.action_space.high)
        a = actor(s)
        np.testing.assert_allclose(a, expected, rtol=1e-5, atol=1e-6)
        chunk.step(expected)
        s = plain.step(a)[0]
    chunk.close()
    plain.close()
