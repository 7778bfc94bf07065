"""Where a result came from: the code's commit, the command and the machine that made it.

Every results file a study writes, and every evaluation report, carries a ``provenance``
record, so a figure quoted in the README can be traced to the commit and command that measured
it (and a figure no committed code repeats can be found). The commit is read from the git
checkout the running ``ndp_il`` package lives in; an installed wheel has none and records its
version instead. ``dirty`` says whether tracked files differed from that commit.
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

import ndp_il

_ROOT = Path(ndp_il.__file__).resolve().parent.parent


def _git(*args: str) -> str | None:
    """The output of ``git args`` in the package's checkout, or None (no git, no checkout)."""
    try:
        done = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True,
                              text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version() -> dict[str, object]:
    """``commit`` (None outside a git checkout), ``dirty`` and the package ``version``."""
    commit = _git("rev-parse", "HEAD")
    dirty = None
    if commit is not None:
        status = _git("status", "--porcelain", "--untracked-files=no")
        dirty = bool(status) if status is not None else None
    return {"commit": commit, "dirty": dirty, "version": ndp_il.__version__}


def machine() -> str:
    """A one-line description of this machine: system, processor, cores, accelerator."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    text = f"{platform.system()} {platform.machine()}, {cores} cores"
    try:
        import torch
    except ImportError:
        return text
    if torch.cuda.is_available():
        text += f", {torch.cuda.get_device_name(0)}"
    return text


def provenance(argv: list[str] | None = None, program: str = "ndp-il") -> dict[str, object]:
    """The record of a result made now by ``program argv`` on this machine at this commit.

    Args:
        argv: the command's arguments (``["report", "--grid", "runs/t1"]``); None: this
            process's own command line (``python tools/run_compounding.py ...``).
        program: the command's name, when ``argv`` is given.
    """
    if argv is None:
        script = sys.argv[0] if sys.argv and sys.argv[0] else "python"
        head = [Path(script).name] if not script.endswith(".py") else ["python", script]
        command = shlex.join([*head, *sys.argv[1:]])
    else:
        command = shlex.join([program, *argv])
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    return {**code_version(), "command": command, "machine": machine(), "written": when}
