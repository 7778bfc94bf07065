"""The suite's watchdog (tests/conftest.py): a hung test fails with where it hung, and one
that ignores the signal is ended with every thread's stack on disk, instead of hanging CI."""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

CONFTEST = Path(__file__).with_name("conftest.py")


def run_suite(tmp_path, test_text):
    root = tmp_path / "suite"
    (root / "tests").mkdir(parents=True)
    shutil.copy(CONFTEST, root / "tests" / "conftest.py")
    (root / "tests" / "test_hang.py").write_text(test_text)
    env = dict(os.environ, NDP_IL_TEST_LIMIT_S="2", NDP_IL_TEST_HARD_LIMIT_S="2")
    began = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "tests/test_hang.py"], cwd=root, env=env, capture_output=True,
                         text=True, timeout=120)
    return run, time.monotonic() - began, root / ".pytest_watchdog"


def test_a_hung_test_fails_with_its_traceback_and_the_next_test_runs(tmp_path):
    run, took, _ = run_suite(tmp_path, (
        "import threading\n\n"
        "def test_waits_on_a_lock_forever():\n"
        "    lock = threading.Lock()\n"
        "    lock.acquire()\n"
        "    lock.acquire()\n\n"
        "def test_after_it():\n"
        "    pass\n"))
    assert run.returncode == 1, run.stdout + run.stderr
    assert "HungTestError: the test ran over 2 s" in run.stdout, run.stdout
    assert "lock.acquire()" in run.stdout  # where it hung
    assert "1 failed, 1 passed" in run.stdout
    assert took < 60


def test_a_test_that_blocks_the_signal_is_ended_with_its_stacks_on_disk(tmp_path):
    run, took, dumps = run_suite(tmp_path, (
        "import signal, time\n\n"
        "def test_blocks_sigalrm_and_sleeps():\n"
        "    signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGALRM])\n"
        "    time.sleep(60)\n"))
    assert run.returncode != 0 and took < 50, (took, run.stdout + run.stderr)
    (dump,) = dumps.glob("*.txt")
    text = dump.read_text()
    assert text.startswith("tests/test_hang.py::test_blocks_sigalrm_and_sleeps\n")
    assert "Timeout" in text and "test_blocks_sigalrm_and_sleeps" in text
