"""The ``ndp-il`` command line: thin subcommands over library calls.

Each subcommand is a function ``run_<name>(args)`` plus an ``add_<name>(subparsers)`` that
declares its options; :data:`COMMANDS` lists them. Errors in the user's input surface as
:class:`ndp_il.core.errors.NdpError` (or ``ValueError``/``FileNotFoundError`` from the library) and
become one line on stderr and exit status 2; set ``NDP_IL_DEBUG=1`` to see the traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import signal
import sys
import threading
from collections.abc import Callable

from ndp_il import __version__
from ndp_il.cli.args import (
    Parser,
    add_output,
    add_seed,
    announce,
    float_in,
    guard_output,
    int_in,
    iter_parsers,
    print_stdout_closed,
)
from ndp_il.core.atomic import FILE, FOLDER, OutputSpec, lock_output
from ndp_il.core.errors import NdpError

EXIT_USER_ERROR = 2
# names the parser offers without importing torch (tests check them against the registries)
MODEL_NAMES = ("ndp", "cnn", "cnn-dmp", "mlp")
KERNEL_NAMES = ("gaussian", "linear", "multiquadric", "inverse_quadric", "inverse_multiquadric")
# dmp-demo draws every path: beyond these the picture is unreadable and the memory large
DEMO_MAX_DMPS, DEMO_MAX_STEPS, DEMO_MAX_BASIS = 100, 20_000, 1_000


def add_dmp_demo(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il dmp-demo``."""
    p = subparsers.add_parser("dmp-demo", help="plot rollouts of random DMPs to a PNG",
                              description="Roll out random (w, g) through the DMP layer and "
                                          "plot the paths, basis functions and forcing term.")
    add_output(p, OutputSpec(FILE, default="outputs/dmp_demo.png"), "PNG to write")
    p.add_argument("--num", type=int_in(1, DEMO_MAX_DMPS), default=6,
                   help=f"number of random DMPs (1..{DEMO_MAX_DMPS})")
    p.add_argument("--n-basis", type=int_in(1, DEMO_MAX_BASIS), default=30,
                   help=f"basis functions N (1..{DEMO_MAX_BASIS})")
    p.add_argument("--n-steps", type=int_in(1, DEMO_MAX_STEPS), default=300,
                   help=f"Euler steps T (1..{DEMO_MAX_STEPS})")
    p.add_argument("--kernel", default="gaussian", choices=KERNEL_NAMES)
    add_seed(p)
    return p


