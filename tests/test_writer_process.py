import errno
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.collection.collect import collect
from ndp_il.core.atomic import lock_path, output_locked, wait_for_output
from ndp_il.core.children import children_run_first
from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.data.validate import validate_dataset
from ndp_il.data.writer import DatasetWriteError, LeRobotWriter
from ndp_il.data.writer_process import BackgroundWriter

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
}


def episodes(n=5, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        length = 20 + 3 * i
        out.append({
            "observation.state": rng.normal(size=(length, 3)).astype(np.float32),
            "action": rng.normal(size=(length, 2)).astype(np.float32),
            "next.success": rng.random((length, 1)) < 0.5,
        })
    return out


def write(root, sink_factory):
    base = LeRobotWriter.create(root, fps=20, features=FEATURES)
    base.flush()
    sink = sink_factory(base)
    for i, frames in enumerate(episodes()):
        sink.add_episode(frames, f"task {i % 2}")
        if i == 1:
            sink.flush()
    sink.finalize()


def tables(root):
    return {str(p.relative_to(root)): pq.read_table(p) for p in sorted(root.glob("**/*.parquet"))}


def test_background_writer_writes_what_the_writer_writes_in_process(tmp_path):
    write(tmp_path / "inline", lambda w: w)
    write(tmp_path / "worker", BackgroundWriter)
    a, b = tables(tmp_path / "inline"), tables(tmp_path / "worker")
    assert a.keys() == b.keys() and len(a) >= 3  # data, episodes and tasks files
    for name in a:
        assert a[name].equals(b[name]), name
    for name in ("meta/info.json", "meta/stats.json"):
        assert (tmp_path / "inline" / name).read_bytes() == \
            (tmp_path / "worker" / name).read_bytes(), name
    ds = LeRobotDataset("local/x", root=tmp_path / "worker", video_backend=video_backend())
    assert ds.num_episodes == 5


def test_background_writer_rejects_bad_episodes_in_the_caller(tmp_path):
    base = LeRobotWriter.create(tmp_path / "ds", fps=20, features=FEATURES)
    base.flush()
    with BackgroundWriter(base) as sink:
        bad = dict(episodes(1)[0])
        bad["action"] = bad["action"].astype(np.float64)
        with pytest.raises(NdpError, match="action"):
            sink.add_episode(bad, "t")
        bad["action"] = np.full((20, 2), np.nan, np.float32)
        with pytest.raises(NdpError, match="NaN"):
            sink.add_episode(bad, "t")
        assert sink.add_episode(episodes(1)[0], "t") == 0
    with pytest.raises(NdpError, match="closed"):
        sink.add_episode(episodes(1)[0], "t")
    sink.finalize()  # idempotent


def test_a_failure_in_the_worker_is_reported_at_the_next_flush(tmp_path):
    root = tmp_path / "ds"
    base = LeRobotWriter.create(root, fps=20, features=FEATURES)
    base.flush()
    sink = BackgroundWriter(base)
    shutil.rmtree(root)
    root.write_text("not a folder")  # the worker cannot create its data file
    sink.add_episode(episodes(1)[0], "t")
    with pytest.raises(NdpError, match="writing the dataset failed"):
        sink.flush()
    with pytest.raises(NdpError, match="writing the dataset failed"):
        sink.finalize()


@pytest.mark.slow
def test_sigkill_of_the_collector_loses_no_completed_episode_and_resume_continues(tmp_path):
    script = f"""
import os, signal, numpy as np
from ndp_il.collection.collect import collect
from ndp_il.core.atomic import lock_path, output_locked, wait_for_output
from ndp_il.core.children import children_run_first
calls = [0]
def policy(obs):
    calls[0] += 1
    if calls[0] == 50 * 3 + 7:  # inside the 4th episode, before any periodic flush
        os.kill(os.getpid(), signal.SIGKILL)
    return np.full(7, 0.1 * (calls[0] // 50 % 3), np.float32)
collect("pick", r"{tmp_path / 'killed'}", 5, policy, seed=4, progress=False,
        background_writer=True)
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode == -9
    assert wait_for_output(tmp_path / "killed", 120)  # the writer finishes on its own
    ds = LeRobotDataset("local/x", root=tmp_path / "killed", video_backend=video_backend())
    assert ds.num_episodes == 3 and ds.num_frames == 150

    def policy(obs, calls=[150]):  # noqa: B006 - continues the killed run's call count
        calls[0] += 1
        return np.full(7, 0.1 * (calls[0] // 50 % 3), np.float32)

    collect("pick", tmp_path / "killed", 5, policy, seed=4, resume=True, progress=False)
    meta = json.loads((tmp_path / "killed" / "meta/ndp_il.json").read_text())
    assert meta["episode_seeds"] == [4, 5, 6, 7, 8] and meta["next_attempt"] == 5


@pytest.mark.slow
def test_a_writer_finishing_after_its_collector_died_holds_the_output(tmp_path):
    out = tmp_path / "killed"
    script = f"""
import os, signal, time, numpy as np
from ndp_il.collection.collect import collect
from ndp_il.core.atomic import lock_path, output_locked, wait_for_output
from ndp_il.core.children import children_run_first

def slow_flush():  # in the writer: each flush takes 4 s longer
    from ndp_il.data import writer
    flush = writer.LeRobotWriter.flush
    def slowly(self):
        time.sleep(4)
        flush(self)
    writer.LeRobotWriter.flush = slowly

calls = [0]
def policy(obs):
    calls[0] += 1
    if calls[0] == 50 * 3 + 7:  # inside the 4th episode, before any periodic flush
        os.kill(os.getpid(), signal.SIGKILL)
    return np.zeros(7, np.float32)
with children_run_first(slow_flush):
    collect("pick", r"{out}", 5, policy, seed=4, progress=False, background_writer=True)
"""
    with open(tmp_path / "stderr", "w") as stderr:  # not a pipe: the writer would hold it
        result = subprocess.run([sys.executable, "-c", script], stdout=subprocess.DEVNULL,
                                stderr=stderr)
    assert result.returncode == -9, (tmp_path / "stderr").read_text()
    deadline = time.monotonic() + 4
    while "dataset writer" not in lock_path(out).read_text():  # it names itself at once
        assert time.monotonic() < deadline, lock_path(out).read_text()
        time.sleep(0.05)
    assert output_locked(out)
    with pytest.raises(NdpError, match="is being written by ndp-il's dataset writer") as caught:
        collect("pick", out, 5, lambda obs: np.zeros(7, np.float32), seed=4, resume=True,
                progress=False)  # a second writer would interleave its files with it
    assert "\n" not in str(caught.value)
    assert wait_for_output(out, 120)
    assert validate_dataset(out) == []
    assert LeRobotDataset("local/x", root=out, video_backend=video_backend()).num_episodes == 3


def test_a_queued_flush_reports_a_failure_later(tmp_path):
    root = tmp_path / "ds"
    base = LeRobotWriter.create(root, fps=20, features=FEATURES)
    base.flush()
    sink = BackgroundWriter(base)
    sink.add_episode(episodes(1)[0], "t")
    sink.flush(wait=False)  # fine: returns at once
    sink.flush()
    shutil.rmtree(root)
    root.write_text("not a folder")
    sink.add_episode(episodes(1)[0], "t")
    sink.flush(wait=False)
    with pytest.raises(NdpError, match="writing the dataset failed"):
        sink.finalize()


@pytest.mark.slow
def test_resume_redoes_episodes_the_record_claimed_but_the_data_lacks(tmp_path):
    def policy(obs):
        return np.zeros(7, np.float32)

    collect("pick", tmp_path / "ds", 3, policy, seed=10, progress=False)
    meta_path = tmp_path / "ds" / "meta/ndp_il.json"
    meta = json.loads(meta_path.read_text())
    meta["episode_seeds"].append(13)  # as if a queued flush never finished
    meta["next_attempt"] = 4
    meta_path.write_text(json.dumps(meta))
    collect("pick", tmp_path / "ds", 5, policy, seed=10, resume=True, progress=False)
    meta = json.loads(meta_path.read_text())
    assert meta["episode_seeds"] == [10, 11, 12, 13, 14] and meta["next_attempt"] == 5


def test_a_full_disk_in_the_worker_rolls_back_and_says_how_many_episodes_were_kept(tmp_path):
    writes = [0]
    original = pq.ParquetWriter.write_table

    def write_table(writer, table, *args, **kwargs):  # the 4th data row group fills the disk
        if "/data/chunk-" in str(writer.where):
            writes[0] += 1
            if writes[0] == 4:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return original(writer, table, *args, **kwargs)

    def inject():
        pq.ParquetWriter.write_table = write_table

    root = tmp_path / "ds"
    base = LeRobotWriter.create(root, fps=20, features=FEATURES)
    base.flush()
    with children_run_first(inject):  # the fault is in the worker only
        sink = BackgroundWriter(base)
    for i, frames in enumerate(episodes()):
        sink.add_episode(frames, "t")
        if i == 1:
            sink.flush()  # episodes 0 and 1 are safe; 2 is lost with 3
    with pytest.raises(DatasetWriteError) as caught:
        sink.finalize()
    assert str(caught.value) == (f"writing the dataset failed (No space left on device); "
                                 f"2 episodes kept in {root}")
    assert caught.value.kept == 2
    assert validate_dataset(root) == []
    ds = LeRobotDataset("local/x", root=root, video_backend=video_backend())
    assert ds.num_episodes == 2 and ds.num_frames == 20 + 23
    assert json.loads((root / "meta/stats.json").read_text())["action"]["count"] == [43]
    assert sorted(p.name for p in (root / "data/chunk-000").iterdir()) == ["file-000.parquet"]


def test_a_ctrl_c_during_a_blocked_send_neither_cuts_the_message_nor_hangs_the_finish(tmp_path):
    """The worker is stopped so the send of a large episode blocks on a full pipe; Ctrl-C comes
    in the middle of it. The episode is still sent whole, the interrupt follows, and the
    finish (run in a thread so that a hang fails the test) writes the dataset."""
    import signal
    import threading

    base = LeRobotWriter.create(tmp_path / "ds", fps=20, features=FEATURES)
    base.flush()
    sink = BackgroundWriter(base)
    rng = np.random.default_rng(0)
    length = 40_000  # far more than a pipe holds
    frames = {"observation.state": rng.normal(size=(length, 3)).astype(np.float32),
              "action": rng.normal(size=(length, 2)).astype(np.float32),
              "next.success": np.zeros((length, 1), dtype=bool)}
    worker = sink._process.pid
    os.kill(worker, signal.SIGSTOP)
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    threading.Timer(1.5, os.kill, (worker, signal.SIGCONT)).start()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
    try:
        with pytest.raises(KeyboardInterrupt):
            sink.add_episode(frames, "t")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert sink.total_episodes == 1
    finish = threading.Thread(target=sink.finalize, daemon=True)
    finish.start()
    finish.join(timeout=60)
    assert not finish.is_alive(), "finalize hangs: the worker got half a message"
    ds = LeRobotDataset("local/x", root=tmp_path / "ds", video_backend=video_backend())
    assert ds.num_episodes == 1 and ds.num_frames == length
