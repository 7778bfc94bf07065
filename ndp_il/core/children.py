"""Child processes: started without a fork of this process, waited on with a bound.

Why not ``fork``. A fork copies the calling process with only the calling thread; a lock
that another thread held at that moment (a logging handler's, an allocator's, arrow's or
torch's pools', pytest-xdist's IO thread's) stays locked for ever in the child, which then
hangs the first time it needs it. ndp-il's callers have threads (a user's program, pytest,
torch), so no child is forked from them. Children are forked from a **fork server** instead
(multiprocessing's ``forkserver``): a fresh interpreter, started once per process with
``fork`` + ``exec`` (which inherits no lock) and kept for every later child, that imports
ndp-il's heavy modules once (:data:`PRELOAD`) and has no other thread when it forks. Where the
platform has no fork server (Windows) children are spawned.

No ``__main__`` guard. multiprocessing's spawn and forkserver children re-run the caller's
main script before they start (so that objects defined in it unpickle), which makes an
unguarded script start its work again in every child. Every child ndp-il starts runs a
function of ndp-il, so :class:`ChildProcess` leaves the main module out of what the child
prepares: a script that calls ``collect(..., workers=4)`` at top level works as it is. What a
caller gives a child that may come from its script (a policy, a policy source) is sent by
value with cloudpickle, which carries functions and classes defined there.

Bounded waits. :func:`wait_ready` waits for a child's answer and returns when one is there;
it raises :class:`ChildFailedError` (one line: which child, what it was doing, its exit
status) when the child exits, or when it stops answering: no CPU time used for
:func:`stall_seconds` (a process blocked on a lock uses none; one that simulates, encodes or
writes does), or no answer within ``limit_s``. A stalled child is killed before the error is
raised, so no caller is left waiting on it.

Notation: a *child* is a :class:`multiprocessing.process.BaseProcess`; its *connection* the
parent's end of the pipe it answers on.
"""

from __future__ import annotations

import contextlib
import functools
import io
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing import context as mp_context
from multiprocessing import util as mp_util
from typing import Any

from ndp_il.core.errors import NdpError

PRELOAD = ["ndp_il.core.lifeline", "ndp_il.envs.runner", "ndp_il.collection.sources",
           "ndp_il.evaluation.robots", "ndp_il.data.writer_process"]
"""Modules the fork server imports once, so that each child starts without importing them.

Only modules whose import starts no thread and opens no renderer (a rendering child makes its
own EGL context after the fork)."""

STALL_SECONDS = 120.0
"""A child that used no CPU time for this long while it owed an answer has stopped."""

LIMIT_SECONDS = 3600.0
"""The longest one answer may take (a child busy in a loop that never ends)."""


def stall_seconds() -> float:
    """:data:`STALL_SECONDS`, or ``NDP_IL_CHILD_STALL_S`` from the environment (tests)."""
    return float(os.environ.get("NDP_IL_CHILD_STALL_S", STALL_SECONDS))


class ChildFailedError(NdpError):
    """A child process exited or stopped answering while the parent waited for it.

    Attributes:
        exitcode: Its exit status (negative: the signal that ended it; None: stopped answering
            and was killed).
    """

    def __init__(self, message: str, exitcode: int | None) -> None:
        super().__init__(message)
        self.exitcode = exitcode


def describe_exit(code: int | None) -> str:
    """``exit code 3`` or ``killed by SIGKILL`` for a child's ``exitcode``."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


# ------------------------------------------------------------------------- starting children
def _preparation(name: str) -> dict[str, Any]:
    """What a child prepares before it runs: the parent's, less its main module."""
    from multiprocessing import spawn

    data = spawn.get_preparation_data(name)
    data.pop("init_main_from_path", None)
    data.pop("init_main_from_name", None)
    return data


