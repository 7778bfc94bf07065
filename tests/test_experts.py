"""PPO experts: the paper's settings, train/checkpoint/resume, loading, evaluation, the CLI.

Notation: ``s`` observation, ``a`` action, success = ``is_success`` (Jaco: at the end).
"""

from __future__ import annotations

import argparse
import json
import shutil

import numpy as np
import pytest
import torch

from ndp_il.cli.expert import add_expert, run_expert
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import TASK_SPECS, TASKS
from ndp_il.experts import (
    PPO_HYPERPARAMETERS,
    SHIPPED_DIR,
    evaluate_expert,
    load_expert,
    ppo_kwargs,
    train_expert,
)
from ndp_il.experts.config import PPOConfig

SHIPPED = [t for t in TASKS if (SHIPPED_DIR / t / "card.json").is_file()]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    add_expert(sub).set_defaults(run=run_expert)
    return p


def test_hyperparameters_match_the_paper() -> None:
    hp = PPO_HYPERPARAMETERS
    assert hp["learning_rate"] == 3e-4 and hp["gamma"] == 0.99 and hp["gae_lambda"] == 0.95
    assert hp["ent_coef"] == 0.0 and hp["vf_coef"] == 0.5 and hp["max_grad_norm"] == 0.5
    assert hp["n_minibatches"] == 32 and hp["n_epochs"] == 10 and hp["clip_range"] == 0.1
    assert hp["batch"] == 2048 and hp["adam_eps"] == 1e-5
    assert tuple(hp["hidden"]) == (100, 100) and hp["activation"] == "tanh"
    kw = ppo_kwargs(n_envs=2)
    assert kw["n_steps"] * 2 == 2048 and kw["batch_size"] == 64
    assert kw["policy_kwargs"]["net_arch"] == {"pi": [100, 100], "vf": [100, 100]}
    assert kw["policy_kwargs"]["optimizer_kwargs"] == {"eps": 1e-5}


def test_ppo_overrides_are_applied_and_checked() -> None:
    kw = ppo_kwargs(n_envs=2, overrides={"learning_rate": 1e-5, "target_kl": 0.02})
    assert kw["learning_rate"] == 1e-5 and kw["target_kl"] == 0.02
    assert ppo_kwargs(n_envs=2)["target_kl"] is None
    with pytest.raises(NdpError, match="unknown PPO hyper-parameters"):
        ppo_kwargs(overrides={"lr": 1e-5})


def _actor_and_critic(out) -> tuple[dict, dict]:
    policy = load_expert(out).policy
    state = {k: v.clone() for k, v in policy.state_dict().items()}
    actor = {k: v for k, v in state.items()
             if k.startswith(("mlp_extractor.policy_net", "action_net", "log_std"))}
    critic = {k: v for k, v in state.items() if k.startswith(("mlp_extractor.value_net",
                                                               "value_net"))}
    return actor, critic


@pytest.mark.slow
def test_critic_warmup_trains_the_critic_only(tmp_path) -> None:
    common = {"seed": 3, "n_envs": 1, "n_steps": 128, "warm_start": "none", "eval_episodes": 0}
    train_expert("pick", tmp_path / "start", PPOConfig(steps=0, **common), progress=False)
    card = train_expert("pick", tmp_path / "critic",
                        PPOConfig(steps=256, critic_warmup=256, learning_rate=1e-3,
                                  target_kl=0.05, **common), progress=False)
    train_expert("pick", tmp_path / "both", PPOConfig(steps=256, critic_warmup=0, **common),
                 progress=False)
    assert card["critic_warmup_steps"] == 256 and card["steps"] == 256
    assert card["hyperparameters"]["learning_rate"] == 1e-3
    assert card["hyperparameters"]["target_kl"] == 0.05
    actor0, critic0 = _actor_and_critic(tmp_path / "start")
    actor1, critic1 = _actor_and_critic(tmp_path / "critic")
    actor2, _ = _actor_and_critic(tmp_path / "both")
    assert all(torch.equal(actor0[k], actor1[k]) for k in actor0)  # frozen
    assert not all(torch.equal(critic0[k], critic1[k]) for k in critic0)  # trained
    assert not all(torch.equal(actor0[k], actor2[k]) for k in actor0)  # without warm-up
    with pytest.raises(NdpError, match="learning_rate"):
        PPOConfig(steps=0, learning_rate=-1.0, **common)


