"""Argument helpers shared by every ``ndp-il`` subcommand.

One-line parse errors, checked seeds and numbers, and the one declared, guarded ``--out``.

A command declares its output with :func:`add_output` (which adds ``--out`` and
``--overwrite`` and records an :class:`~ndp_il.core.atomic.OutputSpec`); :func:`guard_output` runs
:func:`ndp_il.core.atomic.check_output` on it before the command does any work. Light imports only:
``ndp-il --help`` must not load torch or lerobot.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from ndp_il.core.atomic import OutputSpec, check_output
from ndp_il.core.errors import NdpError
from ndp_il.core.seeding import MAX_SEED


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (``PROG: error: ...``) and exit 2."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def seed_value(text: str) -> int:
    """The ``--seed`` type: an integer in ``[0, MAX_SEED]`` for every command."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be from 0 to {MAX_SEED}, got {value}")
    return value


def int_in(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer with ``low <= value <= high`` (either end may be None)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(_range_text(low, high, value))
        return value

    return parse


def float_in(low: float | None = None, high: float | None = None,
             low_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in the range (``low < value`` if ``low_open``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        below = low is not None and (value <= low if low_open else value < low)
        if below or (high is not None and value > high):
            raise argparse.ArgumentTypeError(_range_text(low, high, value, low_open))
        return value

    return parse


def _range_text(low, high, value, low_open: bool = False) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"<= {high:g}")
    shown = f"{value:g}" if isinstance(value, float) else str(value)
    return f"must be {' and '.join(parts)}, got {shown}"


def add_seed(parser: argparse.ArgumentParser, default: int | None = 0,
             help_text: str | None = None) -> None:
    """Add the ``--seed`` option every command takes (same range everywhere)."""
    parser.add_argument("--seed", type=seed_value, default=default,
                        help=help_text or f"random seed, 0..{MAX_SEED} (default: {default})")


def add_output(parser: argparse.ArgumentParser, spec: OutputSpec, help_text: str, *,
               required: bool = False) -> None:
    """Declare a command's ``--out`` (and ``--overwrite``): the one guarded output path."""
    default = f" (default {spec.default})" if spec.default else ""
    parser.add_argument("--out", required=required, default=None, help=help_text + default)
    parser.add_argument("--overwrite", action="store_true",
                        help=f"replace an existing --out {spec.kind} (never a "
                             f"{'file' if spec.kind == 'folder' else 'folder'}, never an input)")
    parser.set_defaults(output_spec=spec)


def _inputs(args: argparse.Namespace, spec: OutputSpec) -> list[str]:
    paths: list[str] = []
    for name in spec.inputs:
        value = getattr(args, name, None)
        if isinstance(value, (list, tuple)):
            paths.extend(str(v) for v in value if v is not None)
        elif value is not None:
            paths.append(str(value))
    return paths


def guard_output(args: argparse.Namespace) -> list[tuple[str, str]]:
    """Resolve ``args.out`` from the command's spec and check it and the command's other outputs.

    Every output is checked (:func:`~ndp_il.core.atomic.check_output`) before any work, and two
    outputs of one command may not be the same path or lie one inside the other (``eval --out
    X --video X`` would run the whole evaluation and then fail).

    Returns:
        ``(path, option)`` of every output, for :func:`~ndp_il.core.atomic.lock_output`.

    Raises:
        NdpError: an output is refused.
    """
    spec: OutputSpec | None = getattr(args, "output_spec", None)
    if spec is None:
        return []
    if args.out is None and spec.default is not None:
        fields = {k: (v if v is not None else "") for k, v in vars(args).items()}
        fields.update({f"{k}_name": Path(v).name or "dataset" for k, v in vars(args).items()
                       if isinstance(v, str)})
        args.out = spec.default.format(**fields)
    resume = bool(getattr(args, spec.resume, False)) if spec.resume else False
    if resume and args.overwrite:
        raise NdpError("--resume and --overwrite contradict each other: --resume continues "
                       "--out, --overwrite starts it over")
    outputs: list[tuple[str, str]] = []
    if args.out is not None:
        check_output(args.out, overwrite=args.overwrite, kind=spec.kind,
                     inputs=_inputs(args, spec), resume=resume)
        outputs.append((str(args.out), "--out"))
    for dest, kind in spec.others:
        value = getattr(args, dest, None)
        if value is None:
            continue
        option = "--" + dest.replace("_", "-")
        check_output(value, overwrite=args.overwrite, kind=kind, inputs=_inputs(args, spec),
                     option_name=dest)
        outputs.append((str(value), option))
    for i, (a, option_a) in enumerate(outputs):
        for b, option_b in outputs[i + 1:]:
            path_a, path_b = (Path(os.path.realpath(os.path.abspath(x))) for x in (a, b))
            if path_a == path_b or path_a in path_b.parents or path_b in path_a.parents:
                relation = "is" if path_a == path_b else "overlaps"
                raise NdpError(f"{option_a} {a} {relation} {option_b} {b}: give each output "
                               f"its own path")
    return outputs


def iter_parsers(parser: argparse.ArgumentParser,
                 path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Parser]]:
    """Every leaf (sub)parser below ``parser`` with its command path (``("dataset", "plot")``)."""
    children = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not children:
        yield path, parser
        return
    for action in children:
        for name, sub in action.choices.items():
            yield from iter_parsers(sub, (*path, name))


def options_of(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings (``--out``, ...) a parser declares."""
    return {s for a in parser._actions for s in a.option_strings}


def announce(text: str) -> None:
    """Print the first line of a heavy command at once, before torch, lerobot or MuJoCo load.

    Those imports take 5-20 s on a busy machine; the line says what is being loaded, so a
    command is never silent that long before its first word (stdout: errors stay one line on
    stderr).
    """
    from ndp_il.core.processes import is_main_process

    if is_main_process():  # once per launch, not once per process
        print(text, flush=True)


def print_stdout_closed() -> int:
    """Report a closed stdout (``ndp-il ... | head -1``) in one line; return exit status 2."""
    try:  # keep Python from failing again when it flushes stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except OSError:
        pass
    print("ndp-il: error: standard output was closed before everything was written "
          "(broken pipe)", file=sys.stderr)
    return 2
