"""A :class:`~ndp_il.data.writer.LeRobotWriter` running in a worker process.

Collection alternates simulation (policy + physics) and writing (statistics, parquet); with
the writer in a second process the two overlap, and the collection loop only pays for
validating an episode and sending its arrays down a pipe. The worker is forked from ndp-il's
fork server (:mod:`ndp_il.core.children`), never from the caller, whose other threads may hold
a lock at the moment of a fork; it receives the writer pickled, made after the dataset is
created or opened and flushed, so it holds the same writer state; the files it writes are
exactly those the same writer would write in-process, in the same order (tested).

Lifetime and safety. The worker ignores SIGINT (a Ctrl-C reaches the whole process group and
is the caller's to handle): it stops when told to (:meth:`BackgroundWriter.finalize`), on
SIGTERM (after the message at hand), or when the pipe closes because the caller died by any
means, SIGKILL included (the caller holds the only other end of the pipe); in every case it
first flushes what it has received, so the dataset on disk holds every episode handed to
:meth:`BackgroundWriter.add_episode` before. A worker that outlives its caller that way is
still writing for a moment: it holds the caller's lock of the output
(:func:`~ndp_il.core.atomic.lock_output`, shared) until it is done, and names itself in the
lock file, so a ``collect --resume`` started meanwhile is refused in one line and
:func:`~ndp_il.core.atomic.wait_for_output` waits for it. A write error in the worker (a full
disk, say) rolls the dataset back to its last successful flush
(:meth:`~ndp_il.data.writer.LeRobotWriter.rollback`) and is reported by the next call of the
caller (at the latest :meth:`BackgroundWriter.finalize`) as a
:class:`~ndp_il.data.writer.DatasetWriteError` that says how many episodes were kept; the
episodes sent after it are not written. Every message crosses the pipe whole: a stop signal
that arrives while one is sent or read is held back until it is through
(:func:`~ndp_il.core.signals.signals_deferred`), since half a message would leave the worker
waiting for the rest and the caller waiting for the worker.

No wait is unbounded: sending an episode (which blocks while the pipe is full) and waiting for
a flush both watch the worker (:func:`~ndp_il.core.children.wait_ready`); a worker that
exits, or uses no CPU for a while (blocked), is a :class:`DatasetWriteError` naming it, what
it was doing and its exit status, and a blocked one is killed first.

Notation: an episode is a mapping of feature name -> array with frames along axis 0, as for
:meth:`LeRobotWriter.add_episode`.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Mapping
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from ndp_il.core.atomic import describe_write_failure, held_lock
from ndp_il.core.children import (
    ChildFailedError,
    SharedFd,
    Watched,
    child_context,
    wait_ready,
)
from ndp_il.core.errors import NdpError
from ndp_il.core.signals import signals_deferred
from ndp_il.data.writer import DatasetWriteError, LeRobotWriter

WRITER_NAME = "the dataset writer process"


class _StopRequestedError(Exception):
    """SIGTERM while the worker waits for a message."""


def _failure(writer: LeRobotWriter, exc: Exception) -> dict[str, Any]:
    """What the caller needs to raise a :class:`DatasetWriteError` for ``exc``."""
    if isinstance(exc, DatasetWriteError):  # the writer rolled back already
        return {"reason": exc.reason, "kept": exc.kept, "rollback_problem": exc.rollback_problem}
    problem = None
    try:
        writer.rollback()
    except Exception as err:  # noqa: BLE001 - reported with the failure
        problem = describe_write_failure(err)
    return {"reason": describe_write_failure(exc), "kept": writer.flushed_episodes,
            "rollback_problem": problem}


def _relabel(output_lock: int) -> None:
    """Name this worker as the output's writer in its lock file (its caller is gone)."""
    try:
        os.ftruncate(output_lock, 0)
        os.write(output_lock, f"ndp-il's dataset writer (pid {os.getpid()}), finishing "
                              f"after its caller ended".encode())
    except OSError:
        pass


