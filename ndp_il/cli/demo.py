"""``ndp-il demo``: the main job, digits end to end on a small default."""

from __future__ import annotations

import argparse

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    int_in,
)
from ndp_il.core.atomic import FOLDER, OutputSpec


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
