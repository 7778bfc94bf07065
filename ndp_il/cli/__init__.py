"""The ``ndp-il`` command line: thin subcommands over library calls.

Each subcommand is a module of this package with a function ``run_<name>(args)`` plus an
``add_<name>(subparsers)`` that declares its options; :data:`COMMANDS` lists them. Errors in
the user's input surface as :class:`ndp_il.core.errors.NdpError` (or ``ValueError`` /
``FileNotFoundError`` from the library) and become one line on stderr and exit status 2; set
``NDP_IL_DEBUG=1`` to see the traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
from collections.abc import Callable

from ndp_il import __version__
from ndp_il.cli import (
    collect,
    compare,
    dagger,
    dataset,
    demo,
    dmp_demo,
    evaluate,
    expert,
    report,
    rl,
    synth_digits,
    train,
)
from ndp_il.cli.args import Parser, guard_output, iter_parsers, print_stdout_closed
from ndp_il.cli.dmp_demo import KERNEL_NAMES
from ndp_il.cli.train import MODEL_NAMES
from ndp_il.core.atomic import lock_output
from ndp_il.core.errors import NdpError, as_flag, message
from ndp_il.core.lifeline import end_with_parent, wants_lifeline
from ndp_il.core.processes import is_main_process, launched_by_ndp_il, process_count
from ndp_il.core.signals import sigterm_as_ctrl_c

__all__ = ["COMMANDS", "KERNEL_NAMES", "MODEL_NAMES", "build_parser", "main"]
EXIT_USER_ERROR = 2

COMMANDS: dict[str, tuple[Callable, Callable]] = {
    "demo": (demo.add_demo, demo.run_demo),
    "expert": (expert.add_expert, expert.run_expert),
    "collect": (collect.add_collect, collect.run_collect),
    "dataset": (dataset.add_dataset, dataset.run_dataset),
    "synth-digits": (synth_digits.add_synth_digits, synth_digits.run_synth_digits),
    "train": (train.add_train, train.run_train),
    "eval": (evaluate.add_eval, evaluate.run_eval),
    "compare": (compare.add_compare, compare.run_compare),
    "report": (report.add_report, report.run_report),
    "dagger": (dagger.add_dagger, dagger.run_dagger),
    "dmp-demo": (dmp_demo.add_dmp_demo, dmp_demo.run_dmp_demo),
    "rl": (rl.add_rl, rl.run_rl),
}
"""Command name -> (declare its options, run it): one module of this package per command."""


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
    """The first line of ``err``'s message; options named as this command line's flags."""
    text = message(err, as_flag).strip()
    if isinstance(err, OSError) and err.strerror:
        text = f"{err.strerror}: {err.filename}" if err.filename else err.strerror
    return text.splitlines()[0] if text else type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ndp-il`` console script; returns the exit status."""
    if process_count() > 1 or wants_lifeline():  # a rank of a launch, a study's step:
        end_with_parent(signal.SIGINT)  # stop as Ctrl-C when the launcher / study dies
    try:
        args = build_parser().parse_args(argv)
    except BrokenPipeError:
        return print_stdout_closed()
    except NdpError as err:  # a task plugin that does not load: the parser lists the tasks
        print(f"ndp-il: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except SystemExit as done:  # --help, --version, or a one-line argument error
        return done.code if isinstance(done.code, int) else 2
    args.argv = list(sys.argv[1:] if argv is None else argv)  # a launcher passes it on
    # under a launcher only rank 0 writes; under ndp-il's own (--processes) the launcher locks
    locks = is_main_process() and not launched_by_ndp_il()
    try:
        with contextlib.ExitStack() as held:
            held.enter_context(sigterm_as_ctrl_c())  # a kill stops like Ctrl-C: one line
            for path, option in guard_output(args):
                if locks:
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
        # every process of a launch fails alike: one line, once (ndp-il's own launcher
        # keeps the other ranks' lines, and shows one only when that rank failed alone)
        if is_main_process() or launched_by_ndp_il():
            print(f"ndp-il {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_USER_ERROR
