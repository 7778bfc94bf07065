"""A child's lifeline: notice that the parent died and stop as a Ctrl-C (or a kill) would.

A process ndp-il starts (an episode worker, the dataset writer) or runs under (a rank of an
``accelerate launch``) must not outlive its parent: an orphan goes on simulating, training,
rewriting a checkpoint or holding an output lock until someone finds it. Linux's
``PR_SET_PDEATHSIG`` is not enough: it fires when the parent *thread* ends, and the parent of
a fork-server child is the fork server, which lives on; a rank's launcher may start it from
any thread. So a daemon thread of the child waits for the parent itself:

- a multiprocessing child waits on its parent's sentinel (a pipe end that the parent holds
  open for as long as it lives), which becomes readable when the parent is gone, by any death;
- any other process (a rank) checks every ``poll_s`` seconds whether it was re-parented
  (``os.getppid()`` changed, to init or a subreaper).

On the parent's death the thread sends this process ``signum``: SIGINT for a rank
(``KeyboardInterrupt``: it stops as after Ctrl-C, outputs cleaned up), SIGTERM for a worker
(its handler decides: the writer flushes what it received, an episode worker ends). A process
that is still there ``grace_s`` seconds later (stuck in a call that does not return to Python)
exits with status ``128 + signum``.
"""

from __future__ import annotations

import os
import signal
import threading
import time

LIFELINE_ENV = "NDP_IL_END_WITH_PARENT"
"""Set (to 1) in the environment of an ``ndp-il`` command that a study runs as a step: the
command then ends with the study (:func:`wants_lifeline`), as a rank ends with its launcher."""

_STARTED: list[threading.Thread] = []


def wants_lifeline() -> bool:
    """Whether this process was started by an ndp-il study, which asks it to end with it."""
    return os.environ.get(LIFELINE_ENV) == "1"


def _parent_sentinel() -> int | None:
    """The parent's sentinel of a multiprocessing child (None in any other process)."""
    import multiprocessing

    parent = multiprocessing.parent_process()
    return None if parent is None else parent.sentinel


def _wait_for_parent(sentinel: int | None, parent_pid: int, poll_s: float) -> None:
    """Return once the parent is gone."""
    if sentinel is not None:
        from multiprocessing.connection import wait

        while not wait([sentinel], timeout=None):
            pass
        return
    while os.getppid() == parent_pid:
        time.sleep(poll_s)


def _watch(sentinel: int | None, parent_pid: int, signum: int, poll_s: float,
           grace_s: float) -> None:
    _wait_for_parent(sentinel, parent_pid, poll_s)
    os.kill(os.getpid(), signum)
    time.sleep(grace_s)
    os._exit(128 + signum)


def end_with_parent(signum: int = signal.SIGINT, *, poll_s: float = 0.5,
                    grace_s: float = 60.0) -> None:
    """Stop this process with ``signum`` when its parent dies (once per process).

    Args:
        signum: The signal this process sends itself (SIGINT: as Ctrl-C; SIGTERM: as a kill).
        poll_s: How often a process that is not a multiprocessing child checks its parent.
        grace_s: How long it may take to stop before it exits outright.
    """
    if _STARTED and _STARTED[0].is_alive():
        return
    parent_pid = os.getppid()
    if parent_pid == 1 and _parent_sentinel() is None:
        return  # started by init (a daemon): no parent to outlive
    thread = threading.Thread(target=_watch, name="ndp-il-lifeline", daemon=True,
                              args=(_parent_sentinel(), parent_pid, signum, poll_s, grace_s))
    thread.start()
    _STARTED[:] = [thread]