@pytest.mark.slow
def test_selection_keeps_the_best_validated_policy_and_load_uses_it(tmp_path) -> None:
    out = tmp_path / "sel"
    card = train_expert("pick", out, PPOConfig(steps=256, seed=2, n_envs=1, n_steps=128,
                                               warm_start="none", critic_warmup=0,
                                               select_every=1, select_episodes=2,
                                               eval_episodes=1), progress=False)
    sel = card["selection"]
    assert [t for t, _ in sel["history"]] == [0, 128, 256]
    best = max(reversed(sel["history"]), key=lambda row: row[1])  # the latest of the highest
    assert sel["best"] == {"timesteps": best[0], "success_rate": best[1]}
    assert (out / "best" / "model.zip").is_file() and (out / "best" / "vecnormalize.pkl").is_file()
    from stable_baselines3 import PPO

    kept = PPO.load(str(out / "best" / "model.zip"), device="cpu").policy.state_dict()
    loaded = load_expert(out).policy.state_dict()
    assert all(torch.equal(kept[k], loaded[k]) for k in kept)
    with pytest.raises(NdpError, match="select_every"):
        PPOConfig(steps=0, select_every=-1)


@pytest.fixture(scope="module")
def tiny_expert(tmp_path_factory) -> object:
    """A 256-step PPO run on pick (one env, 128-step rollouts), with a tiny warm start."""
    out = tmp_path_factory.mktemp("experts") / "pick"
    card = train_expert("pick", out, PPOConfig(steps=256, seed=1, n_envs=1, n_steps=128,
                                               warm_start="scripted", warm_episodes=1,
                                               warm_rounds=1, eval_episodes=0,
                                               checkpoint_every=128), progress=False)
    return out, card


