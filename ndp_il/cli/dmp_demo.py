"""``ndp-il dmp-demo``: random DMPs (w, g) rolled out through the layer, drawn to a PNG."""

from __future__ import annotations

import argparse

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    int_in,
)
from ndp_il.core.atomic import FILE, OutputSpec

# names the parser offers without importing torch (a test checks them against ndp_il.dmp)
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