@functools.cache
def _popen_class() -> type:
    """The launcher class, made once (it subclasses a module imported only when needed)."""
    from multiprocessing import forkserver, popen_forkserver

    class _Popen(popen_forkserver.Popen):
        """The fork server's launch, with :func:`_preparation` instead of the full one."""

        def _launch(self, process_obj: Any) -> None:
            buffer = io.BytesIO()
            mp_context.set_spawning_popen(self)
            try:
                mp_context.reduction.dump(_preparation(process_obj._name), buffer)
                mp_context.reduction.dump(process_obj, buffer)
            finally:
                mp_context.set_spawning_popen(None)
            self.sentinel, data_end = forkserver.connect_to_new_process(self._fds)
            parent_end = os.dup(data_end)  # the child's sentinel of this (its parent) process
            self.finalizer = mp_util.Finalize(self, mp_util.close_fds,
                                              (parent_end, self.sentinel))
            with open(data_end, "wb", closefd=True) as pipe:
                pipe.write(buffer.getbuffer())
            self.pid = forkserver.read_signed(self.sentinel)

    return _Popen


_SETUP: list[bytes] = []  # cloudpickled functions every child runs first


@contextlib.contextmanager
def children_run_first(setup: Callable[[], Any]) -> Iterator[None]:
    """Within the block every child started runs ``setup()`` before its work.

    As torch's ``worker_init_fn``: configure logging, or (in tests) inject a fault into a
    library that a child uses. ``setup`` travels by value (cloudpickle), closures included,
    as it is when the child starts.
    """
    import cloudpickle

    payload = cloudpickle.dumps(setup)
    _SETUP.append(payload)
    try:
        yield
    finally:
        _SETUP.remove(payload)


class ChildProcess(mp_context.ForkServerProcess):
    """A process forked from the fork server, which does not re-run the caller's script.

    It runs with the caller's environment as it is when the child is made (the fork server's
    is the one of its own start) and first runs what :func:`children_run_first` registered.
    """

    _start_method = "forkserver"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._environment = dict(os.environ)
        self._setup = list(_SETUP)

    def run(self) -> None:  # noqa: D102 - multiprocessing's
        os.environ.clear()
        os.environ.update(self._environment)
        if self._setup:
            import pickle

            for payload in self._setup:
                pickle.loads(payload)()
        super().run()

    @staticmethod
    def _Popen(process_obj: Any) -> Any:  # noqa: N802 - multiprocessing's name
        return _popen_class()(process_obj)


class SharedFd:
    """A file descriptor of the caller that a child gets a duplicate of when it starts.

    Pass it in the child's arguments; the child receives the duplicate as an ``int``. Both
    refer to one open file: a lock held on it (``flock``) stays held while either has it open.
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        from multiprocessing import reduction

        return _inherited_fd, (reduction.DupFd(self.fd),)  # only while a child is started


def _inherited_fd(duplicate: Any) -> int:
    return duplicate.detach()


class _ChildContext(mp_context.ForkServerContext):
    Process = ChildProcess


def has_fork_server() -> bool:
    """Whether this platform has a fork server (Linux, macOS; not Windows)."""
    return "forkserver" in multiprocessing.get_all_start_methods()


def child_context() -> mp_context.BaseContext:
    """The context children are made in: the fork server's (preloaded), or spawn's."""
    if not has_fork_server():
        return multiprocessing.get_context("spawn")
    from multiprocessing import forkserver

    forkserver.set_forkserver_preload(PRELOAD)  # takes effect when the server starts
    return _ChildContext()


CHILD_MIN_FRAMES = 5000
"""Environment steps from which work is given to child processes when the caller leaves it to
ndp-il (``collect``'s writer, ``eval``'s workers): below, a first child's start (a fresh
interpreter importing torch, lerobot and MuJoCo) costs more than the overlap gains."""


def fork_server_running() -> bool:
    """Whether this process has started the fork server (a child then starts at once)."""
    if not has_fork_server():
        return False
    from multiprocessing import forkserver

    return forkserver._forkserver._forkserver_pid is not None


def worth_children(frames: int) -> bool:
    """Whether work of about ``frames`` environment steps should go to child processes.

    Yes when the fork server runs already, or for at least :data:`CHILD_MIN_FRAMES` steps.
    """
    return fork_server_running() or frames >= CHILD_MIN_FRAMES


def start_fork_server() -> None:
    """Start the fork server now (it imports :data:`PRELOAD` while the caller goes on).

    Idempotent; a server started before is reused. It ends when the last process that uses
    it ends.
    """
    if has_fork_server():
        from multiprocessing import forkserver

        child_context()
        forkserver.ensure_running()


# ---------------------------------------------------------------------- waiting for children
def cpu_ticks(pid: int) -> int | None:
    """User + system CPU time of process ``pid`` in clock ticks (None where unknown)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read().rsplit(b")", 1)[1].split()
        return int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15 of proc(5))
    except (OSError, IndexError, ValueError):
        return None