@pytest.mark.slow
def test_train_writes_checkpoint_and_resume_continues(tiny_expert) -> None:
    out, card = tiny_expert
    for name in ("model.zip", "vecnormalize.pkl", "card.json", "metrics.jsonl", "state.json"):
        assert (out / name).is_file(), name
    assert card["steps"] == 256 and card["warm_start"]["kind"] == "scripted"
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["timesteps"] for r in rows] == [128, 256]
    copy = out.parent / "resumed"
    shutil.copytree(out, copy)
    card2 = train_expert("pick", copy, PPOConfig(steps=512, seed=1, n_envs=1, n_steps=128,
                                                 eval_episodes=0), resume=True, progress=False)
    assert card2["steps"] == 512
    rows = [json.loads(line) for line in (copy / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["timesteps"] == 512 and len(rows) == 4
    assert len(card2["commands"]) == 2
    with pytest.raises(NdpError, match="holds a 'pick' expert"):
        train_expert("throw", copy, PPOConfig(steps=1024, eval_episodes=0), resume=True,
                     progress=False)


def test_load_act_shapes_and_evaluate(tiny_expert) -> None:
    out, _ = tiny_expert
    expert = load_expert(out)
    assert expert.task == "pick" and expert.card["task"] == "pick"
    obs = np.zeros(TASK_SPECS["pick"].obs_dim, np.float32)
    a = expert.act(obs)
    assert a.shape == (7,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    batch = expert.act(np.stack([obs, obs + 0.1, obs - 0.1]))
    assert batch.shape == (3, 7)
    np.testing.assert_allclose(batch[0], a, atol=1e-6)
    with pytest.raises(NdpError, match="expects observations"):
        expert.act(np.zeros(5))
    result = evaluate_expert(expert, "pick", episodes=2, seed=0)
    per_episode = result["per_episode"]
    assert result["episodes"] == 2 and [e["seed"] for e in per_episode] == [0, 1]
    assert all(e["steps"] == TASK_SPECS["pick"].max_steps for e in per_episode)  # no early end
    assert result["success_rate"] == sum(e["success"] for e in per_episode) / 2
    assert result["mean_return"] == pytest.approx(np.mean([e["return"] for e in per_episode]))
    assert np.isfinite(result["mean_return"])
    # an episode depends on its seed only: again, or alone, it gives the same result
    assert evaluate_expert(expert, "pick", episodes=2, seed=0)["per_episode"] == per_episode
    assert evaluate_expert(expert, "pick", episodes=1, seed=1)["per_episode"] == per_episode[1:]


def test_errors(tiny_expert, tmp_path) -> None:
    out, _ = tiny_expert
    with pytest.raises(NdpError, match="unknown task"):
        load_expert(out, task="juggle")
    with pytest.raises(NdpError, match="no expert folder"):
        load_expert(tmp_path / "nowhere")
    with pytest.raises(NdpError, match="'pick', but 'throw' was requested"):
        load_expert(out, task="throw")
    with pytest.raises(NdpError, match="not 'throw'"):
        evaluate_expert(load_expert(out), "throw", episodes=1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(NdpError, match="missing model.zip"):
        load_expert(tmp_path / "empty")
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(NdpError, match="corrupt expert"):
        load_expert(bad)
    with pytest.raises(NdpError, match="cannot resume"):
        train_expert("pick", tmp_path / "none", PPOConfig(steps=10), resume=True,
                     progress=False)
    with pytest.raises(NdpError, match="unknown task"):
        train_expert("juggle", tmp_path / "x", PPOConfig(steps=10), progress=False)


def test_cli(tiny_expert, capsys, tmp_path) -> None:
    out, _ = tiny_expert
    assert (out / "training.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = _parser()
    png = tmp_path / "curves.png"
    args = p.parse_args(["expert", "plot", "--task", "throw", "--out", str(png)])
    assert args.run(args) == 0 and png.read_bytes()[:4] == b"\x89PNG"
    args = p.parse_args(["expert", "plot", "--task", "throw", "--expert", str(out)])
    with pytest.raises(NdpError, match="'pick', but 'throw' was requested"):
        args.run(args)
    args = p.parse_args(["expert", "eval", "--task", "pick", "--expert", str(out),
                         "--episodes", "1", "--seed", "3"])
    assert args.run(args) == 0
    assert "success rate" in capsys.readouterr().out
    args = p.parse_args(["expert", "eval", "--task", "juggle"])
    with pytest.raises(NdpError, match="unknown task"):
        args.run(args)
    args = p.parse_args(["expert", "train", "--task", "pick", "--out", str(out)])
    with pytest.raises(NdpError, match="already exists"):
        args.run(args)
    args = p.parse_args(["expert", "train", "--task", "pick", "--out", str(out), "--overwrite",
                         "--warm-rounds", "0"])
    with pytest.raises(NdpError, match="warm_rounds"):
        args.run(args)
    assert (out / "model.zip").is_file()  # bad arguments remove nothing


@pytest.mark.parametrize("task", SHIPPED)
def test_shipped_expert_loads_with_card(task: str) -> None:
    expert = load_expert(task)
    card = expert.card
    assert card["task"] == task and expert.task == task
    for key in ("command", "seed", "steps", "warm_start", "wall_time_s", "evaluation"):
        assert key in card, key
    ev = card["evaluation"]
    assert ev["episodes"] == 100 and ev["seed"] == 10_000
    # docs/table1.md: the shipped experts succeed at 0.91-1.00 on their card's 100 episodes
    assert 0.9 <= ev["success_rate"] <= 1.0 and np.isfinite(ev["mean_return"])
    assert round(ev["success_rate"] * 100) == pytest.approx(ev["success_rate"] * 100)
    for name in ("model.zip", "vecnormalize.pkl", "card.json"):
        assert (SHIPPED_DIR / task / name).stat().st_size < 1_000_000
    a = expert.act(np.zeros(TASK_SPECS[task].obs_dim, np.float32))
    assert a.shape == (TASK_SPECS[task].act_dim,)


@pytest.mark.skipif("pick" not in SHIPPED, reason="no shipped pick expert")
def test_shipped_pick_expert_succeeds() -> None:
    expert = load_expert("pick")
    result = evaluate_expert(expert, "pick", episodes=3, seed=10_000)
    if expert.card["evaluation"]["success_rate"] >= 0.9:
        assert result["success_rate"] >= 2 / 3


@pytest.mark.slow
def test_a_failed_overwrite_puts_the_previous_expert_back(tiny_expert, tmp_path, monkeypatch):
    import shutil

    import ndp_il.experts.training as ppo

    out, _ = tiny_expert
    copy = tmp_path / "pick"
    shutil.copytree(out, copy)
    before = {p.relative_to(copy): p.read_bytes() for p in copy.rglob("*") if p.is_file()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ppo, "plot_training", interrupted)  # the last step of a run
    with pytest.raises(KeyboardInterrupt):
        train_expert("pick", copy, PPOConfig(steps=128, seed=3, n_envs=1, n_steps=128,
                                             warm_start="none", eval_episodes=0),
                     overwrite=True, progress=False)
    after = {p.relative_to(copy): p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pick"]  # no temporary left
    monkeypatch.undo()
    card = train_expert("pick", copy, PPOConfig(steps=128, seed=3, n_envs=1, n_steps=128,
                                                warm_start="none", eval_episodes=0),
                        overwrite=True, progress=False)
    assert card["steps"] == 128 and sorted(p.name for p in tmp_path.iterdir()) == ["pick"]
