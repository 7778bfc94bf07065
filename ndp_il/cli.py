"""The ``ndp-il`` command line: thin subcommands over library calls.

Each subcommand is a function ``run_<name>(args)`` plus an ``add_<name>(subparsers)`` that
declares its options; :data:`COMMANDS` lists them. Errors in the user's input surface as
:class:`ndp_il.errors.NdpError` (or ``ValueError``/``FileNotFoundError`` from the library) and
become one line on stderr and exit status 2; set ``NDP_IL_DEBUG=1`` to see the traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from ndp_il import __version__
from ndp_il.errors import NdpError

EXIT_USER_ERROR = 2


def add_seed(parser: argparse.ArgumentParser) -> None:
    """Add the ``--seed`` option every command takes."""
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")


def add_dmp_demo(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il dmp-demo``."""
    from ndp_il.dmp import KERNELS

    p = subparsers.add_parser("dmp-demo", help="plot rollouts of random DMPs to a PNG",
                              description="Roll out random (w, g) through the DMP layer and "
                                          "plot the paths, basis functions and forcing term.")
    p.add_argument("--out", default="outputs/dmp_demo.png", help="PNG to write")
    p.add_argument("--num", type=int, default=6, help="number of random DMPs")
    p.add_argument("--n-basis", type=int, default=30, help="basis functions N")
    p.add_argument("--n-steps", type=int, default=300, help="Euler steps T")
    p.add_argument("--kernel", default="gaussian", choices=KERNELS)
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    add_seed(p)
    return p


def run_dmp_demo(args: argparse.Namespace) -> int:
    """Run ``ndp-il dmp-demo``."""
    from ndp_il.dmp_demo import plot_dmp_demo

    if args.num < 1:
        raise NdpError(f"--num must be at least 1, got {args.num}")
    out = plot_dmp_demo(args.out, n=args.num, n_basis=args.n_basis, n_steps=args.n_steps,
                        kernel=args.kernel, seed=args.seed, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


COMMANDS: dict[str, tuple[Callable, Callable]] = {
    "dmp-demo": (add_dmp_demo, run_dmp_demo),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one subparser per entry of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="ndp-il",
        description="Neural Dynamic Policies for imitation learning (Bahl et al., 2020).",
    )
    parser.add_argument("--version", action="version", version=f"ndp-il {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name, (add, _run) in COMMANDS.items():
        add(subparsers).set_defaults(run=COMMANDS[name][1])
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ndp-il`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("ndp-il: interrupted", file=sys.stderr)
        return 130
    except (NdpError, ValueError, FileNotFoundError, FileExistsError, NotADirectoryError,
            PermissionError) as err:
        if os.environ.get("NDP_IL_DEBUG"):
            raise
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"ndp-il {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USER_ERROR


if __name__ == "__main__":
    sys.exit(main())
