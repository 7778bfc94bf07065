"""Every command, fed bad input, answers with one line on stderr and a non-zero exit."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ndp_il.cli import main

DATA_FILE = "data/chunk-000/file-000.parquet"


def run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err.replace("\r", "\n")
    # progress bars may have drawn before the error; the error itself must be one line
    return code, [line for line in err.splitlines() if line.strip() and "%|" not in line]


def assert_one_line_error(capsys, fragment, *argv, code=2):
    exit_code, lines = run(capsys, *argv)
    assert exit_code == code, (argv, lines)
    assert len(lines) == 1, (argv, lines)
    assert fragment in lines[0], (argv, lines[0])
    assert "Traceback" not in lines[0]


@pytest.fixture(scope="module")
def bad_datasets(tiny_digits, tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    (root / "empty").mkdir()
    (root / "other").mkdir()
    (root / "other" / "notes.txt").write_text("not a dataset")
    truncated = root / "truncated"
    shutil.copytree(tiny_digits, truncated)
    data = truncated / DATA_FILE
    data.write_bytes(data.read_bytes()[: len(data.read_bytes()) // 3])
    wrong = root / "wrong_features"
    shutil.copytree(tiny_digits, wrong)
    info = json.loads((wrong / "meta/info.json").read_text())
    info["features"]["action"]["shape"] = [7]
    (wrong / "meta/info.json").write_text(json.dumps(info))
    nan = root / "nan_actions"
    shutil.copytree(tiny_digits, nan)
    table = pq.read_table(nan / DATA_FILE)
    actions = np.full((table.num_rows * 2,), np.nan, dtype=np.float32)
    column = pa.FixedSizeListArray.from_arrays(pa.array(actions), 2)
    table = table.set_column(table.schema.get_field_index("action"),
                             table.schema.field("action"), column)
    pq.write_table(table, nan / DATA_FILE)
    return root


@pytest.mark.parametrize("case,fragment", [
    ("missing", "does not exist"),
    ("empty", "not a LeRobot dataset"),
    ("other", "not a LeRobot dataset"),
    ("truncated", "cannot read"),
    ("wrong_features", "not a digit-writing dataset"),
    ("nan_actions", "action contains NaN"),
])
def test_train_and_eval_reject_bad_datasets(capsys, bad_datasets, tiny_checkpoints, tmp_path,
                                            case, fragment):
    dataset = str(bad_datasets / case)
    assert_one_line_error(capsys, fragment, "train", "--model", "ndp", "--dataset", dataset,
                          "--out", str(tmp_path / "ck"), "--epochs", "1")
    assert not (tmp_path / "ck").exists()
    assert_one_line_error(capsys, fragment, "eval", "--checkpoint",
                          str(tiny_checkpoints["cnn"]), "--dataset", dataset, "--no-trace")


@pytest.mark.parametrize("case,fragment", [
    ("missing", "does not exist"),
    ("empty", ""),
    ("truncated", ""),
])
def test_dataset_commands_reject_bad_datasets(capsys, bad_datasets, tmp_path, case, fragment):
    dataset = str(bad_datasets / case)
    if case != "truncated":  # info reads only meta/, which a truncated data file leaves intact
        assert_one_line_error(capsys, fragment, "dataset", "info", dataset)
    for argv in (["dataset", "plot", dataset, "--out", str(tmp_path / "p.png")],
                 ["dataset", "export", dataset, "--format", "hdf5",
                  "--out", str(tmp_path / "x.hdf5")]):
        assert_one_line_error(capsys, fragment, *argv)
    assert not (tmp_path / "p.png").exists() and not (tmp_path / "x.hdf5").exists()


def test_validate_lists_problems_with_exit_1(capsys, bad_datasets, tiny_digits):
    assert main(["dataset", "validate", str(tiny_digits)]) == 0
    capsys.readouterr()
    for case in ("truncated", "nan_actions"):
        assert main(["dataset", "validate", str(bad_datasets / case)]) == 1
        out = capsys.readouterr()
        assert "Traceback" not in out.err + out.out


def test_unknown_names_and_wrong_checkpoints(capsys, tiny_digits, tiny_checkpoints, tmp_path):
    assert_one_line_error(capsys, "unknown model 'mlp2'", "train", "--model", "mlp2",
                          "--dataset", str(tiny_digits), "--out", str(tmp_path / "a"))
    assert_one_line_error(capsys, "unknown task 'juggle'", "collect", "--task", "juggle",
                          "--out", str(tmp_path / "b"))
    assert_one_line_error(capsys, "does not exist", "eval", "--checkpoint",
                          str(tmp_path / "nothing"))
    (tmp_path / "empty").mkdir()
    assert_one_line_error(capsys, "not an ndp-il checkpoint", "eval", "--checkpoint",
                          str(tmp_path / "empty"))
    wrong = tmp_path / "wrong"
    shutil.copytree(tiny_checkpoints["cnn-dmp"], wrong)
    config = json.loads((wrong / "config.json").read_text())
    config["model"] = "cnn"
    config["model_config"] = {}
    (wrong / "config.json").write_text(json.dumps(config))
    assert_one_line_error(capsys, "weights do not fit model 'cnn'", "eval", "--checkpoint",
                          str(wrong), "--dataset", str(tiny_digits))
    assert_one_line_error(capsys, "holds a 'cnn' checkpoint", "train", "--model", "ndp",
                          "--dataset", str(tiny_digits), "--out",
                          str(tiny_checkpoints["cnn"]), "--resume")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_existing_outputs_are_refused(capsys, tiny_digits, tiny_checkpoints, tmp_path):
    before = sorted(p.name for p in tiny_checkpoints["ndp"].iterdir())
    assert_one_line_error(capsys, "already exists", "train", "--model", "ndp", "--dataset",
                          str(tiny_digits), "--out", str(tiny_checkpoints["ndp"]))
    assert sorted(p.name for p in tiny_checkpoints["ndp"].iterdir()) == before
    assert_one_line_error(capsys, "already exists", "synth-digits", "--num", "3", "--out",
                          str(tiny_digits))
    target = tmp_path / "taken"
    target.mkdir()
    (target / "keep").write_text("keep")
    assert_one_line_error(capsys, "already exists", "collect", "--task", "pick", "--episodes",
                          "1", "--out", str(target), "--expert", str(tmp_path / "no-expert"))
    assert (target / "keep").read_text() == "keep"


def test_collect_and_expert_commands(capsys, tmp_path):
    from ndp_il.experts.card import load_expert  # noqa: F401  (the shipped experts exist)

    assert_one_line_error(capsys, "unknown task", "expert", "eval", "--task", "juggle")
    pick = "ndp_il/experts/shipped/pick"
    assert_one_line_error(capsys, "pick", "collect", "--task", "throw", "--episodes", "1",
                          "--out", str(tmp_path / "t"), "--expert", pick)
    assert not (tmp_path / "t").exists()
    assert_one_line_error(capsys, "", "collect", "--task", "pick", "--episodes", "1",
                          "--out", str(tmp_path / "m"), "--expert", str(tmp_path / "none"))
    code = main(["collect", "--task", "pick", "--episodes", "2", "--out", str(tmp_path / "ok"),
                 "--seed", "5"])
    assert code == 0
    assert "2 episodes (100 frames)" in capsys.readouterr().out
