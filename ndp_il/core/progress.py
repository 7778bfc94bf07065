"""Every progress bar of the package: tqdm's bar on a terminal, a plain line in a log.

On a terminal (``isatty()``) or in a notebook, :func:`progress_bar` is ``tqdm.auto``'s bar. In
a file, a pipe or a CI log its carriage-return redraws would pile up by the thousand, so there
it is a :class:`LineBar`: tqdm's status as one line at most every 10 s and at the end
(``collect throw:  40%| 40/100 [00:03<00:05, 12.30episode/s, success=0.90]``; the ``%|`` is how
log readers tell a bar's line from an error). In ``core/`` so that every stage uses it: tqdm
(light, already a dependency) is the one third-party module ``core/`` imports on load.
"""

from __future__ import annotations

import math
import sys
from time import monotonic
from typing import Any

from tqdm import autonotebook
from tqdm.auto import tqdm as auto_tqdm
from tqdm.std import tqdm as std_tqdm

LINE_FORMAT = "{l_bar} {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"
"""tqdm's status with a known total, less the bar itself (its ``{bar}|``)."""


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (False for a file, a pipe, a closed or odd stream)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):
        return False


def progress_bar(iterable: Any = None, **kwargs: Any) -> std_tqdm:
    """A progress bar, called as ``tqdm(iterable, desc=..., total=..., unit=..., ...)``."""
    stream = kwargs.get("file") or sys.stderr
    if autonotebook.tqdm is not std_tqdm or is_terminal(stream):
        return auto_tqdm(iterable, **kwargs)
    return LineBar(iterable, **kwargs)


class LineBar(std_tqdm):
    """A tqdm bar for a stream that is not a terminal: whole lines, never a carriage return."""

    interval = 10.0
    """Seconds at least between two lines (the first, at the start, and the last excepted)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._line_at = -math.inf  # when the last line was written, and what it showed
        self._line_shows: tuple | None = None
        kwargs.setdefault("mininterval", min(1.0, self.interval))  # tqdm's check, cheaper
        super().__init__(*args, **kwargs)

    def display(self, msg: str | None = None, pos: int | None = None) -> bool | None:
        """Write a line if ``interval`` has passed since the last one and it has news.

        A ``msg`` is tqdm clearing its bar: a log has nothing to clear. A redraw of what the last
        line showed (tqdm's monitor thread redraws a bar that has not moved) is left out.
        """
        if msg is not None or monotonic() - self._line_at < self.interval or \
                self._line_shows == self._shows():
            return None
        self._write_line()
        return True

    def clear(self, nolock: bool = False) -> None:
        """Nothing drawn to clear."""

    def close(self) -> None:
        """Write the final count (unless the last line showed it), then close as tqdm does.

        tqdm's close only clears (``leave=False``), which writes nothing here.
        """
        if getattr(self, "disable", True):
            return
        with self._lock:
            if self._line_shows != self._shows():
                self._write_line(average=True)
        self.leave = False
        super().close()

    def _shows(self) -> tuple:
        return self.n, self.total, self.desc, self.postfix

    def _write_line(self, average: bool = False) -> None:
        stats = self.format_dict
        total, n = stats["total"], stats["n"]
        known = bool(total) and total != math.inf and n < total + 0.5  # as format_meter's
        stats.update(ncols=None, bar_format=LINE_FORMAT if known else None)
        if average:  # the whole run's rate, as tqdm's own last display
            stats.update(rate=None)
        self.fp.write(self.format_meter(**stats) + "\n")
        self.fp.flush()
        self._line_at = monotonic()
        self._line_shows = self._shows()
