"""Collection on a full disk, resume of damaged datasets, contradictory resume options.

A "small disk" is a real tmpfs mounted for the test where ``mount`` works (as root), else a
folder on the ordinary file system whose data writes start failing with ``ENOSPC`` after a
number of row groups (the failure is injected into pyarrow's parquet writer, here and, by
:func:`~ndp_il.core.children.children_run_first`, in the background writer's process). Either
way the test runs.
"""

import contextlib
import errno
import json
import os
import re
import shutil
import subprocess
import sys
import uuid

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.collection.collect import collect
from ndp_il.core.children import children_run_first
from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.data.reader import read_columns, read_layout, vector_frames
from ndp_il.data.validate import validate_dataset

KEPT = re.compile(r"^writing the dataset failed \(No space left on device\); (\d+) episodes? "
                  r"kept in (.+), continue with resume=True$")


def policy(obs):
    """A deterministic function of the observation (so episodes differ by seed)."""
    return np.tanh(np.asarray(obs[:7], np.float32))


class SmallDisk:
    """A folder whose file system fills up: a tmpfs of ``size_kb``, else injected ENOSPC.

    Args:
        folder: where to mount it.
        monkeypatch: the test's monkeypatch (for the injected fault).
        size_kb: tmpfs size.
        data_writes: with injection, data row groups written before the disk is "full".
    """

    def __init__(self, folder, monkeypatch, size_kb, data_writes):
        self.path = folder
        folder.mkdir()
        try:
            self.mounted = not os.environ.get("NDP_IL_TEST_NO_MOUNT") and subprocess.run(
                ["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(folder)],
                capture_output=True).returncode == 0
        except OSError:  # no mount command
            self.mounted = False
        self.full = True
        self._children = contextlib.ExitStack()
        if not self.mounted:
            writes = [0]
            original = pq.ParquetWriter.write_table

            def write_table(writer, table, *args, **kwargs):
                if self.full and "/data/chunk-" in str(writer.where):
                    writes[0] += 1
                    if writes[0] > data_writes:
                        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                return original(writer, table, *args, **kwargs)

            monkeypatch.setattr(pq.ParquetWriter, "write_table", write_table)

            def inject():  # in a child (the background writer): the same fault from its start
                pq.ParquetWriter.write_table = write_table

            self._children.enter_context(children_run_first(inject))

    def grow(self):
        """Make room: a bigger tmpfs (same files), or no more injected failures."""
        if self.mounted:
            subprocess.run(["mount", "-o", "remount,size=65536k", str(self.path)], check=True)
        self.full = False
        self._children.close()

    def unmount(self):
        self._children.close()
        if self.mounted:
            subprocess.run(["umount", "-l", str(self.path)], check=False)


@pytest.fixture
def small_disk(tmp_path, monkeypatch):
    disks = []

    def make(size_kb, data_writes):
        disks.append(SmallDisk(tmp_path / f"disk{len(disks)}", monkeypatch, size_kb,
                               data_writes))
        return disks[-1]

    yield make
    for disk in disks:
        disk.unmount()


def frames_of(root):
    layout = read_layout(root)
    columns = read_columns(layout, ["observation.state", "action", "episode_seed"])
    return {name: vector_frames(column, "float64") for name, column in columns.items()}


def seeds_of(root):
    return json.loads((root / "meta/ndp_il.json").read_text())["episode_seeds"]


@pytest.mark.slow
@pytest.mark.parametrize("background", [True, False], ids=["worker", "in-process"])
def test_a_full_disk_keeps_the_flushed_episodes_and_resume_completes(tmp_path, small_disk,
                                                                     background):
    disk = small_disk(256, data_writes=5)
    out = disk.path / "ds"
    options = {"max_steps": 10, "flush_every": 2, "progress": False, "seed": 3,
               "background_writer": background}
    with pytest.raises(NdpError) as caught:
        collect("pick", out, 20, policy, **options)
    message = str(caught.value)
    found = KEPT.match(message)
    assert found, message
    kept = int(found.group(1))
    assert found.group(2) == str(out) and "\n" not in message
    assert 2 <= kept < 20 and kept % 2 == 0  # whole flushes only
    assert validate_dataset(out) == []
    assert read_layout(out).num_episodes == kept
    ds = LeRobotDataset("local/x", root=out, video_backend=video_backend())
    assert ds.num_episodes == kept and ds.num_frames == 10 * kept
    assert json.loads((out / "meta/stats.json").read_text())["action"]["count"] == [10 * kept]
    meta = json.loads((out / "meta/ndp_il.json").read_text())
    assert meta["episode_seeds"] == list(range(3, 3 + kept)) and meta["next_attempt"] == kept

    disk.grow()
    summary = collect("pick", out, 20, policy, resume=True, **{
        k: v for k, v in options.items() if k != "seed"})
    assert (summary["episodes"], summary["new_episodes"]) == (20, 20 - kept)
    assert (summary["frames"], summary["new_frames"]) == (200, 10 * (20 - kept))
    whole = tmp_path / "whole"
    collect("pick", whole, 20, policy, **options)
    assert seeds_of(out) == seeds_of(whole) == list(range(3, 23))
    a, b = frames_of(out), frames_of(whole)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
    for name in ("meta/info.json", "meta/stats.json"):
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name


@pytest.mark.parametrize("background", [True, False], ids=["worker", "in-process"])
def test_nothing_kept_on_a_full_disk_leaves_no_dataset(small_disk, background):
    disk = small_disk(40, data_writes=0)
    out = disk.path / "ds"
    with pytest.raises(NdpError, match=r"^writing the dataset failed \(No space left on "
                                       r"device\); 0 episodes kept, .* removed$"):
        collect("pick", out, 20, policy, max_steps=10, flush_every=2, progress=False,
                background_writer=background)
    assert not out.exists()


@pytest.mark.slow
def test_a_full_disk_with_video_keeps_loadable_episodes(small_disk):
    disk = small_disk(640, data_writes=3)
    out = disk.path / "ds"
    with pytest.raises(NdpError) as caught:
        collect("pick", out, 30, policy, video=True, max_steps=2, flush_every=1,
                progress=False)
    found = KEPT.match(str(caught.value))
    assert found, str(caught.value)
    kept = int(found.group(1))
    assert kept >= 1
    info = json.loads((out / "meta/info.json").read_text())
    stats = json.loads((out / "meta/stats.json").read_text())
    assert info["total_episodes"] == kept and "observation.images.side" in stats
    ds = LeRobotDataset("local/x", root=out, video_backend=video_backend())
    assert ds.num_episodes == kept
    image = ds[ds.num_frames - 1]["observation.images.side"]
    assert image.shape == (3, 240, 320) and float(image.std()) > 0
    assert validate_dataset(out) == []


# ------------------------------------------------------------------------- damaged datasets
@pytest.fixture(scope="module")
def small_collection(tmp_path_factory):
    """A finished 3-episode collection (seed 4, 5 steps per episode), copied per test."""
    root = tmp_path_factory.mktemp("collections") / "base"
    collect("pick", root, 3, policy, seed=4, max_steps=5, progress=False)
    return root


@pytest.fixture
def collection(small_collection, tmp_path):
    root = tmp_path / f"c{uuid.uuid4().hex[:6]}"
    shutil.copytree(small_collection, root)
    return root


@pytest.mark.parametrize(("damage", "message"), [
    ("info", r"not a valid dataset \(meta/info.json is missing\)"),
    ("episodes", r"not a valid dataset \(no episode metadata"),
    ("data", r"not a valid dataset \(.*data/chunk-000/file-000.parquet"),
    ("empty", r"holds no episodes yet; start again with overwrite=True"),
])
def test_resume_refuses_a_damaged_dataset_in_one_line(collection, monkeypatch, damage,
                                                      message):
    def no_hub(*args, **kwargs):
        raise AssertionError("tried to reach the Hugging Face Hub")

    monkeypatch.setattr("huggingface_hub.snapshot_download", no_hub)
    if damage == "info":
        (collection / "meta/info.json").unlink()
    elif damage == "episodes":
        shutil.rmtree(collection / "meta/episodes")
    elif damage == "data":
        data = collection / "data/chunk-000/file-000.parquet"
        data.write_bytes(data.read_bytes()[:200])
    else:
        info = json.loads((collection / "meta/info.json").read_text())
        info.update(total_episodes=0, total_frames=0)
        (collection / "meta/info.json").write_text(json.dumps(info))
        shutil.rmtree(collection / "meta/episodes")
        shutil.rmtree(collection / "data")
    with pytest.raises(NdpError, match=message) as caught:
        collect("pick", collection, 5, policy, resume=True, progress=False)
    assert "\n" not in str(caught.value) and str(caught.value).startswith("cannot resume")


@pytest.mark.slow
def test_resume_after_an_in_process_sigkill_drops_the_unfinished_file(tmp_path):
    script = f"""
import os, signal, numpy as np
from ndp_il.collection.collect import collect
calls = [0]
def policy(obs):
    calls[0] += 1
    if calls[0] == 5 * 3 + 2:  # inside the 4th episode: the 3rd is in an unfinished file
        os.kill(os.getpid(), signal.SIGKILL)
    return np.tanh(np.asarray(obs[:7], np.float32))
collect("pick", r"{tmp_path / 'killed'}", 5, policy, seed=4, max_steps=5, flush_every=2,
        background_writer=False, progress=False)
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode == -9
    killed = tmp_path / "killed"
    assert len(list((killed / "data").rglob("*.parquet"))) == 2  # one without a footer
    collect("pick", killed, 5, policy, resume=True, progress=False, background_writer=False)
    collect("pick", tmp_path / "whole", 5, policy, seed=4, max_steps=5, flush_every=2,
            progress=False)
    assert seeds_of(killed) == seeds_of(tmp_path / "whole") == [4, 5, 6, 7, 8]
    assert validate_dataset(killed) == []
    np.testing.assert_array_equal(frames_of(killed)["observation.state"],
                                  frames_of(tmp_path / "whole")["observation.state"])


# -------------------------------------------------------------------------- resume options
@pytest.mark.parametrize(("options", "message"), [
    ({"seed": 5}, "seed 5 contradicts the collection being resumed (seed 4)"),
    ({"max_steps": 7}, "max_steps 7 contradicts the collection being resumed (max_steps 5)"),
    ({"only_success": True},
     "only_success on contradicts the collection being resumed (only_success off)"),
    ({"stop_after_success": 3},
     "stop_after_success 3 contradicts the collection being resumed (stop_after_success "
     "off)"),
    ({"overwrite": True}, "resume=True and overwrite=True contradict each other"),
    ({"video": True}, "video=True contradicts the collection being resumed: "),
    ({"video": True}, "was collected without video; resume it without video=True"),
    ({"camera": "side"}, "camera contradicts the collection being resumed: "),
    ({"image_format": "png"}, "image_format contradicts the collection being resumed: "),
])
def test_resume_refuses_contradicting_options(collection, options, message):
    before = (collection / "meta/ndp_il.json").read_bytes()
    with pytest.raises(NdpError, match=re.escape(message)):
        collect("pick", collection, 5, policy, resume=True, progress=False, **options)
    assert (collection / "meta/ndp_il.json").read_bytes() == before
    assert read_layout(collection).num_episodes == 3


@pytest.mark.slow
def test_resume_takes_the_recorded_options_and_accepts_equal_ones(collection):
    summary = collect("pick", collection, 4, policy, resume=True, progress=False,
                      stop_after_success=-1)
    assert summary["frames"] == 20 and summary["new_frames"] == 5  # max_steps 5 recorded
    collect("pick", collection, 5, policy, resume=True, progress=False, seed=4, max_steps=5,
            only_success=False)
    assert seeds_of(collection) == [4, 5, 6, 7, 8]


@pytest.mark.parametrize(("options", "message"), [
    ({"seed": -1}, "seed must be >= 0, got -1"),
    ({"max_steps": 0}, "max_steps must be between 1 and 50 (the episode length of pick), "
                       "got 0"),
    ({"max_steps": 51}, "max_steps must be between 1 and 50"),
    ({"stop_after_success": -7},
     "stop_after_success must be >= 0 (or -1 for the default), got -7"),
    ({"camera": "side"}, "camera side needs video=True"),
    ({"image_format": "png"}, "image_format png needs video=True"),
    ({"video": True, "image_format": "gif"},
     "image_format must be one of video, png, got 'gif'"),
    ({"video": True, "camera": "nosuchcam"},
     "unknown camera 'nosuchcam'; choose one of side, front, wide"),
])
def test_bad_options_are_refused_before_anything_is_written(tmp_path, options, message):
    with pytest.raises(NdpError, match=re.escape(message)):
        collect("pick", tmp_path / "ds", 1, policy, progress=False, **options)
    assert not (tmp_path / "ds").exists()


def test_a_meta_world_camera_is_checked_against_the_model(tmp_path):
    with pytest.raises(NdpError, match=r"unknown camera 'nosuchcam'; choose one of .*corner"):
        collect("push", tmp_path / "ds", 1, lambda obs: np.zeros(4), video=True, camera="nosuchcam",
                progress=False)


@pytest.mark.slow
def test_a_camera_collection_resumes_with_its_stream_when_video_is_not_given(tmp_path):
    from ndp_il.cli import build_parser

    out = tmp_path / "v"
    collect("pick", out, 1, policy, video=True, camera="front", image_format="png",
            max_steps=2, progress=False)
    before = read_layout(out).features
    collect("pick", out, 2, policy, resume=True, progress=False)  # stream, camera, format kept
    assert read_layout(out).num_episodes == 2 and read_layout(out).features == before
    assert before["observation.images.front"]["dtype"] == "image"
    assert validate_dataset(out) == []
    with pytest.raises(NdpError, match=re.escape(
            "video=False contradicts the collection being resumed: ")):
        collect("pick", out, 3, policy, video=False, resume=True, progress=False)
    # the command line passes "not given" when --video is left out
    assert build_parser().parse_args(["collect", "--task", "pick"]).video is None


@pytest.mark.slow
def test_the_camera_is_recorded_and_kept_on_resume(tmp_path):
    out = tmp_path / "v"
    collect("pick", out, 1, policy, video=True, camera="front", max_steps=2, progress=False)
    assert json.loads((out / "meta/ndp_il.json").read_text())["camera"] == "front"
    assert "observation.images.front" in read_layout(out).features
    with pytest.raises(NdpError, match=re.escape(
            "camera side contradicts the collection being resumed (camera front)")):
        collect("pick", out, 2, policy, video=True, camera="side", resume=True, progress=False)
    collect("pick", out, 2, policy, video=True, resume=True, progress=False)
    assert read_layout(out).num_episodes == 2


@pytest.mark.slow
def test_the_image_format_is_recorded_and_kept_on_resume(tmp_path):
    out = tmp_path / "png"
    collect("pick", out, 1, policy, video=True, image_format="png", max_steps=2,
            progress=False)
    assert json.loads((out / "meta/ndp_il.json").read_text())["image_format"] == "png"
    assert read_layout(out).features["observation.images.side"]["dtype"] == "image"
    with pytest.raises(NdpError, match=re.escape(
            "image_format video contradicts the collection being resumed (image_format "
            "png)")):
        collect("pick", out, 2, policy, video=True, image_format="video", resume=True,
                progress=False)
    collect("pick", out, 2, policy, video=True, resume=True, progress=False)
    assert read_layout(out).num_episodes == 2
    assert read_layout(out).features["observation.images.side"]["dtype"] == "image"

    legacy = tmp_path / "video"  # default video; a record without image_format (older)
    collect("pick", legacy, 1, policy, video=True, max_steps=2, progress=False)
    assert read_layout(legacy).features["observation.images.side"]["dtype"] == "video"
    meta = json.loads((legacy / "meta/ndp_il.json").read_text())
    del meta["image_format"]
    (legacy / "meta/ndp_il.json").write_text(json.dumps(meta))
    with pytest.raises(NdpError, match=re.escape("(image_format video)")):
        collect("pick", legacy, 2, policy, video=True, image_format="png", resume=True,
                progress=False)
    collect("pick", legacy, 2, policy, video=True, image_format="video", resume=True,
            progress=False)
    assert json.loads((legacy / "meta/ndp_il.json").read_text())["image_format"] == "video"
    assert validate_dataset(legacy) == []


@pytest.mark.slow
def test_resume_drops_video_files_an_interrupted_flush_left(tmp_path):
    out = tmp_path / "v"
    collect("pick", out, 1, policy, video=True, max_steps=3, progress=False)
    folder = out / "videos" / "observation.images.side" / "chunk-000"
    shutil.copy(folder / "file-000.mp4", folder / "file-001.mp4")  # joined, never recorded
    (out / ".video-parts-abc").mkdir()
    (out / ".video-parts-abc" / "part.mp4").write_bytes(b"half")
    collect("pick", out, 2, policy, video=True, resume=True, progress=False)
    assert not (out / ".video-parts-abc").exists()
    assert validate_dataset(out) == [] and read_layout(out).num_episodes == 2
    ds = LeRobotDataset("local/x", root=out, video_backend=video_backend())
    assert len(ds) == 6 and float(ds[5]["observation.images.side"].std()) > 0


@pytest.mark.slow
def test_a_failed_metadata_write_keeps_the_episodes_and_resume_reconciles(tmp_path,
                                                                          monkeypatch):
    import ndp_il.collection.collect as module

    real = module.replace_text
    calls = [0]

    def full_after_the_first(path, text):  # the record at the first flush finds a full disk
        calls[0] += 1
        if calls[0] > 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(path, text)

    monkeypatch.setattr(module, "replace_text", full_after_the_first)
    out = tmp_path / "ds"
    with pytest.raises(NdpError, match=re.escape(
            f"writing the dataset failed (No space left on device); 2 episodes kept in {out}, "
            f"continue with resume=True")):
        collect("pick", out, 6, policy, seed=1, max_steps=5, flush_every=2, progress=False)
    assert read_layout(out).num_episodes == 2
    monkeypatch.undo()
    collect("pick", out, 6, policy, resume=True, progress=False)
    assert seeds_of(out) == [1, 2, 3, 4, 5, 6]
    assert validate_dataset(out) == []


def tree_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.mark.slow
@pytest.mark.parametrize("background", [True, False], ids=["worker", "in-process"])
def test_an_overwrite_that_fills_the_disk_keeps_the_old_dataset(small_disk, background):
    disk = small_disk(256, data_writes=2)
    out = disk.path / "ds"
    collect("pick", out, 2, policy, max_steps=10, flush_every=2, progress=False, seed=3,
            background_writer=background)
    before = tree_bytes(out)
    with pytest.raises(NdpError, match=r"^writing the dataset failed \(No space left on "
                                       r"device\); the existing .*ds is kept$"):
        collect("pick", out, 40, policy, max_steps=10, flush_every=2, progress=False,
                seed=50, overwrite=True, background_writer=background)
    assert tree_bytes(out) == before
    assert sorted(p.name for p in disk.path.iterdir()) == ["ds"]  # no temporary left


def test_an_overwrite_that_gives_up_keeps_the_old_dataset(tmp_path):
    out = tmp_path / "ds"
    collect("pick", out, 2, policy, max_steps=10, progress=False, seed=3)
    before = tree_bytes(out)
    with pytest.raises(NdpError, match=r"gave up after 4 attempts: 0 of 2 .*the existing "
                                       r".*ds is kept$"):
        collect("pick", out, 2, policy, max_steps=1, only_success=True, max_attempts=4,
                overwrite=True, progress=False)
    assert tree_bytes(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    summary = collect("pick", out, 3, policy, max_steps=10, progress=False, seed=7,
                      overwrite=True)  # a complete replacement is swapped in
    assert summary["episodes"] == 3 and seeds_of(out) == [7, 8, 9]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


# -------------------------------------------------------------- stopped while setting up
@pytest.mark.parametrize("where", ["creating the dataset", "starting the writer"])
def test_a_stop_while_a_new_collection_sets_up_leaves_no_dataset(tmp_path, monkeypatch, where):
    """Ctrl-C (or a kill, which stops as Ctrl-C) before the first episode: nothing is left,
    not an empty dataset that fails validation."""
    from ndp_il.data import writer_process
    from ndp_il.data.writer import LeRobotWriter

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    if where == "creating the dataset":
        monkeypatch.setattr(LeRobotWriter, "flush", interrupted)
    else:  # a cold fork server can take many seconds to start the writer
        monkeypatch.setattr(writer_process.BackgroundWriter, "__init__", interrupted)
    closed = []
    import ndp_il.collection.collect as collect_module

    make_env = collect_module.make_env

    def tracked_env(*args, **kwargs):
        env = make_env(*args, **kwargs)
        close = env.close
        env.close = lambda: (closed.append(True), close())
        return env

    monkeypatch.setattr(collect_module, "make_env", tracked_env)
    out = tmp_path / "new"
    with pytest.raises(KeyboardInterrupt):
        collect("pick", out, 3, policy, seed=0, max_steps=5, background_writer=True,
                progress=False)
    assert not out.exists() and closed


def test_a_stop_while_a_resumed_collection_sets_up_keeps_it(tmp_path, monkeypatch):
    from ndp_il.data import writer_process

    out = tmp_path / "old"
    collect("pick", out, 2, policy, seed=0, max_steps=5, progress=False)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer_process.BackgroundWriter, "__init__", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collect("pick", out, 4, policy, resume=True, background_writer=True, progress=False)
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert validate_dataset(out) == []
