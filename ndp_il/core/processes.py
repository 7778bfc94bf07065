"""Which process of a multi-process launch this is, from the launcher's environment.

``accelerate launch`` (and ``torchrun``, which it uses) starts ``WORLD_SIZE`` copies of a
command and tells each its ``RANK`` (0 .. WORLD_SIZE - 1) in the environment. Rank 0 is the
main process: only it takes output locks, prints progress and messages, and writes
checkpoints; the others compute. Standard library only, so the command line can ask before
torch loads.
"""

from __future__ import annotations

import os


def process_rank() -> int:
    """This process's rank (0 outside a launch)."""
    return int(os.environ.get("RANK", "0") or 0)


def process_count() -> int:
    """The number of processes of the launch (1 outside one)."""
    return max(1, int(os.environ.get("WORLD_SIZE", "1") or 1))


def is_main_process() -> bool:
    """Whether this is the launch's main process (always, outside a launch)."""
    return process_rank() == 0


LAUNCHER_ENV = "NDP_IL_LAUNCHER_PID"
"""Set by ``ndp-il train --processes N`` (:mod:`ndp_il.core.launch`) in every rank it starts:
the launcher holds the output lock and shows the one error line, so its ranks do neither."""


def launched_by_ndp_il() -> bool:
    """Whether this process is a rank that ``ndp-il ... --processes N`` started."""
    return bool(os.environ.get(LAUNCHER_ENV))
