"""``ndp-il expert train|eval``: train a PPO expert of a robot task, or measure one.

Notation: ``s`` observation, ``a`` action, ``R`` episode return, success = the task's
``is_success`` (Jaco: at the end of the episode; Meta-World: at any step). Registered in
:mod:`ndp_il.cli` as ``COMMANDS["expert"] = (add_expert, run_expert)``.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from ndp_il.errors import NdpError


def add_expert(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il expert`` with its ``train`` and ``eval`` actions.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers``.

    Returns:
        The ``expert`` parser (callers set ``run`` on it).
    """
    p = subparsers.add_parser("expert", help="train or evaluate a PPO expert of a robot task",
                              description="PPO experts (stable-baselines3, the paper's settings) "
                                          "of throw, pick, push, soccer and faucet.")
    actions = p.add_subparsers(dest="expert_action", metavar="{train,eval}")
    actions.required = True
    t = actions.add_parser("train", help="train (or resume) a PPO expert",
                           description="Behaviour-clone the scripted controller (warm start), "
                                       "then fine-tune with PPO; checkpoints, metrics.jsonl "
                                       "and card.json go to --out.")
    t.add_argument("--task", required=True, help="throw | pick | push | soccer | faucet")
    t.add_argument("--steps", type=int, default=1_000_000, help="PPO env steps in total")
    t.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    t.add_argument("--out", default=None, help="expert folder (default outputs/experts/TASK)")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    t.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    t.add_argument("--warm-start", default="scripted", choices=("scripted", "none"))
    t.add_argument("--n-envs", type=int, default=2, help="parallel environments")
    t.add_argument("--eval-episodes", type=int, default=100,
                   help="seeded evaluation episodes written to the card (0: skip)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    e = actions.add_parser("eval", help="success rate and mean return of an expert",
                           description="Run seeded episodes (episode i uses seed S + i) with "
                                       "the expert's deterministic action.")
    e.add_argument("--task", required=True, help="throw | pick | push | soccer | faucet")
    e.add_argument("--expert", default=None,
                   help="expert folder (default: the shipped expert of --task)")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=10_000, help="seed of episode 0")
    e.add_argument("--progress", action="store_true", help="show a progress bar")
    return p


def run_expert(args: argparse.Namespace) -> int:
    """Run ``ndp-il expert train`` or ``ndp-il expert eval``.

    Args:
        args: Parsed arguments of :func:`add_expert`.

    Returns:
        The exit status (0).

    Raises:
        NdpError: Unknown task, bad arguments, missing or mismatched expert folder.
    """
    from ndp_il.envs.registry import task_spec

    task_spec(args.task)
    if args.expert_action == "train":
        from ndp_il.experts.ppo import train_expert

        out = Path(args.out or f"outputs/experts/{args.task}")
        if args.steps < 0 or args.n_envs < 1:
            raise NdpError(f"need --steps >= 0 and --n-envs >= 1, got {args.steps}, "
                           f"{args.n_envs}")
        if out.exists() and any(out.iterdir()) and not (args.resume or args.overwrite):
            raise NdpError(f"output {out} already exists (pass --resume to continue it or "
                           f"--overwrite to replace it)")
        if args.overwrite and not args.resume and out.exists():
            import shutil

            shutil.rmtree(out)
        command = (f"ndp-il expert train --task {args.task} --steps {args.steps} "
                   f"--seed {args.seed} --n-envs {args.n_envs} --warm-start {args.warm_start} "
                   f"--out {shlex.quote(str(out))}" + (" --resume" if args.resume else ""))
        card = train_expert(args.task, out, steps=args.steps, seed=args.seed,
                            n_envs=args.n_envs, resume=args.resume,
                            warm_start=args.warm_start, progress=not args.no_progress,
                            eval_episodes=args.eval_episodes, command=command)
        ev = card.get("evaluation")
        tail = (f": success {ev['success_rate']:.3f}, mean return {ev['mean_return']:.2f} over "
                f"{ev['episodes']} episodes" if ev else "")
        print(f"wrote {out} ({card['steps']} steps, {card['wall_time_s']:.0f} s){tail}")
        return 0
    from ndp_il.experts.ppo import evaluate_expert, load_expert

    if args.episodes < 1:
        raise NdpError(f"--episodes must be at least 1, got {args.episodes}")
    expert = load_expert(args.expert if args.expert else args.task, task=args.task)
    result = evaluate_expert(expert, args.task, episodes=args.episodes, seed=args.seed,
                             progress=args.progress)
    print(f"{args.task}: success rate {result['success_rate']:.3f}, mean return "
          f"{result['mean_return']:.3f} over {result['episodes']} episodes "
          f"(seeds {args.seed}..{args.seed + args.episodes - 1}; expert {expert.path})")
    return 0
