"""Refused and failed ``dataset import`` runs leave nothing behind (issue 21, section 3).

Each case runs the CLI on a small robomimic-style file built here with h5py and checks: exit 2,
one stderr line naming the problem, nothing new beside the output (no ``.NAME.ndp-*.tmp``
folder, which lerobot's episode-metadata writer used to recreate when garbage collected after
the failed import had removed it), and with ``--overwrite`` the old dataset byte for byte.
"""

import gc
import hashlib

import h5py
import numpy as np
import pytest

from ndp_il.cli import main

# lerobot's quantile histogram of bool features (next.done) warns that it casts them to uint8
pytestmark = pytest.mark.filterwarnings("ignore:Converting input from bool:RuntimeWarning")
LENGTHS = (4, 5, 6)


def write_demos(path, damage=None):
    """Three demos of ``obs/x`` (n, 2) and ``actions`` (n, 3); ``damage`` breaks one."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for i, n in enumerate(LENGTHS):
            demo = data.create_group(f"demo_{i}")
            obs, actions = rng.normal(size=(n, 2)), rng.uniform(-1, 1, (n, 3))
            if i == 1 and damage == "zero-length":
                obs, actions = obs[:0], actions[:0]
            if i == 1 and damage == "action-size":
                actions = rng.uniform(-1, 1, (n, 5))
            if i == 2 and damage == "nan":
                actions[2, 1] = np.nan
            demo.create_dataset("obs/x", data=obs)
            if not (i == 1 and damage == "no-actions"):
                demo.create_dataset("actions", data=actions)
        data.attrs["env_args"] = '{"env_name": "Lift", "type": 1, "env_kwargs": {}}'
    return path


MESSAGES = {
    "no-actions": "data/demo_1 has no 'actions'",
    "zero-length": "data/demo_1 has no frames",
    "action-size": "data/demo_1: actions has per-frame shape (5,), expected (3,)",
    "nan": "data/demo_2: actions contains NaN or inf",
}


def run(capsys, argv):
    """Exit status and the stderr lines of the CLI (progress-bar lines left out)."""
    code = main(argv)
    gc.collect()  # a writer still alive would write now, as at the end of a real process
    err = capsys.readouterr().err.replace("\r", "\n")
    return code, [line for line in err.splitlines() if line.strip() and "%|" not in line]


def tree(root):
    digest = hashlib.sha256()
    for path in sorted([root, *root.rglob("*")]):
        digest.update(str(path.relative_to(root)).encode())
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


@pytest.mark.slow
@pytest.mark.parametrize("damage", list(MESSAGES))
def test_a_refused_import_leaves_no_temporaries(tmp_path, capsys, damage):
    source = write_demos(tmp_path / "in.hdf5", damage)
    work = tmp_path / "work"
    work.mkdir()
    code, lines = run(capsys, ["dataset", "import", str(source), "--out", str(work / "new")])
    assert code == 2 and len(lines) == 1, lines
    assert MESSAGES[damage] in lines[0] and str(source) in lines[0]
    assert list(work.iterdir()) == []  # no dataset, no .new.ndp-*.tmp


@pytest.fixture
def old_dataset(tmp_path):
    out = tmp_path / "work" / "ds"
    assert main(["dataset", "import", str(write_demos(tmp_path / "good.hdf5")),
                 "--out", str(out)]) == 0
    return out


def test_a_failed_overwrite_keeps_the_old_dataset_and_leaves_no_temporaries(
        tmp_path, capsys, old_dataset):
    before, listing = tree(old_dataset), sorted(p.name for p in old_dataset.parent.iterdir())
    source = write_demos(tmp_path / "in.hdf5", "nan")  # refused after two demos are written
    capsys.readouterr()
    code, lines = run(capsys, ["dataset", "import", str(source), "--out", str(old_dataset),
                               "--overwrite"])
    assert code == 2 and len(lines) == 1 and MESSAGES["nan"] in lines[0], lines
    assert sorted(p.name for p in old_dataset.parent.iterdir()) == listing == ["ds"]
    assert tree(old_dataset) == before

