"""A process that ndp-il starts or runs under ends with its parent, ``kill -9`` included."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from ndp_il.core.lifeline import LIFELINE_ENV

PARENT = """
import os, subprocess, sys
child = subprocess.Popen([sys.executable, "-m", "ndp_il.cli", *sys.argv[1:]],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
print(child.pid, flush=True)
child.wait()
"""


def alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def recorded_episodes(out):
    try:
        return len(json.loads((out / "meta" / "ndp_il.json").read_text())["episode_seeds"])
    except (OSError, ValueError, KeyError):
        return 0


def gone_within(pid, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not alive(pid):
            return True
        time.sleep(0.2)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("asked", [True, False], ids=["a-study-step", "a-plain-command"])
def test_a_study_s_step_ends_with_the_study_and_a_plain_command_does_not(tmp_path, asked):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.pop(LIFELINE_ENV, None)
    if asked:
        env[LIFELINE_ENV] = "1"
    out = tmp_path / "pick"
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, "collect", "--task", "pick", "--episodes", "400",
         "--out", str(out), "--seed", "3"],
        stdout=subprocess.PIPE, text=True, env=env)
    child = int(parent.stdout.readline())
    deadline = time.monotonic() + 300
    while recorded_episodes(out) < 10:  # collecting, past the first flush
        assert time.monotonic() < deadline and parent.poll() is None, "collect never began"
        time.sleep(0.5)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    try:
        assert gone_within(child, 90 if asked else 10) is asked
        if asked:  # stopped as after Ctrl-C: a loadable dataset of the episodes it finished
            from ndp_il.core.atomic import wait_for_output
            from ndp_il.data.validate import validate_dataset

            assert wait_for_output(out, 120), "the dataset writer never finished"
            assert validate_dataset(out) == []
    finally:
        if alive(child):
            os.kill(child, signal.SIGKILL)
