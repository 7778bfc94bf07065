"""``ndp-il synth-digits``: a digit-writing LeRobot dataset (images and the pen paths y)."""

from __future__ import annotations

import argparse

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    float_in,
    int_in,
)
from ndp_il.core.atomic import FOLDER, OutputSpec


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
