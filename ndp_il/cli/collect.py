"""``ndp-il collect``: expert demonstrations of a task into a LeRobot dataset."""

from __future__ import annotations

import argparse

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    int_in,
)
from ndp_il.core.atomic import FOLDER, OutputSpec
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import task_names


def add_collect(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il collect``."""
    p = subparsers.add_parser("collect", help="collect expert demonstrations into a dataset",
                              description="Roll out the shipped (or a given) PPO expert of a "
                                          "task and write a LeRobot v3.0 dataset.")
    p.add_argument("--task", required=True, help=" | ".join(task_names()))
    p.add_argument("--episodes", type=int_in(1), default=100,
                   help="episodes the dataset should hold (default 100)")
    add_output(p, OutputSpec(FOLDER, inputs=("expert",), resume="resume",
                             default="datasets/{task}"), "dataset folder")
    p.add_argument("--expert", default=None,
                   help="expert folder (default: the task's shipped expert, whatever folders "
                        "the current directory holds)")
    p.add_argument("--video", action="store_true", help="add a camera stream (default: off)")
    p.add_argument("--camera", default=None,
                   help="camera name for --video (default: the task's camera: corner for "
                        "Meta-World, side for pick, wide for throw)")
    p.add_argument("--image-format", choices=("video", "png"), default=None,
                   help="how --video stores the frames: video (default: AV1 MP4 files, a "
                        "LeRobot video feature) or png (lossless PNG frames in the parquet "
                        "files); a resumed collection keeps its own")
    p.add_argument("--only-success", action="store_true", default=None,
                   help="keep successful episodes only (default: keep every episode)")
    p.add_argument("--max-steps", type=int_in(1), default=None,
                   help="cap on steps per episode (default: the task's length)")
    p.add_argument("--stop-after-success", type=int_in(-1), default=None,
                   help="end an episode N steps after its first success (default: 10 for "
                        "Meta-World, off for Jaco; -1 = that default)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted collection (options not given are its own; "
                        "given ones must match)")
    add_seed(p, default=None, help_text="seed of attempt 0 (default 0, or the resumed "
                                        "collection's)")
    return p


def run_collect(args: argparse.Namespace) -> int:
    """Run ``ndp-il collect``."""
    from pathlib import Path

    from ndp_il.envs.registry import task_spec

    task_spec(args.task)  # the registry's names are light (gymnasium loads with an env)
    if args.resume and not (Path(args.out) / "meta" / "info.json").is_file():
        raise NdpError(f"cannot resume: {args.out} is not a valid dataset (meta/info.json is "
                       f"missing)")
    announce(f"collect {args.task}: loading the expert and MuJoCo")
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    # a task name is the shipped expert; only --expert names a folder (a folder called
    # like the task in the current directory is not taken for one)
    expert = load_expert(Path(args.expert) if args.expert else args.task)
    if expert.task != args.task:
        raise NdpError(f"expert {args.expert} is for task {expert.task!r}, not {args.task!r}")
    summary = collect(args.task, args.out, args.episodes, expert.act,
                      seed=args.seed, video=args.video, camera=args.camera,
                      image_format=args.image_format, only_success=args.only_success,
                      max_steps=args.max_steps,
                      stop_after_success=args.stop_after_success, resume=args.resume,
                      overwrite=args.overwrite, policy_name=str(args.expert or "shipped"))
    new = (f"; this run: {summary['new_episodes']} episodes from {summary['new_attempts']} "
           f"attempts" if args.resume and "new_episodes" in summary else "")
    print(f"{args.task}: {summary['episodes']} episodes ({summary['frames']} frames) from "
          f"{summary['attempts']} attempts, success rate {summary['success_rate']:.2f}, "
          f"{summary['steps_per_s']:.0f} steps/s{new}")
    return 0
