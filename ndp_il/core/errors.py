"""The exception types the CLI turns into a one-line error message and a non-zero exit.

Library code never names a command line's flags: a message marks each option it names with
:func:`param` (``f"{param('seed')} must be >= 0"``). Read as text (``str(err)``), a marked
option is the Python parameter (``seed must be >= 0``; ``param('overwrite', True)`` reads
``overwrite=True``); the command line words it as its flag (``--seed must be >= 0``,
``--overwrite``) with :func:`worded`. The marks are two ASCII separator characters that
neither paths nor values typed by a user contain, so an interpolated value is never reworded.
"""

from __future__ import annotations

import re
from collections.abc import Callable

_START, _END = "\x1e", "\x1f"
_MARK = re.compile(f"{_START}([a-z][a-z0-9_.]*)(?:=(.*?))?{_END}")
_UNSET = object()


class NdpError(Exception):
    """A problem with the user's input (path, dataset, name, checkpoint), stated in one line."""

    def __str__(self) -> str:
        return worded(super().__str__())


class OptionError(NdpError):
    """A value of an option that is out of range, or options that contradict each other."""


def param(name: str, value: object = _UNSET) -> str:
    """Mark the option ``name`` (a Python parameter name) in an error message.

    Args:
        name: the parameter, ``action_noise`` (a LeRobot config field: ``env.task``).
        value: a value to show with it (``param('overwrite', True)``: ``overwrite=True`` in
            Python, ``--overwrite`` on a command line; ``param('device', 'cuda')``:
            ``device='cuda'`` and ``--device cuda``).
    """
    shown = "" if value is _UNSET else "=" + repr(value)
    return f"{_START}{name}{shown}{_END}"


def as_parameter(name: str, value: str | None) -> str:
    """A marked option as Python reads it: ``seed``, ``overwrite=True``."""
    return name if value is None else f"{name}={value}"


def as_flag(name: str, value: str | None) -> str:
    """A marked option as ``ndp-il`` reads it: ``--seed``, ``--overwrite``, ``--device cuda``."""
    text = "--" + name.replace("_", "-")
    if value is None or value == "True":
        return text
    return f"{text} {_plain(value)}"


def as_lerobot_flag(name: str, value: str | None) -> str:
    """A marked option as ``lerobot-*`` reads it: ``--env.task``, ``--env.camera=side``."""
    return f"--{name}" if value is None else f"--{name}={_plain(value)}"


def _plain(value: str) -> str:
    """A value's repr as typed on a command line: ``'cuda'`` -> ``cuda``."""
    return value[1:-1] if len(value) > 1 and value[0] == value[-1] and value[0] in "'\"" else value


def worded(text: str, word: Callable[[str, str | None], str] = as_parameter) -> str:
    """``text`` with each marked option worded by ``word(name, value repr or None)``."""
    return _MARK.sub(lambda found: word(found.group(1), found.group(2)), text)


def message(err: BaseException, word: Callable[[str, str | None], str] = as_parameter) -> str:
    """The message of ``err`` with its marked options worded by ``word``."""
    raw = Exception.__str__(err) if isinstance(err, NdpError) else str(err)
    return worded(raw, word)
