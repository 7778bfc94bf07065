"""Stop signals: held back for a step that must not be cut in two, and a kill as a Ctrl-C.

A Ctrl-C (SIGINT) or a kill (SIGTERM, which the command line maps to Ctrl-C) raises
``KeyboardInterrupt`` between any two Python bytecodes. Most work can stop anywhere: outputs
are written to a temporary path and renamed. A few steps cannot: a message half-sent down the
pipe to the background dataset writer leaves the worker waiting for bytes that never come (and
the caller waiting for its reply), and an episode handed to the writer but not yet recorded in
the collection's own metadata makes the two disagree. :func:`signals_deferred` runs such a step
with both signals recorded instead of handled, and delivers them again, to the handlers that
were in place, when the step is over.

The handlers are swapped rather than the signals masked (``pthread_sigmask``) because a mask
is per thread: the kernel would hand a process-directed signal to another thread (torch's,
tqdm's), and Python would still raise in the main thread, inside the step.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back until the block ends, then deliver them (once each).

    Outside the main thread (where handlers cannot be set) the block runs as it is. Nested
    blocks deliver at the end of the outermost one.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def record(signum: int, frame: Any) -> None:
        if signum not in received:
            received.append(signum)

    previous = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    previous = {s: h for s, h in previous.items() if h is not None}  # None: not set by Python
    for signum in previous:
        signal.signal(signum, record)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in received:  # handled now by what was in place before the block
            signal.raise_signal(signum)


def _stop_on_sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt("stopped by SIGTERM")


@contextlib.contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """Within the block a kill (SIGTERM) stops like Ctrl-C (``KeyboardInterrupt``).

    So outputs clean up as after a Ctrl-C; the previous handler is put back after. Outside the
    main thread the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
