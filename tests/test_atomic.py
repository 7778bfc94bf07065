import pytest

from ndp_il.atomic import atomic_output
from ndp_il.errors import NdpError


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
    out = tmp_path / "folder"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_output(out, overwrite=True) as tmp:
        tmp.mkdir()
        (tmp / "half.txt").write_text("half")
        raise RuntimeError("writer crashed")
    assert (out / "keep.txt").read_text() == "old"
    assert not (out / "half.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["folder"]  # no temp left behind


def test_atomic_output_replaces_folder_with_overwrite(tmp_path):
    out = tmp_path / "folder"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with atomic_output(out, overwrite=True) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
