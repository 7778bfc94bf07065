import pytest

from ndp_il.core.atomic import atomic_output
from ndp_il.core.errors import NdpError


def written_folder(path, files):
    """A folder output as ndp-il writes one (through atomic_output, so with its manifest)."""
    with atomic_output(path, kind="folder") as tmp:
        tmp.mkdir()
        for name, text in files.items():
            (tmp / name).write_text(text)
    return path


def test_atomic_output_writes_file_and_refuses_existing(tmp_path):
    out = tmp_path / "a" / "result.txt"
    with atomic_output(out) as tmp:
        assert not out.exists()
        tmp.write_text("new")
    assert out.read_text() == "new"
    with pytest.raises(NdpError, match="already exists"), atomic_output(out) as tmp:
        tmp.write_text("never")
    assert out.read_text() == "new"


def test_atomic_output_keeps_old_result_when_writer_fails(tmp_path):
    out = written_folder(tmp_path / "folder", {"keep.txt": "old"})
    with pytest.raises(RuntimeError), atomic_output(out, overwrite=True) as tmp:
        tmp.mkdir()
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("writer crashed")
    assert (out / "keep.txt").read_text() == "old"
    assert not (out / "half.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["folder"]  # no temp left behind


def test_atomic_output_replaces_folder_with_overwrite(tmp_path):
    out = written_folder(tmp_path / "folder", {"old.txt": "old"})
    with atomic_output(out, overwrite=True) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [".ndp-il-output.json", "new.txt"]


def test_overwrite_never_deletes_what_ndp_il_did_not_write(tmp_path):
    from ndp_il.core.atomic import check_output

    out = written_folder(tmp_path / "videos", {"episode_0.mp4": "v"})
    (out / "notes.txt").write_text("mine")  # the user's own file, added later
    with pytest.raises(NdpError, match=r"holds files ndp-il did not write \(notes.txt\)"):
        check_output(out, overwrite=True, kind="folder")
    with pytest.raises(NdpError, match="did not write"), \
            atomic_output(out, overwrite=True, kind="folder") as tmp:
        tmp.mkdir()
    plain = tmp_path / "plain"  # a folder ndp-il never wrote
    plain.mkdir()
    (plain / "a.txt").write_text("a")
    with pytest.raises(NdpError, match="did not write"):
        check_output(plain, overwrite=True, kind="folder")
    assert (out / "notes.txt").read_text() == "mine" and (plain / "a.txt").read_text() == "a"
    (out / "notes.txt").unlink()  # only ndp-il's files left: replaceable
    assert check_output(out, overwrite=True, kind="folder") == out


def test_a_temporary_a_late_writer_recreated_is_removed_by_the_next_write(tmp_path):
    import os

    from ndp_il.core.atomic import OWNER_FILE

    out = tmp_path / "result"
    with pytest.raises(RuntimeError), atomic_output(out, kind="folder") as tmp:
        tmp.mkdir()
        leaked = tmp
        raise RuntimeError("writer crashed")
    # a writer object still alive writes after the removal: the folder is back, no owner.json
    leaked.mkdir(parents=True)
    (leaked / "late.parquet").write_text("late")
    assert not (leaked.parent / OWNER_FILE).exists()
    assert f".ndp-{os.getpid()}-" in leaked.parent.name
    with atomic_output(out, kind="folder") as tmp:
        tmp.mkdir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]


def test_overwrite_never_changes_kind_and_outputs_avoid_inputs(tmp_path):
    from ndp_il.core.atomic import check_output

    folder, file = tmp_path / "folder", tmp_path / "file.json"
    folder.mkdir()
    (folder / "keep").write_text("keep")
    file.write_text("{}")
    with pytest.raises(NdpError, match="is a folder; this command writes a file"):
        check_output(folder, overwrite=True, kind="file")
    with pytest.raises(NdpError, match="is a file; this command writes a folder"):
        check_output(file, overwrite=True, kind="folder")
    with pytest.raises(NdpError, match="is the input"):
        check_output(folder, overwrite=True, kind="folder", inputs=[folder])
    with pytest.raises(NdpError, match="is inside the input"):
        check_output(folder / "x.png", kind="file", inputs=[folder])
    with pytest.raises(NdpError, match="contains the input"):
        check_output(tmp_path, overwrite=True, kind="folder", inputs=[file])
    (tmp_path / "empty").mkdir()
    assert check_output(tmp_path / "empty", kind="folder") == tmp_path / "empty"
    assert (folder / "keep").read_text() == "keep" and file.read_text() == "{}"


