"""No child inherits a lock: the writer and the episode workers beside busy threads.

The fault these tests reproduce (on the code before ndp_il.core.children): a child forked
while another thread of the parent held a lock starts with that lock held for ever, and hangs
the first time it needs it; the parent then waited for its answer for ever. The lock here is
one of the test's own (:data:`SHARED`), which the writer and the policy take: logging's locks
would not do, since the logging module re-creates them in a forked child (``os.register_at_fork``),
but the locks of most libraries get no such care. Each test runs the work in a thread with a
bound, so a hang fails the test instead of the suite.
"""

import io
import logging
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ndp_il.core.children import children_run_first, wait_ready
from ndp_il.core.errors import NdpError
from ndp_il.data.writer import DatasetWriteError, LeRobotWriter
from ndp_il.data.writer_process import BackgroundWriter
from ndp_il.envs.runner import LoadedPolicy, RunOptions, run_episodes

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
}
LOG = logging.getLogger("ndp_il.test_no_fork")
SHARED = threading.Lock()  # a library's lock, which a thread of the caller holds now and then


def frames(length=10):
    rng = np.random.default_rng(length)
    return {"observation.state": rng.normal(size=(length, 3)).astype(np.float32),
            "action": rng.normal(size=(length, 2)).astype(np.float32)}


class HeldLock:
    """A thread that holds ``lock`` from ``__enter__`` until ``__exit__``."""

    def __init__(self, lock):
        self.lock, self.held, self.release = lock, threading.Event(), threading.Event()

    def _hold(self):
        with self.lock:
            self.held.set()
            self.release.wait()

    def __enter__(self):
        self.thread = threading.Thread(target=self._hold, daemon=True)
        self.thread.start()
        assert self.held.wait(10)

    def __exit__(self, *exc):
        self.release.set()
        self.thread.join(10)


def within(seconds, work):
    """Run ``work()`` in a thread; its result, or a failure if it is not done in time."""
    box = {}

    def run():
        try:
            box["value"] = work()
        except BaseException as err:  # noqa: BLE001 - re-raised in the test
            box["error"] = err

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"hangs: not done in {seconds} s"
    if "error" in box:
        raise box["error"]
    return box["value"]


@pytest.fixture
def logging_handler():
    handler = logging.StreamHandler(io.StringIO())
    LOG.addHandler(handler)
    yield handler
    LOG.removeHandler(handler)


def test_a_lock_held_by_another_thread_when_the_writer_starts_does_not_hang_it(tmp_path,
                                                                              monkeypatch):
    original = LeRobotWriter.add_episode

    def locked(self, episode, task):  # the writer takes a library's lock for each episode
        with SHARED:
            return original(self, episode, task)

    monkeypatch.setattr(LeRobotWriter, "add_episode", locked)
    base = LeRobotWriter.create(tmp_path / "ds", fps=20, features=FEATURES)
    base.flush()
    with HeldLock(SHARED):  # the writer starts while another thread holds it
        sink = BackgroundWriter(base)

    def write():
        for length in (10, 11, 12):
            sink.add_episode(frames(length), "t")
        sink.finalize()

    within(120, write)
    assert LeRobotWriter.open(tmp_path / "ds").meta.total_episodes == 3


def locking_policy(s):
    with SHARED:
        return np.zeros(7, np.float32)


@pytest.mark.slow
def test_a_lock_held_by_another_thread_when_the_workers_start_does_not_hang_them():
    with HeldLock(SHARED):
        results = within(300, lambda: run_episodes(
            LoadedPolicy("pick", locking_policy), [1, 2, 3], workers=2,
            options=RunOptions(max_steps=5)))
    assert [r["seed"] for r in results] == [1, 2, 3] and {r["steps"] for r in results} == {5}


def test_a_child_logs_through_its_own_handler_while_the_parent_s_is_held(
        tmp_path, logging_handler):
    """Logging set up in the child (children_run_first) shares no lock with the parent's."""
    log = tmp_path / "child.log"

    def setup():
        LOG.addHandler(logging.FileHandler(log))
        LOG.warning("child started")

    base = LeRobotWriter.create(tmp_path / "ds", fps=20, features=FEATURES)
    base.flush()
    with HeldLock(logging_handler.lock), children_run_first(setup):
        sink = BackgroundWriter(base)
        within(120, lambda: (sink.add_episode(frames(), "t"), sink.finalize()))
    assert log.read_text() == "child started\n"


