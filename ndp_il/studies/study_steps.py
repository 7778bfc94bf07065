"""The steps every study grid shares.

A study grid (Table 1, compounding, the NDP design study, the RL comparison, the LeRobot
policies) is a list of ``ndp-il`` commands whose outputs are folders and reports. This module
holds what they all do with a command: run it as a child process with one torch thread, its
output appended to the step's log (:func:`run_cli`); write it as a shell line for a cluster
plan (:func:`shell_line`, :data:`RUN_LINE_SCRIPT`); name a failed step by its log's last line
(:func:`last_log_line`); and write the tables and figures through a temporary file and a rename
(:func:`write_text`, :func:`save_png`) so a stopped study never leaves half a file.

One thread per child is a decision, not a default: the grids run ``jobs`` children side by
side on a small machine, and torch's own thread pool in each would fight over the cores.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

from ndp_il.core.errors import NdpError
from ndp_il.core.lifeline import LIFELINE_ENV


def last_log_line(log: Path, skip=lambda line: line.startswith("$ ndp-il")) -> str:
    """The last line of a step's log that is not a progress bar nor ``skip``ped (its error)."""
    try:
        text = log.read_text(errors="replace").replace("\r", "\n")
    except OSError:
        return ""
    lines = [line.strip() for line in text.splitlines()
             if line.strip() and "%|" not in line and not skip(line)]
    return lines[-1][:300] if lines else ""


def run_cli(args: list[str], log: Path) -> None:
    """Run ``ndp-il ARGS`` with one torch thread, appending its output to ``log``.

    Raises:
        NdpError: the command failed; the message names its exit status, its last log line
            and the log.
    """
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **{LIFELINE_ENV: "1"})
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as handle:
        handle.write(f"$ ndp-il {' '.join(args)}\n")
        handle.flush()
        result = subprocess.run([sys.executable, "-m", "ndp_il.cli", *args], env=env,
                                stdout=handle, stderr=subprocess.STDOUT)
    if result.returncode != 0:
        last = last_log_line(log)
        raise NdpError(f"ndp-il {args[0]} failed (exit {result.returncode}"
                       f"{': ' + last if last else ''}); see {log}")


def shell_line(args: list[str], log: Path) -> str:
    """One ``ndp-il`` command as a shell line, its output appended to ``log``."""
    return f"{shlex.join(['ndp-il', *args])} >> {shlex.quote(str(log))} 2>&1"


RUN_LINE_SCRIPT = """#!/usr/bin/env bash
# run_line.sh STAGE_FILE [N]: run line N of a stage file (default: $SLURM_ARRAY_TASK_ID).
set -euo pipefail
line=$(sed -n "${2:-$SLURM_ARRAY_TASK_ID}p" "$1")
[ -n "$line" ] || { echo "run_line.sh: no line ${2:-$SLURM_ARRAY_TASK_ID} in $1" >&2; exit 2; }
exec bash -c "$line"
"""
"""A plan's line runner: line N of a stage file, N from the argument or a SLURM array index."""


def save_png(fig, path: Path, dpi: int = 120) -> None:
    """Save a matplotlib figure as ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=dpi)
    os.replace(tmp, path)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
