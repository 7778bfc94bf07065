"""``ndp-il collect``: expert demonstrations of a task into a LeRobot dataset.

``--workers W`` rolls the episodes out in ``W`` processes (the dataset is the same for any
``W``); ``--shard I/N`` collects shard ``I`` of ``N`` of ``--episodes`` in its own seed block
(:mod:`ndp_il.collection.shards`), for ``ndp-il dataset merge`` to join.
"""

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
                                          "task and write a LeRobot v3.0 dataset.",
                              epilog=SHARD_RULE)
    p.add_argument("--task", required=True, help=" | ".join(task_names()))
    p.add_argument("--episodes", type=int_in(1), default=None,
                   help="episodes the dataset should hold, with --shard all shards together "
                        "(default 100; a resumed collection's own)")
    add_output(p, OutputSpec(FOLDER, inputs=("expert",), resume="resume",
                             default="datasets/{task}"), "dataset folder")
    p.add_argument("--expert", default=None,
                   help="expert folder, or an `ndp-il rl train` run folder (its deterministic "
                        "policy) (default: the task's shipped expert, whatever folders the "
                        "current directory holds)")
    p.add_argument("--video", action="store_true", default=None,
                   help="add a camera stream (default: off; a resumed collection keeps its "
                        "own, with its camera and image format)")
    p.add_argument("--camera", default=None,
                   help="camera name for --video (default: the task's camera: corner for "
                        "Meta-World, side for pick, wide for throw)")
    p.add_argument("--image-format", choices=("video", "png"), default=None,
                   help="how --video stores the frames: video (default: AV1 MP4 files, a "
                        "LeRobot video feature) or png (lossless PNG frames in the parquet "
                        "files); a resumed collection keeps its own")
    p.add_argument("--only-success", action="store_true", default=None,
                   help="keep successful episodes only (default: keep every episode)")
    p.add_argument("--max-attempts", type=int_in(1), default=None,
                   help="with --only-success: give up after N attempts in all (default: 20 "
                        "per episode; a shard keeps to its seed block)")
    p.add_argument("--max-steps", type=int_in(1), default=None,
                   help="cap on steps per episode (default: the task's length)")
    p.add_argument("--stop-after-success", type=int_in(-1), default=None,
                   help="end an episode N steps after its first success (default: 10 for "
                        "Meta-World, off for Jaco; -1 = that default)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted collection (options not given are its own; "
                        "given ones must match)")
    p.add_argument("--workers", type=int_in(1, 256), default=1,
                   help="processes rolling out episodes (default 1); the dataset is the same "
                        "for any number")
    p.add_argument("--shard", default=None, metavar="I/N",
                   help="collect shard I of N (from 0) of --episodes, in its own seed block "
                        "(see below); merge the shards with `ndp-il dataset merge`")
    p.add_argument("--action-noise", default=None, metavar="S[,S...]",
                   help="DART: execute the expert's action plus Gaussian noise of scale S "
                        "(one, or one per action entry, in the action's units, from 0 to 1; "
                        "clipped to [-1, 1] as the env clips) and record the clean action as "
                        "the label (executed_action keeps the noisy one); default 0, or the "
                        "resumed collection's")
    add_seed(p, default=None, help_text="seed of attempt 0 (default 0, or the resumed "
                                        "collection's); with --shard the base seed S")
    return p


SHARD_RULE = ("--shard I/N of --episodes E from --seed S: shard I holds episodes "
              "floor(I*E/N) .. floor((I+1)*E/N)-1 and owns the seeds S + f*floor(I*E/N) .. "
              "S + f*floor((I+1)*E/N) - 1, attempt a resetting with the block's first seed + "
              "a; f = 1, or 20 with --only-success (the attempts it may make per episode). "
              "Without --only-success the merged shards equal `collect --episodes E --seed S`.")


def run_collect(args: argparse.Namespace) -> int:
    """Run ``ndp-il collect``."""
    from pathlib import Path

    from ndp_il.envs.registry import task_spec

    spec = task_spec(args.task)  # the registry's names are light (gymnasium loads with an env)
    noise = None
    if args.action_noise is not None:
        from ndp_il.collection.collect import check_action_noise

        try:
            noise = [float(v) for v in str(args.action_noise).split(",")]
        except ValueError:
            raise NdpError(f"--action-noise must be numbers separated by commas, got "
                           f"{args.action_noise!r}") from None
        check_action_noise(noise, spec.act_dim)
    if args.shard is not None:
        from ndp_il.collection.shards import parse_shard

        parse_shard(args.shard)  # a bad value before anything loads
    if args.resume and not (Path(args.out) / "meta" / "info.json").is_file():
        raise NdpError(f"cannot resume: {args.out} is not a valid dataset (meta/info.json is "
                       f"missing)")
    announce(f"collect {args.task}: loading the expert and MuJoCo")
    from ndp_il.collection.collect import collect
    from ndp_il.collection.sources import ExpertSource
    from ndp_il.experts import load_expert
    from ndp_il.rl.acting import RLSource, is_rl_run

    if args.expert and is_rl_run(args.expert):  # an rl train run: its deterministic policy
        source = RLSource(str(args.expert), args.task)
        source.check()  # loads it here once; refuses a run on another task
    else:
        # a task name is the shipped expert; only --expert names a folder (a folder called
        # like the task in the current directory is not taken for one)
        expert = load_expert(Path(args.expert) if args.expert else args.task)
        if expert.task != args.task:
            raise NdpError(f"expert {args.expert} is for task {expert.task!r}, not "
                           f"{args.task!r}")
        source = ExpertSource(args.task, str(args.expert) if args.expert else None)
        source.remember(expert)  # this process uses the one loaded (workers load their own)
    summary = collect(args.task, args.out, args.episodes, source,
                      seed=args.seed, video=args.video, camera=args.camera,
                      image_format=args.image_format, only_success=args.only_success,
                      max_steps=args.max_steps,
                      stop_after_success=args.stop_after_success, resume=args.resume,
                      overwrite=args.overwrite, policy_name=str(args.expert or "shipped"),
                      workers=args.workers, shard=args.shard, action_noise=noise,
                      max_attempts=args.max_attempts)
    new = (f"; this run: {summary['new_episodes']} episodes from {summary['new_attempts']} "
           f"attempts" if args.resume and "new_episodes" in summary else "")
    shard = f" (shard {summary['shard']}, seeds from {summary['first_seed']})" \
        if summary.get("shard") else ""
    print(f"{args.task}: {summary['episodes']} episodes ({summary['frames']} frames) from "
          f"{summary['attempts']} attempts{shard}, success rate "
          f"{summary['success_rate']:.2f}, {summary['steps_per_s']:.0f} steps/s{new}")
    return 0
