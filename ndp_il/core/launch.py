"""``--processes N``: start the ranks of a data-parallel run, and answer for them in one line.

A rank of ``accelerate launch`` (or ``torchrun``) that meets an input error prints it, every
rank alike, and the launcher then adds torch's ``ChildFailedError`` traceback. The command
line instead checks the inputs in this process first (the library's own checks), then starts
the ranks itself with the environment ``torchrun`` would give them (``RANK``, ``LOCAL_RANK``,
``WORLD_SIZE``, ``MASTER_ADDR``, ``MASTER_PORT``: accelerate makes a gloo group on the CPU, an
NCCL one on GPUs) and watches them:

- rank 0's standard output and standard error pass through (its progress bar and summary);
  the other ranks' output is kept, and shown only when one of them fails alone;
- when a rank fails, the others are stopped (SIGINT, as Ctrl-C; a rank that does not stop
  within ``STOP_GRACE_S`` is killed): a rank waiting in a collective for a dead peer would
  otherwise wait for ever. The answer is one line: rank 0's own error line when it failed
  (it prints it; this process adds nothing and exits 2), else that rank's last line;
- a Ctrl-C or kill of this process stops the ranks the same way (they run in their own
  process group, so a terminal's Ctrl-C reaches them once, from here), and a ``kill -9`` of it
  is noticed by each rank's lifeline (:mod:`ndp_il.core.lifeline`).

This process holds the output lock for the whole run (the ranks are told not to take it,
:data:`~ndp_il.core.processes.LAUNCHER_ENV`). Standard library only.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from typing import IO

from ndp_il.core.errors import NdpError
from ndp_il.core.processes import LAUNCHER_ENV

STOP_GRACE_S = 30.0
"""How long a rank may take to stop after SIGINT before it is killed."""
PEER_GRACE_S = 10.0
"""How long rank 0 may take to fail on its own after another rank failed (the same input
error reaches every rank), before it is stopped and that rank's line is the answer."""
POLL_S = 0.1


class _Rank:
    """One rank's process and the thread that carries (or keeps) its standard error."""

    def __init__(self, rank: int, argv: Sequence[str], env: dict[str, str]) -> None:
        self.rank = rank
        self.muted = rank != 0
        self.tail = b""
        self.process = subprocess.Popen(
            [sys.executable, "-m", "ndp_il.cli", *argv], env=env,
            stdout=None if rank == 0 else subprocess.DEVNULL, stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL, start_new_session=True)
        self.reader = threading.Thread(target=self._carry, args=(self.process.stderr,),
                                       name=f"ndp-il-rank-{rank}-stderr", daemon=True)
        self.reader.start()

    def _carry(self, stream: IO[bytes]) -> None:
        out = sys.stderr.buffer if hasattr(sys.stderr, "buffer") else None
        while chunk := stream.read1(65536) if hasattr(stream, "read1") else stream.read(4096):
            self.tail = (self.tail + chunk)[-8192:]
            if not self.muted and out is not None:
                try:
                    out.write(chunk)
                    out.flush()
                except (OSError, ValueError):  # our stderr closed: keep running silently
                    self.muted = True

    def last_line(self) -> str:
        """The last non-empty line the rank wrote to its standard error ('' if none)."""
        self.reader.join(timeout=2.0)
        lines = [line.strip() for line in self.tail.decode(errors="replace")
                 .replace("\r", "\n").splitlines()]
        return next((line for line in reversed(lines) if line), "")

    def stop(self) -> None:
        """SIGINT (a Ctrl-C) if it still runs."""
        if self.process.poll() is None:
            try:
                self.process.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _stop_all(ranks: list[_Rank], *, mute: bool) -> None:
    """Stop every rank still running; wait for them, with a bound, and kill what remains."""
    for rank in ranks:
        rank.muted = rank.muted or mute
        rank.stop()
    deadline = time.monotonic() + STOP_GRACE_S
    for rank in ranks:
        try:
            rank.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            rank.process.kill()
            rank.process.wait()


def _status(code: int) -> str:
    return f"signal {-code}" if code < 0 else f"exit status {code}"


def run_ranks(argv: Sequence[str], processes: int, command: str = "train") -> int:
    """Run ``ndp-il <argv>`` as ``processes`` ranks; return the status to exit with.

    Args:
        argv: The command's arguments without ``--processes`` (``["train", ...]``).
        processes: The number of ranks (>= 2).
        command: The command's name, for the messages.

    Returns:
        0 when every rank succeeded; rank 0's status when it failed (its line printed).

    Raises:
        NdpError: Another rank failed alone (its last line, or its exit status).
        KeyboardInterrupt: This process was stopped; the ranks were stopped first.
    """
    port = _free_port()
    base = {**os.environ, "WORLD_SIZE": str(processes), "LOCAL_WORLD_SIZE": str(processes),
            "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
            LAUNCHER_ENV: str(os.getpid())}
    ranks: list[_Rank] = []
    try:
        for rank in range(processes):
            env = {**base, "RANK": str(rank), "LOCAL_RANK": str(rank)}
            ranks.append(_Rank(rank, argv, env))
        failed_at: float | None = None
        while True:
            codes = [r.process.poll() for r in ranks]
            if all(code == 0 for code in codes):
                for rank in ranks:
                    rank.reader.join(timeout=2.0)
                return 0
            if codes[0] is not None and codes[0] != 0:  # rank 0 failed: it said why
                ranks[0].reader.join(timeout=5.0)  # its line passed on before any muting
                _stop_all(ranks[1:], mute=True)
                if codes[0] < 0:
                    raise NdpError(f"rank 0 of {processes} ended by {_status(codes[0])}")
                return codes[0]
            bad = [r for r, code in zip(ranks, codes, strict=True) if code not in (None, 0)]
            if bad and failed_at is None:
                failed_at = time.monotonic()
            if bad and time.monotonic() - failed_at >= PEER_GRACE_S:
                _stop_all(ranks, mute=True)
                first = bad[0]
                said = first.last_line()
                raise NdpError(f"rank {first.rank} of {processes} failed "
                               f"({_status(first.process.returncode)})"
                               + (f": {said}" if said else ""))
            time.sleep(POLL_S)
    except BaseException:
        _stop_all(ranks, mute=True)
        raise
