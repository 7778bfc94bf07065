"""The exception types the CLI turns into a one-line error message and a non-zero exit."""

from __future__ import annotations

import re
from collections.abc import Callable


class NdpError(Exception):
    """A problem with the user's input (path, dataset, name, checkpoint), stated in one line."""


class OptionError(NdpError):
    """A problem that names options: worded as parameters here, as flags on a command line.

    The message is a template whose ``{name}`` marks are option names (``action_noise``).
    ``str(err)`` gives the library's wording (``action_noise scale 2 is above 1``), and a
    command line gives its own with :meth:`worded` (``--action-noise scale 2 is above 1``),
    so library code never names a command line's flags.
    """

    def __init__(self, template: str):
        super().__init__(template)
        self.template = template

    @property
    def options(self) -> tuple[str, ...]:
        """The option names the message marks."""
        return tuple(_MARK.findall(self.template))

    def worded(self, word: Callable[[str], str] = lambda name: name) -> str:
        """The message with each marked option as ``word(name)``."""
        return _MARK.sub(lambda found: word(found.group(1)), self.template)

    def __str__(self) -> str:
        return self.worded()


def flag(name: str) -> str:
    """The command-line flag of an option: ``action_noise`` -> ``--action-noise``."""
    return "--" + name.replace("_", "-")


_MARK = re.compile(r"\{([a-z][a-z0-9_]*)\}")
