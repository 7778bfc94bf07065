"""Results name the commit, the command and the machine that made them."""

import shlex
import subprocess
import sys
from pathlib import Path

from ndp_il.core.provenance import code_version, machine, provenance

ROOT = Path(__file__).resolve().parent.parent


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_the_commit_is_the_checkout_s_head_and_dirty_says_whether_tracked_files_differ():
    version = code_version()
    assert version["commit"] == _git("rev-parse", "HEAD")
    changed = bool(_git("status", "--porcelain", "--untracked-files=no"))
    assert version["dirty"] is changed


def test_the_command_is_the_program_and_its_arguments_quoted_for_a_shell():
    record = provenance(["report", "--grid", "runs/a b"])
    assert record["command"] == "ndp-il report --grid 'runs/a b'"
    assert shlex.split(record["command"])[3] == "runs/a b"
    assert record["written"].endswith("Z") and "cores" in record["machine"]


def test_without_arguments_it_records_this_process_s_own_command_line(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["tools/run_compounding.py", "--tasks", "pick"])
    assert provenance()["command"] == "python tools/run_compounding.py --tasks pick"
    assert machine() == provenance()["machine"]