@dataclass
class Watched:
    """A child the parent waits on.

    Attributes:
        process: The child.
        connection: The parent's end of the pipe the child answers on.
        name: What it is, for messages ("the dataset writer", "episode worker 2").
        doing: What it was asked to do ("writing episode 12", "running episode seed 1004").
    """

    process: Any
    connection: Any
    name: str
    doing: str
    since: float = 0.0
    ticks: int | None = None
    progressed: float = 0.0

    def begin(self, doing: str) -> None:
        """A new request was sent: the bounds count from now."""
        self.doing = doing
        self.since = self.progressed = time.monotonic()
        self.ticks = cpu_ticks(self.process.pid)

    def failure(self, what: str, detail: str = "") -> ChildFailedError:
        """The one-line error for this child: ``<name> (pid P) <what> while <doing><detail>``."""
        return ChildFailedError(f"{self.name} (pid {self.process.pid}) {what} while "
                                f"{self.doing}{detail}", self.process.exitcode)

    def exited(self) -> ChildFailedError:
        """The error of a child that ended (waits a moment for its exit status)."""
        self.process.join(5)
        return self.failure(f"ended ({describe_exit(self.process.exitcode)})")

    def check(self, now: float | None = None, stall_s: float | None = None,
              limit_s: float = LIMIT_SECONDS) -> None:
        """Raise if the child ended or stopped answering (a stopped one is killed first).

        Args:
            now: ``time.monotonic()`` (default: now).
            stall_s: The CPU-less time that counts as stopped (default
                :func:`stall_seconds`).
            limit_s: The longest an answer may take since :meth:`begin`.
        """
        now = time.monotonic() if now is None else now
        stall_s = stall_seconds() if stall_s is None else stall_s
        if not self.process.is_alive():
            if self.connection.poll(0):
                return  # its last answer (or the end of the pipe) is there to be read
            raise self.exited()
        ticks = cpu_ticks(self.process.pid)
        if ticks is not None and ticks != self.ticks:
            self.ticks, self.progressed = ticks, now
        stalled = ticks is not None and now - self.progressed > stall_s
        if stalled or now - self.since > limit_s:
            self.process.kill()
            self.process.join(5)
            why = (f"no CPU used for {stall_s:g} s (blocked)" if stalled
                   else f"no answer in {limit_s:g} s")
            raise self.failure("stopped answering", f": {why}, so it was stopped")


def wait_ready(children: Sequence[Watched], *, stall_s: float | None = None,
               limit_s: float = LIMIT_SECONDS, poll_s: float = 0.5) -> list[Watched]:
    """Wait until at least one child's answer can be read; those children.

    A child that ended with its answer still in the pipe counts as ready (the answer is read
    first); one that ended without answering, or that stopped answering, raises.

    Raises:
        ChildFailedError: A child exited, or used no CPU for ``stall_s`` (default
            :func:`stall_seconds`), or gave no answer in ``limit_s`` (killed first).
    """
    from multiprocessing.connection import wait

    stall_s = stall_seconds() if stall_s is None else stall_s
    by_end = {child.connection: child for child in children}
    while True:
        ready = wait(list(by_end), timeout=poll_s)
        if ready:
            return [by_end[end] for end in ready]
        now = time.monotonic()
        for child in children:
            child.check(now, stall_s, limit_s)