def test_outputs_never_go_inside_datasets_or_checkpoints(tmp_path):
    from ndp_il.core.atomic import check_output

    dataset = tmp_path / "ds"
    (dataset / "meta").mkdir(parents=True)
    (dataset / "meta" / "info.json").write_text("{}")
    checkpoint = tmp_path / "ck"
    checkpoint.mkdir()
    (checkpoint / "config.json").write_text("{}")
    (checkpoint / "model.safetensors").write_text("")
    with pytest.raises(NdpError, match="inside the LeRobot dataset"):
        check_output(dataset / "sub" / "new", kind="folder")
    with pytest.raises(NdpError, match="inside the ndp-il checkpoint"):
        check_output(checkpoint / "report.json", kind="file")


def test_names_and_paths_too_long_are_refused(tmp_path):
    from ndp_il.core.atomic import check_output

    with pytest.raises(NdpError, match="is too long"):
        check_output(tmp_path / ("n" * 300), kind="folder")
    deep = tmp_path.joinpath(*["d" * 200] * 25)
    with pytest.raises(NdpError, match="path is too long"):
        check_output(deep, kind="folder")


def test_read_only_file_system_is_refused(tmp_path, small_filesystem, monkeypatch):
    import os

    from ndp_il.core.atomic import check_output

    folder = small_filesystem(64, read_only=True)
    if folder is None:  # no mount here: report the flag a read-only mount sets
        folder = tmp_path
        real = os.statvfs

        class ReadOnly:
            def __init__(self, result):
                self._result = result
                self.f_flag = result.f_flag | os.ST_RDONLY

        monkeypatch.setattr(os, "statvfs", lambda p: ReadOnly(real(p)))
    with pytest.raises(NdpError, match="read-only file system"):
        check_output(folder / "new", kind="folder")


def test_stale_temporaries_of_killed_writers_are_removed(tmp_path):
    import json
    import subprocess
    import sys

    from ndp_il.core.atomic import OWNER_FILE, remove_stale_temporaries

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    out = tmp_path / "result"
    stale = tmp_path / f".result.ndp-{dead_pid}-abc.tmp"
    stale.mkdir()
    (stale / OWNER_FILE).write_text(json.dumps({"name": "result", "pid": dead_pid}))
    (stale / "result").mkdir()
    (stale / "previous").mkdir()  # killed between the two renames of a replacement
    (stale / "previous" / "old.txt").write_text("old")
    (stale / "previous" / ".ndp-il-output.json").write_text('{"files": ["old.txt"]}')
    alive = tmp_path / ".result.ndp-1-abc.tmp"  # pid 1 is alive: not ours to remove
    alive.mkdir()
    (alive / OWNER_FILE).write_text(json.dumps({"name": "result", "pid": 1}))
    other = tmp_path / f".other.ndp-{dead_pid}-abc.tmp"  # another output's
    other.mkdir()
    (other / OWNER_FILE).write_text(json.dumps({"name": "other", "pid": dead_pid}))
    assert remove_stale_temporaries(out) == [stale]
    assert (out / "old.txt").read_text() == "old"  # the moved-aside output is back
    assert alive.exists() and other.exists() and not stale.exists()
    with atomic_output(out, overwrite=True, kind="folder") as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [".ndp-il-output.json", "new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [alive.name, other.name, "result"])


def test_a_failed_write_on_a_full_disk_keeps_the_old_output(tmp_path, small_filesystem):
    import errno

    folder = small_filesystem(200)
    base = folder if folder is not None else tmp_path / "plain"
    base.mkdir(exist_ok=True)
    out = base / "data.bin"
    out.write_bytes(b"old")
    with pytest.raises(NdpError, match="No space left on device.*the existing one is kept"), \
            atomic_output(out, overwrite=True, kind="file") as tmp:
        if folder is None:
            raise OSError(errno.ENOSPC, "No space left on device")
        tmp.write_bytes(b"x" * 400_000)
    assert out.read_bytes() == b"old"
    assert [p.name for p in out.parent.iterdir()] == ["data.bin"]


def test_a_folder_built_in_place_is_replaced_when_its_manifest_names_what_it_wrote(tmp_path):
    from ndp_il.core.atomic import check_output, foreign_files, record_written

    out = tmp_path / "run"
    (out / "dataset" / "meta").mkdir(parents=True)  # as a DAgger run folder grows
    (out / "dataset" / "meta" / "info.json").write_text("{}")
    (out / "run.json").write_text("{}")
    stale = out / ".round_000.ndp-4242-abcd.tmp" / "round_000"  # a killed write's temporary
    stale.mkdir(parents=True)
    (stale / "config.json").write_text("{}")
    assert len(foreign_files(out)) == 3  # no manifest: nothing is known to be ndp-il's
    record_written(out, files=["run.json"], folders=["dataset"])
    record_written(out, folders=["round_000"])  # added to, not replaced
    assert foreign_files(out) == []
    check_output(out, overwrite=True, kind="folder")
    (out / "notes.txt").write_text("the user's own")
    assert foreign_files(out) == ["notes.txt"]
    with pytest.raises(NdpError, match=r"holds files ndp-il did not write \(notes.txt\)"):
        check_output(out, overwrite=True, kind="folder")
