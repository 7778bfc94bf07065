"""``ndp-il expert train|eval``: train a PPO expert of a robot task, or measure one.

Notation: ``s`` observation, ``a`` action, ``R`` episode return, success = the task's
``is_success`` (Jaco: at the end of the episode; Meta-World: at any step). Registered in
:mod:`ndp_il.cli` as ``COMMANDS["expert"] = (add_expert, run_expert)``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ndp_il.cli.args import add_output, add_seed, announce, float_in, int_in
from ndp_il.core.atomic import FILE, FOLDER, OutputSpec
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import task_names


def _add_task_and_expert(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, help=" | ".join(task_names()))
    parser.add_argument("--expert", default=None,
                        help="expert folder (default: the shipped expert of --task)")


def add_expert(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il expert`` with its ``train`` and ``eval`` actions.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers``.

    Returns:
        The ``expert`` parser (callers set ``run`` on it).
    """
    p = subparsers.add_parser("expert", help="train or evaluate a PPO expert of a robot task",
                              description="PPO experts (stable-baselines3, the paper's settings) "
                                          f"of {', '.join(task_names())}.")
    actions = p.add_subparsers(dest="expert_action", metavar="{train,eval,plot}")
    actions.required = True
    t = actions.add_parser("train", help="train (or resume) a PPO expert",
                           description="Behaviour-clone the scripted controller (warm start), "
                                       "then fine-tune with PPO; checkpoints, metrics.jsonl "
                                       "and card.json go to --out.")
    t.add_argument("--task", required=True, help=" | ".join(task_names()))
    t.add_argument("--steps", type=int_in(1), default=1_000_000, help="PPO env steps in total")
    add_seed(t)
    add_output(t, OutputSpec(FOLDER, resume="resume", default="outputs/experts/{task}"),
               "expert folder")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    t.add_argument("--warm-start", default="scripted", choices=("scripted", "none"))
    t.add_argument("--n-envs", type=int_in(1, 64), default=2, help="parallel environments")
    t.add_argument("--warm-episodes", type=int_in(1), default=None,
                   help="scripted/DAgger episodes per warm-start round (default: the task's "
                        "warm_episodes; 40 Jaco, 20 Meta-World)")
    t.add_argument("--warm-rounds", type=int_in(0), default=4, help="warm-start (DAgger) rounds")
    t.add_argument("--warm-noise", type=float_in(0.0, 1.0), default=0.1,
                   help="action noise std of the scripted demos of round 0 (DART; at most 1, "
                        "as actions live in [-1, 1])")
    t.add_argument("--warm-epochs", type=int_in(1), default=30, help="BC epochs per round")
    t.add_argument("--warm-log-std", type=float_in(-20.0, 2.0), default=-2.5,
                   help="the actor's log std after the warm start (PPO's exploration noise)")
    t.add_argument("--critic-warmup", type=int_in(0), default=None,
                   help="first PPO steps that train the critic only (default 20480 after a "
                        "scripted warm start)")
    t.add_argument("--learning-rate", type=float_in(0.0, 1.0, low_open=True), default=None,
                   help="PPO Adam step size (default: the paper's 3e-4)")
    t.add_argument("--target-kl", type=float_in(0.0, low_open=True), default=None,
                   help="stop an update's epochs once the KL from the rollout policy exceeds "
                        "1.5x this (default: off, as the paper)")
    t.add_argument("--select-every", type=int_in(0), default=0,
                   help="validate the deterministic policy every N rollouts and keep the best "
                        "in OUT/best (default 0: off, the expert is the last policy)")
    t.add_argument("--select-episodes", type=int_in(1), default=50,
                   help="validation episodes per selection (seeds 50000 + i)")
    t.add_argument("--eval-episodes", type=int_in(0), default=100,
                   help="seeded evaluation episodes written to the card (0: skip)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    e = actions.add_parser("eval", help="success rate and mean return of an expert",
                           description="Run seeded episodes (episode i uses seed S + i) with "
                                       "the expert's deterministic action.")
    _add_task_and_expert(e)
    e.add_argument("--episodes", type=int_in(1), default=100)
    add_seed(e, default=10_000, help_text="seed of episode 0 (default 10000)")
    e.add_argument("--progress", action="store_true", help="show a progress bar")
    e.add_argument("--workers", type=int_in(1, 256), default=1,
                   help="parallel processes (the same per-episode results for any count)")
    e.add_argument("--noise-scale", type=float_in(0.0, 100.0), default=1.0,
                   help="scale of the start-position noise (2: the robustness study's harder "
                        "start distribution)")
    add_output(e, OutputSpec(FILE), "write the result (with its 95%% Wilson interval) as JSON")
    pl = actions.add_parser("plot", help="PNG of an expert's training curves",
                            description="Training and validation success and the return of "
                                        "an expert folder (metrics.jsonl, card.json).")
    _add_task_and_expert(pl)
    add_output(pl, OutputSpec(FILE, inputs=("expert",),
                              default="outputs/experts/{task}_training.png"), "PNG path")
    add_seed(pl, help_text="random seed (unused; every command takes one)")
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
    announce(f"expert {args.expert_action} {args.task}: loading Stable-Baselines3 and MuJoCo")
    if args.expert_action == "train":
        from ndp_il.experts.config import PPOConfig
        from ndp_il.experts.training import train_expert

        out = Path(args.out)
        names = ("steps", "seed", "n_envs", "warm_start", "warm_episodes", "warm_rounds",
                 "warm_noise", "warm_epochs", "warm_log_std", "critic_warmup", "learning_rate",
                 "target_kl", "select_every", "select_episodes", "eval_episodes")
        config = PPOConfig.from_dict({name: getattr(args, name) for name in names})
        card = train_expert(args.task, out, config, resume=args.resume,
                            overwrite=args.overwrite, progress=not args.no_progress)
        ev = card.get("evaluation")
        tail = (f": success {ev['success_rate']:.3f}, mean return {ev['mean_return']:.2f} over "
                f"{ev['episodes']} episodes" if ev else "")
        print(f"wrote {out} ({card['steps']} steps, {card['wall_time_s']:.0f} s){tail}")
        return 0
    if args.expert_action == "plot":
        from ndp_il.experts.card import load_expert
        from ndp_il.experts.plots import plot_training

        expert = load_expert(Path(args.expert) if args.expert else args.task, task=args.task)
        path = plot_training(expert.path, args.out, overwrite=args.overwrite)
        print(f"wrote {path}")
        return 0
    from ndp_il.evaluation.digits import write_json
    from ndp_il.evaluation.robots import wilson_interval
    from ndp_il.experts.card import evaluate_expert, load_expert

    if args.episodes < 1:
        raise NdpError(f"--episodes must be at least 1, got {args.episodes}")
    expert = load_expert(Path(args.expert) if args.expert else args.task, task=args.task)
    result = evaluate_expert(expert, args.task, episodes=args.episodes, seed=args.seed,
                             progress=args.progress, noise_scale=args.noise_scale,
                             workers=args.workers)
    successes = sum(e["success"] for e in result["per_episode"])
    result = {"model": "expert", "task": args.task, "expert": str(expert.path),
              "seed": args.seed, "success_ci95": list(wilson_interval(successes, args.episodes)),
              **result}
    noise = f", noise scale {args.noise_scale:g}" if args.noise_scale != 1.0 else ""
    print(f"{args.task}: success rate {result['success_rate']:.3f}, mean return "
          f"{result['mean_return']:.3f} over {result['episodes']} episodes "
          f"(seeds {args.seed}..{args.seed + args.episodes - 1}{noise}; expert {expert.path})")
    if args.out:
        write_json(args.out, result, overwrite=args.overwrite)
        print(f"wrote {args.out}")
    return 0