def _serve(writer: LeRobotWriter, conn: Connection, output_lock: int | None) -> None:
    """Worker loop: write episodes, flush on request; stop on ``close``, EOF or SIGTERM.

    After a failure (rolled back) it writes nothing more and answers every flush and the
    close with the failure. ``output_lock`` (the caller's lock of the output, shared) is
    closed last, once everything is written.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the caller's to handle
    state = {"stop": False, "waiting": False}

    def on_sigterm(signum: int, frame: Any) -> None:  # finish the current message, then stop
        state["stop"] = True
        if state["waiting"]:
            raise _StopRequestedError

    signal.signal(signal.SIGTERM, on_sigterm)
    # no lifeline thread (ndp_il.core.lifeline): the caller's death, by any means, closes its
    # end of the pipe, the only one there is, and the worker then reads what the caller sent
    # before (SIGTERM would stop it after the message at hand), writes it and stops
    error: dict[str, Any] | None = None
    while True:
        try:
            state["waiting"] = True
            if state["stop"]:
                raise _StopRequestedError
            message = conn.recv()
        except (EOFError, OSError, _StopRequestedError) as stop:  # caller gone, or told to
            message = ("close",)
            if output_lock is not None and not isinstance(stop, _StopRequestedError):
                _relabel(output_lock)
        finally:
            state["waiting"] = False
        kind = message[0]
        try:
            if kind == "episode" and error is None:
                writer.add_episode(message[1], message[2])
            if (kind in ("flush", "close") or state["stop"]) and error is None:
                writer.flush()
        except Exception as exc:  # noqa: BLE001 - reported to the caller at the next flush
            error = _failure(writer, exc)
        if kind in ("flush", "close"):
            try:
                conn.send(error)
            except (BrokenPipeError, OSError):
                pass
        if kind == "close" or state["stop"]:
            conn.close()
            if output_lock is not None:
                os.close(output_lock)  # everything is written: the output is free
            raise SystemExit(0 if error is None else 1)


class BackgroundWriter:
    """The interface of :class:`LeRobotWriter` that collection uses, written by a worker.

    Args:
        writer: A writer from :meth:`LeRobotWriter.create` or :meth:`LeRobotWriter.open`
            with no open files (call :meth:`LeRobotWriter.flush` first). The worker gets a
            copy of it; the caller's copy is only used to validate episodes and must not
            write any more.
        output: The output the dataset is written for (its root, or the folder it will be
            renamed to): if this process holds its lock (:func:`~ndp_il.core.atomic.
            lock_output`), the worker holds it too until it has written everything, so that
            no second writer starts while it finishes after its caller died.
    """

    def __init__(self, writer: LeRobotWriter, output: str | os.PathLike | None = None) -> None:
        context = child_context()
        self._conn, child_end = context.Pipe()
        self._validator = writer
        self.root = writer.root
        self.features = writer.features
        self.total_episodes = writer.meta.total_episodes
        lock = held_lock(writer.root if output is None else output)
        self._process = context.Process(
            target=_serve, args=(writer, child_end, None if lock is None else SharedFd(lock)),
            name="ndp-il-writer", daemon=True)
        try:
            self._process.start()
        finally:
            child_end.close()
        self._watch = Watched(self._process, self._conn, WRITER_NAME, "starting")
        self._closed = False
        self._pending = 0  # flush replies not read yet

    def _died(self, error: ChildFailedError | None = None) -> DatasetWriteError:
        reason = str(error) if error is not None else str(self._watch.exited())
        return DatasetWriteError(reason, None, self.root)

    def _send(self, message: tuple[Any, ...], doing: str) -> None:
        """Send one whole message (a stop signal waits until it is sent or the send failed).

        The send runs in a thread while this one watches the worker: a large episode blocks
        the sender until the worker reads it, and a worker that never reads must not hold the
        caller for ever.
        """
        failed: list[BaseException] = []

        def send() -> None:
            try:
                self._conn.send(message)
            except (BrokenPipeError, OSError) as err:
                failed.append(err)

        with signals_deferred():  # half a message would leave the worker waiting for ever
            self._watch.begin(doing)
            sender = threading.Thread(target=send, name="ndp-il-writer-send", daemon=True)
            sender.start()
            try:
                while sender.is_alive():
                    sender.join(0.5)
                    if sender.is_alive():
                        self._watch.check()
            except ChildFailedError as err:
                sender.join(5)
                raise self._died(err) from None
        if failed:
            raise self._died() from None

    def _wait_for_reply(self, doing: str) -> None:
        """Wait (a stop signal can interrupt) until a reply is there or the worker ended."""
        self._watch.doing = doing
        try:
            wait_ready([self._watch])  # an ended worker's last reply counts as ready
        except ChildFailedError as err:
            raise self._died(err) from None

    def _recv(self) -> Any:
        """Read one whole reply (a stop signal waits until it is read)."""
        with signals_deferred():
            return self._conn.recv()

    def _take_reply(self, block: bool, doing: str) -> bool:
        """Read one flush/close reply (waiting if ``block``); raise the worker's error."""
        if not block and not self._conn.poll():
            return False
        self._wait_for_reply(doing)
        try:
            error = self._recv()
        except (EOFError, OSError):
            raise self._died() from None
        self._pending -= 1
        if error is not None:
            raise DatasetWriteError(root=self.root, **error)
        return True

    def add_episode(self, frames: Mapping[str, np.ndarray], task: str | list[str]) -> int:
        """Validate an episode here, hand it to the worker and return its episode index.

        Raises:
            NdpError: A bad episode.
            DatasetWriteError: The worker failed since the last call (and rolled back), died
                or stopped answering.
        """
        if self._closed:
            raise NdpError("the background writer is closed")
        self._validator.check_episode(frames)
        while self._pending and self._take_reply(block=False, doing="flushing"):
            pass
        with signals_deferred():  # sent and counted, or neither
            self._send(("episode", dict(frames), task),
                       f"receiving episode {self.total_episodes}")
            self.total_episodes += 1
            return self.total_episodes - 1

    def flush(self, wait: bool = True) -> None:
        """Have the worker flush after the episodes sent so far (the dataset is then loadable).

        Args:
            wait: Block until it is done (and raise its error, if any); with False the flush
                is queued and its outcome is checked by later calls.

        Raises:
            DatasetWriteError: The worker failed (and rolled back), died or stopped answering.
        """
        if self._closed:
            raise NdpError("the background writer is closed")
        doing = f"writing and flushing episodes up to {self.total_episodes - 1}"
        self._send(("flush",), doing)
        self._pending += 1
        while wait and self._pending:
            self._take_reply(block=True, doing=doing)

    def finalize(self) -> None:
        """Flush, stop the worker and wait for it (the dataset is complete); idempotent.

        A worker that already stopped on its own after a clean flush (SIGTERM) is fine; one
        that failed, died or stopped answering raises
        :class:`~ndp_il.data.writer.DatasetWriteError`.
        """
        if self._closed:
            return
        doing = f"finishing the dataset ({self.total_episodes} episodes)"
        error = died = None
        try:
            try:
                self._send(("close",), doing)
                self._closed = True
                self._pending += 1
                while self._pending and error is None:
                    self._wait_for_reply(doing)
                    error = self._recv()
                    self._pending -= 1
            except (DatasetWriteError, EOFError, OSError) as err:
                self._process.join(60)
                if self._process.exitcode != 0:  # exit 0: it stopped after a clean flush
                    died = err if isinstance(err, DatasetWriteError) else self._died()
        finally:
            self._closed = True
            self._conn.close()
            self._process.join(60)
            if self._process.is_alive():  # it answered but does not end: end it
                self._process.kill()
                self._process.join(5)
        if died is not None:
            raise died
        if error is not None:
            raise DatasetWriteError(root=self.root, **error)

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finalize()