def run_dmp_demo(args: argparse.Namespace) -> int:
    """Run ``ndp-il dmp-demo``."""
    announce(f"dmp-demo: {args.num} random DMPs -> {args.out} (loading torch)")
    from ndp_il.studies.dmp_demo import plot_dmp_demo

    out = plot_dmp_demo(args.out, n=args.num, n_basis=args.n_basis, n_steps=args.n_steps,
                        kernel=args.kernel, seed=args.seed, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


def add_synth_digits(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il synth-digits``."""
    p = subparsers.add_parser("synth-digits", help="synthesise a digit-writing LeRobot dataset",
                              description="Synthesise digit images with the pen trajectories "
                                          "that write them into a LeRobot v3.0 dataset.")
    p.add_argument("--num", type=int_in(1), default=12_000,
                   help="digits (default 12000; refused when the disk cannot hold them)")
    p.add_argument("--test-fraction", type=float_in(0.0, 0.99), default=1 / 6,
                   help="share held out as the test split (default 1/6: 10000 + 2000)")
    style = p.add_argument_group("style (defaults: the training distribution; shifted values "
                                 "write generalisation test sets)")
    style.add_argument("--rotation", type=float_in(0.0, 90.0), nargs=2, metavar=("MIN", "MAX"),
                       default=(0.0, 8.0), help="rotation magnitude range, degrees (0 8)")
    style.add_argument("--scale", type=float_in(0.0, 0.5), nargs=2, metavar=("MIN", "MAX"),
                       default=(0.0, 0.10), help="|scale - 1| range (0 0.1)")
    style.add_argument("--stroke-width", type=float_in(0.5, 8.0), default=2.6,
                       help="ink stroke width, px (2.6)")
    style.add_argument("--noise-std", type=float_in(0.0, 255.0), default=0.0,
                       help="Gaussian image noise std, 0..255 units (0)")
    add_output(p, OutputSpec(FOLDER, default="datasets/digits"), "dataset folder")
    add_seed(p)
    return p


def run_synth_digits(args: argparse.Namespace) -> int:
    """Run ``ndp-il synth-digits``."""
    announce(f"synth-digits: {args.num} digits -> {args.out} (loading lerobot)")
    from ndp_il.data.digit_dataset import write_digit_dataset
    from ndp_il.data.digits import DigitStyle

    style = DigitStyle(min_rotation_deg=args.rotation[0], max_rotation_deg=args.rotation[1],
                       min_scale=args.scale[0], max_scale=args.scale[1],
                       stroke_width_px=args.stroke_width, noise_std=args.noise_std)
    out = write_digit_dataset(args.out, num=args.num, seed=args.seed, style=style,
                              test_fraction=args.test_fraction, overwrite=args.overwrite)
    print(f"wrote {args.num} digits to {out}")
    return 0


def add_train(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il train``."""
    from ndp_il.training.config import TrainConfig

    d = TrainConfig()
    p = subparsers.add_parser("train", help="train a model by behaviour cloning",
                              description="Train by behaviour cloning: ndp | cnn | cnn-dmp on "
                                          "a digit dataset, mlp | ndp | cnn-dmp on a robot "
                                          "dataset from collect (the dataset's kind picks the "
                                          "model class). With "
                                          "--resume, options not given are the run's own; "
                                          "given ones must match it (except --epochs and "
                                          "--device).")
    p.add_argument("--model", required=True, help=f"one of {', '.join(MODEL_NAMES)}")
    p.add_argument("--dataset", default=None,
                   help="digit or robot dataset folder (default datasets/digits, or the "
                        "resumed run's)")
    add_output(p, OutputSpec(FOLDER, inputs=("dataset",), resume="resume",
                             default="checkpoints/{model}"), "checkpoint folder")
    p.add_argument("--epochs", type=int_in(1, 1_000_000), default=None,
                   help=f"epochs in total (default {d.epochs})")
    p.add_argument("--batch-size", type=int_in(1, 1_000_000), default=None,
                   help=f"default {d.batch_size}")
    p.add_argument("--lr", type=float_in(0.0, 10.0, low_open=True), default=None,
                   help=f"Adam step size (default {d.lr:g})")
    p.add_argument("--lr-schedule", choices=("constant", "cosine"), default=None,
                   help=f"step size over the epochs (default {d.lr_schedule})")
    p.add_argument("--validation-fraction", type=float_in(0.0, 0.5), default=None,
                   help="digits: hold out this last share of the training split as validation "
                        "(valid px^2) and leave the test split alone (default 0)")
    p.add_argument("--train-limit", type=int_in(0), default=None,
                   help="digits: train on the first N training digits only (default 0 = all)")
    p.add_argument("--eval-every", type=int_in(1), default=None,
                   help=f"epochs between evals (default {d.eval_every})")
    p.add_argument("--device", default=None, help="cpu or cuda (default cpu)")
    p.add_argument("--model-config", default=None,
                   help='JSON of model options, e.g. \'{"n_basis": 20}\'')
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    add_seed(p, default=None, help_text="random seed (default 0, or the resumed run's)")
    return p


def _json_option(text: str | None, name: str) -> dict | None:
    if text is None:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise NdpError(f"{name} is not valid JSON: {err}") from None
    if not isinstance(value, dict):
        raise NdpError(f"{name} must be a JSON object")
    return value


def run_train(args: argparse.Namespace) -> int:
    """Run ``ndp-il train``."""
    from ndp_il.core.inputs import peek_checkpoint, peek_dataset, trained_dataset

    if args.model not in MODEL_NAMES:
        raise NdpError(f"unknown model {args.model!r}; choose one of "
                       f"{', '.join(sorted(MODEL_NAMES))}")
    saved = peek_checkpoint(args.out) if args.resume else None
    if args.dataset is not None:
        peek_dataset(args.dataset)
    elif saved is not None:
        args.dataset = str(trained_dataset(saved, args.out, same_content=False))
    else:
        peek_dataset("datasets/digits")
    announce(f"train {args.model}: loading torch and the dataset "
             f"{args.dataset or 'datasets/digits'}")
    from ndp_il.models import model_class
    from ndp_il.training.checkpoint import read_checkpoint_config
    from ndp_il.training.config import TrainConfig, resume_config
    from ndp_il.training.loop import train

    model_class(args.model)
    given = {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr,
             "lr_schedule": args.lr_schedule, "validation_fraction": args.validation_fraction,
             "train_limit": args.train_limit,
             "eval_every": args.eval_every, "seed": args.seed, "device": args.device}
    dataset = args.dataset
    if args.resume:
        saved = read_checkpoint_config(args.out)
        config = resume_config(saved, given)
        dataset = dataset or saved.get("dataset")
    else:
        config = TrainConfig.from_dict({k: v for k, v in given.items() if v is not None})
    metrics = train(args.model, dataset or "datasets/digits", args.out, config,
                    _json_option(args.model_config, "--model-config"),
                    resume=args.resume, overwrite=args.overwrite)
    last = metrics[-1] if metrics else {}
    held_out = (f"test {last['test_px2']:.3f} px^2" if "test_px2" in last else
                f"validation {last['valid_px2']:.3f} px^2" if "valid_px2" in last else
                f"validation loss {last['val_loss']:.4g}" if "val_loss" in last else
                "no held-out data")
    parameters = read_checkpoint_config(args.out).get("parameters")
    print(f"{args.model}: epoch {last.get('epoch')}, train loss {last.get('train_loss'):.4g}, "
          f"{held_out}; {parameters} parameters; checkpoint {args.out}")
    return 0


ROBOT_EVAL_OPTIONS = {"task": "--task", "episodes": "--episodes", "workers": "--workers",
                      "video": "--video", "video_episodes": "--video-episodes",
                      "noise_scale": "--noise-scale", "stop_at_success": "--stop-at-success",
                      "seed": "--seed"}
DIGIT_EVAL_OPTIONS = {"dataset": "--dataset", "no_trace": "--no-trace",
                      "trace_limit": "--trace-limit"}
EVAL_DEFAULTS = {"episodes": 100, "video_episodes": 3, "noise_scale": 1.0, "trace_limit": 500}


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
                   help="digits: test digits traced (0 = all; default 500)")
    p.add_argument("--task", default=None, help="robots: the task (must be the checkpoint's)")
    p.add_argument("--episodes", type=int_in(1, 100_000), default=None,
                   help="robots: evaluation episodes (default 100)")
    p.add_argument("--workers", type=int_in(1, 256), default=None,
                   help="robots: parallel processes (default: the number of cores)")
    p.add_argument("--video", default=None,
                   help="robots: folder to write MP4s of the first --video-episodes episodes "
                        "(--overwrite replaces only a folder ndp-il wrote)")
    p.add_argument("--video-episodes", type=int_in(1, 1000), default=None,
                   help="robots: episodes recorded with --video (default 3)")
    p.add_argument("--noise-scale", type=float_in(0.0, 100.0), default=None,
                   help="robots: scale of the start-position noise (cube, bin, object and "
                        "goal ranges; default 1; 2: the robustness study's harder starts)")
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

    kind = peek_checkpoint(args.checkpoint)["kind"]
    _refuse_other_kind(args, kind)
    if args.dataset is not None:
        peek_dataset(args.dataset)
    announce(f"eval: loading the {kind} checkpoint {args.checkpoint}")
    from ndp_il.evaluation.digits import write_json
    from ndp_il.training.loop import resolve_device

    device = resolve_device(args.device)
    if kind == "robot":
        report = _eval_robot(args, str(device))
    else:
        report = _eval_digits(args, device)
    if args.out:
        write_json(args.out, report, overwrite=args.overwrite,
                   inputs=[args.checkpoint, args.dataset])
        print(f"wrote {args.out}")
    return 0


def _eval_robot(args: argparse.Namespace, device: str) -> dict:
    from pathlib import Path

    from ndp_il.core.atomic import atomic_output
    from ndp_il.evaluation.robots import DEFAULT_EVAL_SEED, evaluate_robot_checkpoint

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
        print(f"warning: {args.checkpoint} records no demonstration seeds (its dataset has no "
              f"episode_seed), so evaluation seeds {report['seed']}.."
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


def add_compare(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il compare``."""
    p = subparsers.add_parser("compare", help="Table 2 and Figure 4 for several checkpoints",
                              description="Evaluate checkpoints (several seeds per model allowed) "
                                          "and write a Table 2 style table and a Figure 4 PNG.")
    p.add_argument("--checkpoints", nargs="+", required=True, help="checkpoint folders")
    p.add_argument("--dataset", default=None, help="digit dataset (default: the training one)")
    add_output(p, OutputSpec(FOLDER, inputs=("checkpoints", "dataset"),
                             default="outputs/compare"), "folder for table.md, reports, PNG")
    p.add_argument("--trace-limit", type=int_in(0), default=500,
                   help="test digits traced per model (0 = all)")
    p.add_argument("--robot-limits", action="store_true",
                   help="trace with realistic servo torque limits (1.5 / 0.75 N m) and report "
                        "how often they saturate")
    add_seed(p)
    return p


def run_compare(args: argparse.Namespace) -> int:
    """Run ``ndp-il compare``."""
    from pathlib import Path

    from ndp_il.core.inputs import peek_checkpoint, peek_dataset

    seen: dict[str, str] = {}
    for checkpoint in args.checkpoints:
        if peek_checkpoint(checkpoint)["kind"] != "digits":
            raise NdpError(f"compare scores digit checkpoints; {checkpoint} is a robot policy "
                           f"(evaluate it with ndp-il eval, or a grid with ndp-il report)")
        real = os.path.realpath(checkpoint)
        if real in seen:
            raise NdpError(f"--checkpoints names {seen[real]} twice (as {checkpoint}): one run "
                           f"would count as two seeds")
        seen[real] = checkpoint
    if args.dataset is not None:
        peek_dataset(args.dataset)
    announce(f"compare: loading {len(args.checkpoints)} checkpoints")
    from ndp_il.core.atomic import atomic_output
    from ndp_il.evaluation.digits import (
        comparison_table,
        evaluate_checkpoint,
        figure_traced_digits,
        per_class_table,
        write_json,
    )

    out = Path(args.out)
    inputs = [*args.checkpoints, args.dataset]
    reports = [evaluate_checkpoint(c, args.dataset, trace_limit=args.trace_limit or None,
                                   robot_limits=args.robot_limits)
               for c in args.checkpoints]
    table = comparison_table(reports) + "\n\nPer-class test px^2:\n\n" + per_class_table(reports)
    first = {}
    for report in reports:
        first.setdefault(report["model"], report["checkpoint"])
    with atomic_output(out, overwrite=args.overwrite, kind=FOLDER, inputs=inputs) as tmp:
        tmp.mkdir()
        write_json(tmp / "reports.json", {"reports": reports})
        (tmp / "table.md").write_text(table + "\n")
        figure_traced_digits(first, args.dataset or reports[0]["dataset"],
                             tmp / "traced_digits.png")
    print(table)
    print(f"wrote {out / 'table.md'}, {out / 'reports.json'} and {out / 'traced_digits.png'}")
    return 0


def add_demo(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il demo``."""
    p = subparsers.add_parser("demo", help="the main job: digits end to end on a small default",
                              description="Synthesise digits, train NDP, CNN and CNN-DMP, "
                                          "evaluate (metric + MuJoCo tracing), print the table.")
    add_output(p, OutputSpec(FOLDER, default="outputs/demo"), "folder for everything it writes")
    p.add_argument("--num", type=int_in(20), default=2000, help="digits to synthesise")
    p.add_argument("--epochs", type=int_in(1, 1_000_000), default=15,
                   help="training epochs per model")
    p.add_argument("--device", default="cpu")
    add_seed(p)
    return p


def run_demo(args: argparse.Namespace) -> int:
    """Run ``ndp-il demo``."""
    announce(f"demo: digits end to end -> {args.out} (loading torch, lerobot and MuJoCo)")
    from ndp_il.studies.demo import run_digit_pipeline
    from ndp_il.training.loop import resolve_device

    resolve_device(args.device)
    table = run_digit_pipeline(args.out, num=args.num, epochs=args.epochs, seed=args.seed,
                               device=args.device, overwrite=args.overwrite)
    print(table)
    print(f"wrote {args.out}/table.md, reports.json, traced_digits.png")
    return 0


def add_dataset(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il dataset info|validate|plot|export|import``."""
    from ndp_il.cli.dataset import add_dataset as add

    return add(subparsers)


def run_dataset(args: argparse.Namespace) -> int:
    """Run ``ndp-il dataset ...``."""
    from ndp_il.cli.dataset import run_dataset as run

    return run(args)


def add_collect(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il collect``."""
    p = subparsers.add_parser("collect", help="collect expert demonstrations into a dataset",
                              description="Roll out the shipped (or a given) PPO expert of a "
                                          "task and write a LeRobot v3.0 dataset.")
    p.add_argument("--task", required=True, help="throw | pick | push | soccer | faucet")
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

    from ndp_il.cli.report import TASK_NAMES

    if args.task not in TASK_NAMES:  # the registry's names (a test keeps them equal)
        raise NdpError(f"unknown task {args.task!r}; choose from {', '.join(TASK_NAMES)}")
    if args.resume and not (Path(args.out) / "meta" / "info.json").is_file():
        raise NdpError(f"cannot resume: {args.out} is not a valid dataset (meta/info.json is "
                       f"missing)")
    announce(f"collect {args.task}: loading the expert and MuJoCo")
    from ndp_il.collection.collect import collect
    from ndp_il.envs.registry import task_spec

    task_spec(args.task)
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


def add_expert(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il expert train|eval``."""
    from ndp_il.cli.expert import add_expert as add

    return add(subparsers)


def run_expert(args: argparse.Namespace) -> int:
    """Run ``ndp-il expert ...``."""
    from ndp_il.cli.expert import run_expert as run

    return run(args)


def add_report(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il report``."""
    from ndp_il.cli.report import add_report as add

    return add(subparsers)


def run_report(args: argparse.Namespace) -> int:
    """Run ``ndp-il report``."""
    from ndp_il.cli.report import run_report as run

    return run(args)


COMMANDS: dict[str, tuple[Callable, Callable]] = {
    "demo": (add_demo, run_demo),
    "expert": (add_expert, run_expert),
    "collect": (add_collect, run_collect),
    "dataset": (add_dataset, run_dataset),
    "synth-digits": (add_synth_digits, run_synth_digits),
    "train": (add_train, run_train),
    "eval": (add_eval, run_eval),
    "compare": (add_compare, run_compare),
    "report": (add_report, run_report),
    "dmp-demo": (add_dmp_demo, run_dmp_demo),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one subparser per entry of :data:`COMMANDS`."""
    parser = Parser(
        prog="ndp-il",
        description="Neural Dynamic Policies for imitation learning (Bahl et al., 2020).",
    )
    parser.add_argument("--version", action="version", version=f"ndp-il {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name, (add, _run) in COMMANDS.items():
        add(subparsers).set_defaults(run=COMMANDS[name][1])
    for _path, leaf in iter_parsers(parser):
        state_defaults(leaf)
    return parser


def _shown(value) -> str:
    if isinstance(value, (list, tuple)):
        return " ".join(_shown(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def state_defaults(parser: argparse.ArgumentParser) -> None:
    """Append ``(default: X)`` to every option whose help does not state its default yet."""
    for action in parser._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS or action.required:
            continue
        if action.default is None or action.default is False or action.nargs == 0 \
                or action.default is argparse.SUPPRESS:
            continue
        text = action.help or ""
        if "default" not in text:
            action.help = f"{text} (default: {_shown(action.default)})".strip()


# OS errors a user's environment causes (a full disk, a read-only or missing path): one line
ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENAMETOOLONG,
                      errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EEXIST, errno.EDQUOT,
                      errno.EFBIG, errno.EIO, errno.ENOTEMPTY}


def _one_line(err: BaseException) -> str:
    text = str(err).strip()
    if isinstance(err, OSError) and err.strerror:
        text = f"{err.strerror}: {err.filename}" if err.filename else err.strerror
    return text.splitlines()[0] if text else type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ndp-il`` console script; returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
    except BrokenPipeError:
        return print_stdout_closed()
    except SystemExit as done:  # --help, --version, or a one-line argument error
        return done.code if isinstance(done.code, int) else 2
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if in_main_thread else None
    try:
        with contextlib.ExitStack() as held:
            if in_main_thread:  # a kill stops like Ctrl-C: outputs clean up, one line
                signal.signal(signal.SIGTERM, _stop_on_sigterm)
            for path, option in guard_output(args):
                held.enter_context(lock_output(path, option))
            status = int(args.run(args) or 0)
            sys.stdout.flush()
            return status
    except KeyboardInterrupt as stop:
        detail = f": {stop}" if str(stop) else ""
        print(f"ndp-il {args.command}: interrupted{detail}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return print_stdout_closed()
    except (NdpError, ValueError, OSError) as err:
        if os.environ.get("NDP_IL_DEBUG"):
            raise
        # an OSError with an errno outside the environment's is a bug: keep its traceback
        if isinstance(err, OSError) and err.errno is not None \
                and err.errno not in ENVIRONMENT_ERRNOS:
            raise
        print(f"ndp-il {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_USER_ERROR
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)


def _stop_on_sigterm(signum, frame) -> None:
    raise KeyboardInterrupt("stopped by SIGTERM")