def test_the_fork_server_has_no_thread_beyond_its_imports_native_ones(tmp_path):
    """The server's only threads besides its main one are among those a bare import of the
    same modules starts (OpenBLAS's pool, jemalloc's purger: native, with fork handlers)."""
    from multiprocessing import forkserver

    from ndp_il.core.children import PRELOAD

    base = LeRobotWriter.create(tmp_path / "ds", fps=20, features=FEATURES)
    base.flush()
    BackgroundWriter(base).finalize()  # the server runs from here on, its imports done
    server = forkserver._forkserver._forkserver_pid
    assert server is not None and server != os.getpid()
    bare = subprocess.run([sys.executable, "-c", f"import os, {', '.join(PRELOAD)}; "
                           f"print(len(os.listdir('/proc/self/task')))"],
                          capture_output=True, text=True, check=True)
    # at most: a native pool may start its threads lazily (seen: 2 in the server, 3 bare)
    assert len(os.listdir(f"/proc/{server}/task")) <= int(bare.stdout)


def test_a_writer_that_stops_answering_is_one_line_naming_it_and_is_stopped(tmp_path,
                                                                             monkeypatch):
    import signal

    monkeypatch.setenv("NDP_IL_CHILD_STALL_S", "2")
    base = LeRobotWriter.create(tmp_path / "ds", fps=20, features=FEATURES)
    base.flush()
    sink = BackgroundWriter(base)
    sink.add_episode(frames(), "t")
    sink.flush()
    os.kill(sink._process.pid, signal.SIGSTOP)  # as blocked on a lock: no CPU, no answer
    began = time.monotonic()
    with pytest.raises(DatasetWriteError) as caught:
        within(60, lambda: (sink.add_episode(frames(), "t"), sink.flush()))
    message = str(caught.value)
    assert message.startswith(f"writing the dataset failed (the dataset writer process "
                              f"(pid {sink._process.pid}) stopped answering while ")
    assert "no CPU used for 2 s (blocked), so it was stopped" in message
    assert "\n" not in message and time.monotonic() - began < 30
    assert sink._process.exitcode == -signal.SIGKILL
    with pytest.raises(DatasetWriteError, match="ended \\(killed by SIGKILL\\)"):
        within(30, sink.finalize)  # no wait on the dead worker: the same failure, at once


def test_wait_ready_names_a_child_that_ended_without_answering():
    from ndp_il.core.children import Watched, child_context

    context = child_context()
    parent_end, child_end = context.Pipe()
    process = context.Process(target=os._exit, args=(3,))
    process.start()
    child_end.close()
    child = Watched(process, parent_end, "the test child", "doing nothing")
    child.begin("waiting to exit")
    process.join(30)
    with pytest.raises(NdpError, match=rf"^the test child \(pid {process.pid}\) ended "
                                       r"\(exit code 3\) while waiting to exit$"):
        for ready in wait_ready([child]):  # ready: the end of its pipe
            try:
                ready.connection.recv()
            except EOFError:
                raise child.exited() from None


@pytest.mark.slow
def test_a_script_without_a_main_guard_collects_with_workers_and_a_writer(tmp_path):
    """Children do not re-run the caller's script (which would collect again in each)."""
    script = tmp_path / "collect_pick.py"
    script.write_text(f"""
import numpy as np
from ndp_il.collection.collect import collect

class Zero:  # a policy source defined in the script itself
    task, camera = "pick", None

    def build(self, env):
        from ndp_il.envs.runner import ActingPolicy
        return ActingPolicy(lambda s: np.zeros(7, np.float32))

print("collected", collect("pick", r"{tmp_path / 'ds'}", 3, Zero(), max_steps=4,
                           workers=2, progress=False)["episodes"])
""")
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ["collected 3"]
    assert LeRobotWriter.open(tmp_path / "ds").meta.total_episodes == 3


def test_a_policy_that_cannot_be_sent_is_refused_in_one_line():
    lock = threading.Lock()

    def holds_a_lock(s):
        with lock:
            return np.zeros(7, np.float32)

    with pytest.raises(NdpError, match=r"^the policy cannot be sent to worker processes "
                                       r"\(cannot pickle '_thread.lock' object\): run it with "
                                       r"one worker"):
        run_episodes(LoadedPolicy("pick", holds_a_lock), [1, 2], workers=2)
