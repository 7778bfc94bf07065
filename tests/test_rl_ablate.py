"""``rl ablate``: one varied option per run; the NDP's goal-only and learned-alpha modes."""

import pytest
import torch

from ndp_il.cli import main
from ndp_il.studies.rl_compare import DIMENSIONS, plan_ablation


def test_the_planner_varies_one_option_per_run_and_shares_the_default():
    runs = plan_ablation(["throw", "push"], list(DIMENSIONS), [0, 1])
    assert len({(r.task, r.name) for r in runs}) == len(runs)
    defaults = [r for r in runs if r.group == "default"]
    assert len(defaults) == 4 and all(r.options == () for r in defaults)
    for run in runs:
        if run.group != "default":
            assert len(run.options) == 2 and len(run.dimensions) == 1
    push_n = {r.options[1] for r in runs if r.task == "push" and r.dimensions == ("n_basis",)}
    throw_n = {r.options[1] for r in runs if r.task == "throw" and r.dimensions == ("n_basis",)}
    assert push_n == {"2", "10", "15", "20"}  # 6 is Push's default: the default run
    assert throw_n == {"2", "6", "10", "15", "20"}
    assert {r.group for r in runs if r.dimensions == ("goal_only",)} == {"goal_only"}


def test_dry_run_lists_one_varied_option_per_run_and_writes_nothing(tmp_path, capsys):
    grid = tmp_path / "grid"
    assert main(["rl", "ablate", "--grid", str(grid), "--tasks", "throw", "--seeds", "0",
                 "--vary", "m", "learned_alpha", "critic_heads", "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == "6 runs"
    assert lines[0] == "throw/ndp-seed0: (the default NDP)"
    assert "throw/ndp-learned_alpha-seed0: --dmp-mode learned_alpha" in lines
    assert "throw/ndp-critic_heads1-seed0: --critic-heads 1" in lines
    assert all(line.count("--") == 1 for line in lines[1:-1])
    assert not grid.exists()


@pytest.mark.parametrize("mode", ["only_g", "learned_alpha"])
def test_the_dmp_modes_train_and_shape_the_head(tmp_path, mode):
    from stable_baselines3 import PPO

    from ndp_il.rl.training import train_rl

    train_rl("throw", "ndp", 64, 0, tmp_path / "run", progress=False, n_steps=64,
             batch_size=32, n_epochs=2, eval_every=0, dmp_mode=mode)
    policy = PPO.load(tmp_path / "run" / "checkpoint" / "model.zip").policy
    dim, n_basis = policy.dmp_state.dim, 5
    assert policy.action_net.out_features == (dim if mode == "only_g" else dim * (1 + n_basis))
    if mode == "learned_alpha":  # a parameter, moved by PPO from the task's alpha_z
        assert isinstance(policy.alpha_z, torch.nn.Parameter)
        assert policy.alpha_z.item() != 5.0
    else:
        assert not hasattr(policy, "alpha_z")


def test_dmp_modes_are_refused_for_algorithms_without_a_dmp(tmp_path, capsys):
    assert main(["rl", "train", "--task", "throw", "--algo", "ppo-multi", "--dmp-mode",
                 "only_g", "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "NDP option" in err and not (tmp_path / "run").exists()
