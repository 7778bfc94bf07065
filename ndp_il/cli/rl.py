"""``ndp-il rl train``: NDP, PPO-multi or PPO trained from scratch with SB3's PPO.

Notation: ``s`` observation, ``a`` action, ``k`` control steps per plan (chunk), ``j`` the
sub-step index, success = the task's rule. A thin command over :func:`ndp_il.rl.training.train_rl`
(see docs/rl.md); registered in :mod:`ndp_il.cli` as ``COMMANDS["rl"] = (add_rl, run_rl)``.
Declaring it imports no torch.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from ndp_il.cli.args import add_output, add_seed, announce, int_in
from ndp_il.core.atomic import FOLDER, OutputSpec
from ndp_il.envs.registry import task_names

ALGO_NAMES = ("ndp", "ppo-multi", "ppo")
"""The ``--algo`` choices (:data:`ndp_il.rl.settings.ALGOS`, without importing torch)."""
DEVICE_NAMES = ("cpu", "cuda", "auto")
"""The ``--device`` choices."""
HIDDEN_INTS = ("n_steps", "batch_size", "n_epochs", "checkpoint_every")
"""Test-size options (not shown in --help): SB3's rollout, minibatch, epochs, checkpoints."""


def add_rl(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il rl`` with its ``train`` action.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers``.

    Returns:
        The ``rl`` parser (callers set ``run`` on it).
    """
    p = subparsers.add_parser("rl", help="reinforcement learning: NDP vs PPO-multi vs PPO",
                              description="The paper's PPO experiments (docs/rl.md).")
    actions = p.add_subparsers(dest="rl_action", metavar="{train}")
    actions.required = True
    t = actions.add_parser("train", help="train NDP, PPO-multi or PPO from scratch with PPO",
                           description="SB3 PPO with the paper's settings; each control step "
                                       "is one PPO sample, NDP and PPO-multi plan every --k "
                                       "steps. Checkpoints, metrics.csv and settings.json go "
                                       "to --out; --resume continues a stopped run.")
    t.add_argument("--task", required=True, choices=task_names(), metavar="TASK",
                   help=" | ".join(task_names()))
    t.add_argument("--algo", required=True, choices=ALGO_NAMES, help=" | ".join(ALGO_NAMES))
    t.add_argument("--steps", type=int_in(1), default=1_000_000,
                   help="environment (control) steps in total")
    add_seed(t)
    add_output(t, OutputSpec(FOLDER, resume="resume",
                             default="outputs/rl/{task}_{algo}_seed{seed}"), "run folder")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint (the same options)")
    t.add_argument("--k", type=int_in(1, 100), default=None,
                   help="control steps per plan (default 5; ppo: 1)")
    t.add_argument("--critic-heads", type=int_in(1, 100), default=None,
                   help="value heads: k (one per sub-step, default) or 1 (one shared value)")
    t.add_argument("--fresh-reward", action="store_true",
                   help="sub-step rewards read the live world, not the chunk-start one")
    t.add_argument("--eval-every", type=int_in(0), default=20_000,
                   help="validate the deterministic policy every N environment steps "
                        "(default 20000; 0: never) into eval.csv")
    t.add_argument("--eval-episodes", type=int_in(1, 100_000), default=20,
                   help="validation episodes (seeds 2000000 + i; default 20)")
    t.add_argument("--device", choices=DEVICE_NAMES, default="cpu", help="torch device")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    for name in HIDDEN_INTS:
        t.add_argument("--" + name.replace("_", "-"), type=int_in(1), default=None,
                       help=argparse.SUPPRESS)
    t.add_argument("--max-steps", type=int_in(1), default=None, help=argparse.SUPPRESS)
    return p


def run_rl(args: argparse.Namespace) -> int:
    """Run ``ndp-il rl train``.

    Args:
        args: Parsed arguments of :func:`add_rl`.

    Returns:
        The exit status (0).
    """
    announce(f"rl train {args.algo} {args.task}: loading Stable-Baselines3 and MuJoCo")
    from ndp_il.rl.training import train_rl

    options = {name: getattr(args, name) for name in HIDDEN_INTS
               if getattr(args, name) is not None}
    env_kwargs = {"max_steps": args.max_steps} if args.max_steps is not None else None
    result = train_rl(args.task, args.algo, args.steps, args.seed, Path(args.out),
                      resume=args.resume, overwrite=args.overwrite,
                      progress=not args.no_progress, command=shlex.join(["ndp-il", *args.argv]),
                      env_kwargs=env_kwargs, k=args.k, critic_heads=args.critic_heads,
                      fresh_reward=args.fresh_reward, device=args.device,
                      eval_every=args.eval_every, eval_episodes=args.eval_episodes, **options)
    row = result["metrics"]
    tail = (f": success {row['success_rate']}, mean return {row['mean_return']}, loss "
            f"{row.get('loss', '')}" if row else "")
    print(f"wrote {args.out} ({result['steps']} steps, {result['updates']} updates){tail}")
    return 0
