"""``ndp-il eval``: a digit checkpoint's px^2 and tracing, or a robot policy's rollouts.

A robot policy is a behaviour-cloning checkpoint, a LeRobot policy folder or an ``ndp-il rl
train`` run folder (:func:`ndp_il.evaluation.rl_runs.evaluate_rl_run`: its latest policy, the
Gaussian's mean).
"""

from __future__ import annotations

import argparse
import sys

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    float_in,
    int_in,
)
from ndp_il.core.atomic import FILE, FOLDER, OutputSpec
from ndp_il.core.errors import NdpError

ROBOT_EVAL_OPTIONS = {"task": "--task", "episodes": "--episodes", "workers": "--workers",
                      "video": "--video", "video_episodes": "--video-episodes",
                      "noise_scale": "--noise-scale", "stop_at_success": "--stop-at-success",
                      "seed": "--seed"}
DIGIT_EVAL_OPTIONS = {"dataset": "--dataset", "no_trace": "--no-trace",
                      "trace_limit": "--trace-limit"}
EVAL_DEFAULTS = {"episodes": 100, "video_episodes": 3, "noise_scale": 1.0, "trace_limit": 500}
"""The defaults of the kind-specific options (None in the parser, so that a given one shows)."""


def add_eval(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il eval``."""
    p = subparsers.add_parser("eval", help="evaluate a checkpoint (digits: px^2 + tracing; "
                                           "robots: rollout success)",
                              description="Digit checkpoints: the paper's px^2 metric overall "
                                          "and per class on train and test, and MuJoCo "
                                          "pen-robot tracing. Robot checkpoints: rollouts in "
                                          "MuJoCo on seeds disjoint from the demonstrations; "
                                          "success rate with a 95% Wilson interval, mean "
                                          "return, per-episode JSON, optional MP4s. Options "
                                          "of the other kind of checkpoint are refused.")
    p.add_argument("--checkpoint", required=True, help="checkpoint folder")
    p.add_argument("--dataset", default=None,
                   help="digits: dataset (default: the training one, found by its recorded "
                        "path and fingerprint)")
    add_output(p, OutputSpec(FILE, inputs=("checkpoint", "dataset"),
                             others=(("video", FOLDER),)),
               "write the report as JSON here")
    p.add_argument("--no-trace", action="store_true", help="digits: skip the MuJoCo rollouts")
    p.add_argument("--trace-limit", type=int_in(0), default=None,
                   help=f"digits: test digits traced (0 = all; default "
                        f"{EVAL_DEFAULTS['trace_limit']})")
    p.add_argument("--task", default=None,
                   help="robots: the task (must be the checkpoint's; required for a policy "
                        "trained on a dataset of no task, e.g. any LeRobot dataset)")
    p.add_argument("--episodes", type=int_in(1, 100_000), default=None,
                   help=f"robots: evaluation episodes (default {EVAL_DEFAULTS['episodes']})")
    p.add_argument("--workers", type=int_in(1, 256), default=None,
                   help="robots: parallel processes (default: the number of cores)")
    p.add_argument("--video", default=None,
                   help="robots: folder to write MP4s of the first --video-episodes episodes "
                        "(--overwrite replaces only a folder ndp-il wrote)")
    p.add_argument("--video-episodes", type=int_in(1, 1000), default=None,
                   help=f"robots: episodes recorded with --video (default "
                        f"{EVAL_DEFAULTS['video_episodes']})")
    p.add_argument("--noise-scale", type=float_in(0.0, 100.0), default=None,
                   help="robots: scale of the start-position noise (cube, bin, object and "
                        f"goal ranges; default {EVAL_DEFAULTS['noise_scale']:g}; 2: the robustness "
                        f"study's harder starts)")
    p.add_argument("--stop-at-success", action="store_true",
                   help="robots: end Meta-World episodes at their first success (the "
                        "success rate is unchanged; returns then stop there)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    add_seed(p, default=None, help_text="robots: seed of the first episode (default 1000000, "
                                        "disjoint from the demonstrations')")
    return p


def _refuse_other_kind(args: argparse.Namespace, kind: str) -> None:
    """Options meant for the other kind of checkpoint are refused, not ignored."""
    other = DIGIT_EVAL_OPTIONS if kind == "robot" else ROBOT_EVAL_OPTIONS
    given = [flag for dest, flag in other.items() if getattr(args, dest) not in (None, False)]
    if given:
        meant = "digit" if kind == "robot" else "robot"
        raise NdpError(f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for {meant} "
                       f"checkpoints; {args.checkpoint} is a {kind} checkpoint")
    for dest, value in EVAL_DEFAULTS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, value)


def run_eval(args: argparse.Namespace) -> int:
    """Run ``ndp-il eval``."""
    from ndp_il.core.inputs import peek_checkpoint, peek_dataset
    from ndp_il.lerobot.evaluate import lerobot_policy_config
    from ndp_il.rl.acting import is_rl_run

    lerobot_policy = lerobot_policy_config(args.checkpoint) is not None
    rl_run = not lerobot_policy and is_rl_run(args.checkpoint)
    kind = "robot" if lerobot_policy or rl_run else peek_checkpoint(args.checkpoint)["kind"]
    _refuse_other_kind(args, kind)
    if args.dataset is not None:
        peek_dataset(args.dataset)
    announce(f"eval: loading the {kind} checkpoint {args.checkpoint}")
    from ndp_il.evaluation.digits import write_json
    from ndp_il.training.loop import resolve_device

    device = resolve_device(args.device)
    if kind == "robot":
        report = _eval_robot(args, str(device), lerobot_policy, rl_run)
    else:
        report = _eval_digits(args, device)
    if args.out:
        from ndp_il.core.provenance import provenance

        report["provenance"] = provenance(args.argv)
        write_json(args.out, report, overwrite=args.overwrite,
                   inputs=[args.checkpoint, args.dataset])
        print(f"wrote {args.out}")
    return 0


def _eval_robot(args: argparse.Namespace, device: str, lerobot_policy: bool = False,
                rl_run: bool = False) -> dict:
    from pathlib import Path

    from ndp_il.core.atomic import atomic_output
    from ndp_il.evaluation.robots import DEFAULT_EVAL_SEED, evaluate_robot_checkpoint

    if lerobot_policy:  # a LeRobot pretrained_model folder (lerobot-train's checkpoint)
        from ndp_il.lerobot.evaluate import evaluate_lerobot_policy as evaluate_robot_checkpoint
    if rl_run:  # an ndp-il rl train run folder: its latest policy, deterministic
        from ndp_il.evaluation.rl_runs import evaluate_rl_run as evaluate_robot_checkpoint

    options = {"task": args.task, "episodes": args.episodes, "workers": args.workers,
               "device": device, "noise_scale": args.noise_scale,
               "stop_at_success": args.stop_at_success,
               "seed": DEFAULT_EVAL_SEED if args.seed is None else args.seed}
    if args.video is None:
        report = evaluate_robot_checkpoint(args.checkpoint, **options)
    else:
        video = Path(args.video)
        with atomic_output(video, overwrite=args.overwrite, kind=FOLDER,
                           inputs=[args.checkpoint]) as tmp:
            tmp.mkdir()
            report = evaluate_robot_checkpoint(args.checkpoint, video_dir=tmp,
                                               video_episodes=args.video_episodes, **options)
        report["video_dir"] = str(video)
    if not report.get("seed_overlap_checked", True):
        why = report.get("seed_overlap_note") or ("records no demonstration seeds (its "
                                                  "dataset has no episode_seed)")
        print(f"warning: {args.checkpoint} {why}, so evaluation seeds {report['seed']}.."
              f"{report['seed'] + report['episodes'] - 1} could not be checked against its "
              f"training starts", file=sys.stderr)
    low, high = report["success_ci95"]
    noise = f", noise scale {args.noise_scale:g}" if args.noise_scale != 1.0 else ""
    print(f"{report['model']} on {report['task']}: success {report['success_rate']:.3f} "
          f"(95% CI {low:.3f}-{high:.3f}) over {report['episodes']} episodes (seeds "
          f"{report['seed']}..{report['seed'] + report['episodes'] - 1}"
          f"{noise}), mean return "
          f"{report['mean_return']:.3f}; {report['episodes_per_minute']:.0f} episodes/min "
          f"with {report['workers']} workers")
    if args.video is not None:
        print(f"wrote {len(report['videos'])} MP4s to {args.video}")
    return report


def _eval_digits(args: argparse.Namespace, device) -> dict:
    from ndp_il.evaluation.digits import evaluate_checkpoint

    report = evaluate_checkpoint(args.checkpoint, args.dataset, trace=not args.no_trace,
                                 trace_limit=args.trace_limit or None, device=device,
                                 progress=True)
    for split in ("train", "test"):
        if split in report:
            classes = report[split]["per_class_px2"].items()
            per_class = ", ".join(f"{c}: {v:.2f}" for c, v in classes)
            print(f"{report['model']} {split}: {report[split]['px2']:.3f} px^2 "
                  f"(n={report[split]['samples']}; per class {per_class})")
    if "test_mujoco" in report:
        m = report["test_mujoco"]
        print(f"MuJoCo tracing of {m['traced']} test predictions: traced vs demonstration "
              f"{m['traced_vs_demo_px2']:.3f} px^2, lag {m['lag_ms']:.1f} ms")
    return report
