"""tools/bench_rl_steps.py: one PPO update on one task gives a rate and a results file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "bench_rl_steps.py"


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_one_update_measures_a_rate_and_writes_it_with_its_provenance(tmp_path):
    out = tmp_path / "steps.json"
    done = _bench("--tasks", "throw", "--algos", "ppo", "--updates", "1", "--budget", "2048",
                  "--seeds", "1", "--json", str(out))
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    (row,) = result["rows"]
    assert (row["task"], row["algo"]) == ("throw", "ppo")
    assert row["steps_per_s"] > 0
    assert row["hours_per_run"] == 2048 / row["steps_per_s"] / 3600
    assert result["one_core_hours"] == row["hours_per_run"]
    assert "bench_rl_steps.py" in result["provenance"]["command"]
    assert "| throw | ppo |" in done.stdout


def test_an_unknown_task_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "steps.json"
    done = _bench("--tasks", "juggle", "--json", str(out))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "juggle" in done.stderr
    assert not out.exists()
