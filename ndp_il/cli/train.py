"""``ndp-il train``: behaviour cloning of a registered model on a digit or robot dataset."""

from __future__ import annotations

import argparse
import json

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    float_in,
    int_in,
)
from ndp_il.core.atomic import FOLDER, OutputSpec
from ndp_il.core.errors import NdpError
from ndp_il.models.registry import check_model_name, model_names

MODEL_NAMES = tuple(model_names())  # the registry's declared names, read without torch
DEFAULT_DATASET = "datasets/digits"


def add_train(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il train``."""
    from ndp_il.training.config import PREVIOUS_ACTIONS, TrainConfig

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
                   help=f"digit or robot dataset folder (default {DEFAULT_DATASET}, or the "
                        f"resumed run's)")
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
    p.add_argument("--mixed-precision", choices=("no", "bf16", "fp16"), default=None,
                   help="accelerate's autocast: bf16 on CUDA or CPU, fp16 on CUDA (default "
                        "no). Data-parallel on several processes: accelerate launch "
                        "--num_processes N -m ndp_il.cli train ... (docs/scaling.md)")
    p.add_argument("--previous-actions", choices=PREVIOUS_ACTIONS, default=None,
                   help="robots: the previous actions a per-step sample conditions on where "
                        "the dataset records executed ones beside the labels (DART, DAgger): "
                        "as executed, or the labels of the frames before (default executed)")
    p.add_argument("--camera", default=None,
                   help="robots: the camera an image policy reads, e.g. top or "
                        "observation.images.top (default: the dataset's only camera)")
    p.add_argument("--model-config", default=None,
                   help='model options as JSON or key=value pairs, e.g. \'{"n_basis": 20}\' '
                        'or y=action,k=5 (robots: y=task|action|auto, the DMP state: '
                        'docs/lerobot.md)')
    p.add_argument("--processes", type=int_in(1, 1024), default=1,
                   help="data-parallel ranks this command starts itself, after checking the "
                        "inputs once (gloo on the CPU; with --device cuda one GPU each); an "
                        "error is one line (default 1)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    add_seed(p, default=None, help_text="random seed (default 0, or the resumed run's)")
    return p


def _json_option(text: str | None, name: str) -> dict | None:
    """A JSON object, or ``key=value[,key=value]`` (each value read as JSON, else a string)."""
    if text is None:
        return None
    if not text.lstrip().startswith("{") and "=" in text:
        value = {}
        for item in text.split(","):
            key, sep, raw = item.partition("=")
            if not sep or not key.strip():
                raise NdpError(f"{name}: {item!r} is not key=value")
            try:
                value[key.strip()] = json.loads(raw)
            except json.JSONDecodeError:
                value[key.strip()] = raw.strip()
        return value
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

    check_model_name(args.model)
    saved = peek_checkpoint(args.out) if args.resume else None
    if args.dataset is None:
        args.dataset = (str(trained_dataset(saved, args.out, same_content=False))
                        if saved is not None else DEFAULT_DATASET)
    peek_dataset(args.dataset)
    from ndp_il.core.processes import launched_by_ndp_il, process_count

    if not launched_by_ndp_il():  # its launcher said so already
        announce(f"train {args.model}: loading torch and the dataset {args.dataset}")
    from ndp_il.training.checkpoint import read_checkpoint_config
    from ndp_il.training.config import TrainConfig, resume_config
    from ndp_il.training.loop import train

    given = {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr,
             "lr_schedule": args.lr_schedule, "validation_fraction": args.validation_fraction,
             "train_limit": args.train_limit,
             "eval_every": args.eval_every, "seed": args.seed, "device": args.device,
             "mixed_precision": args.mixed_precision,
             "previous_actions": args.previous_actions, "camera": args.camera}
    if saved is not None:
        config = resume_config(saved, given)
    else:
        config = TrainConfig.from_dict({k: v for k, v in given.items() if v is not None})
    model_config = _json_option(args.model_config, "--model-config")
    if args.processes > 1 and process_count() == 1:  # the launcher: check, then start ranks
        from ndp_il.core.launch import run_ranks
        from ndp_il.training.loop import check_train

        check_train(args.model, args.dataset, args.out, config, model_config,
                    resume=args.resume, overwrite=args.overwrite)
        return run_ranks(args.argv, args.processes)
    if args.processes > 1 and args.processes != process_count():
        raise NdpError(f"--processes {args.processes} contradicts the launch this runs in "
                       f"({process_count()} processes); give one or the other")
    metrics = train(args.model, args.dataset, args.out, config, model_config,
                    resume=args.resume, overwrite=args.overwrite)
    last = metrics[-1] if metrics else {}
    held_out = (f"test {last['test_px2']:.3f} px^2" if "test_px2" in last else
                f"validation {last['valid_px2']:.3f} px^2" if "valid_px2" in last else
                f"validation loss {last['val_loss']:.4g}" if "val_loss" in last else
                "no held-out data")
    from ndp_il.core.processes import is_main_process

    if not is_main_process():  # rank 0 wrote the checkpoint and reports it
        return 0
    parameters = read_checkpoint_config(args.out).get("parameters")
    print(f"{args.model}: epoch {last.get('epoch')}, train loss {last.get('train_loss'):.4g}, "
          f"{held_out}; {parameters} parameters; checkpoint {args.out}")
    return 0
