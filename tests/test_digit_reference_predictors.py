"""ndp_il.studies.digit_reference (tools/digit_reference_predictors.py): the image-free floors
a digit model must beat."""

import json

import numpy as np
import pytest

from ndp_il.core.errors import NdpError
from ndp_il.studies.digit_reference import main, reference_errors


def test_each_predictor_uses_what_it_says():
    base = np.linspace(0, 1, 5)[:, None] * np.array([[1.0, 2.0]])  # (5, 2)
    train = np.stack([base, base + 1.0, -base, -base + 3.0])  # classes 0, 0, 1, 1
    labels = np.array([0, 0, 1, 1])
    test = np.stack([base + 0.5 + 7.0, -base + 1.5 + 7.0])  # class means, moved by 7 px
    errors = reference_errors(train, labels, test, np.array([0, 1]))
    assert errors["class mean"] == pytest.approx(49.0)  # off by the 7 px shift in x and y
    assert errors["class mean from y0"] == pytest.approx(0.0, abs=1e-12)
    assert errors["mean trajectory"] > errors["class mean"]
    with pytest.raises(NdpError, match=r"test classes \[2\]"):
        reference_errors(train, labels, test, np.array([0, 2]))


@pytest.mark.slow
def test_tool_on_a_dataset_and_on_a_missing_one(tiny_digits, tmp_path, capsys):
    # The tool's main in this process: a subprocess would import the dataset libraries again
    # (tens of seconds on a slow machine).
    main(["--dataset", str(tiny_digits), "--json"])
    errors = json.loads(capsys.readouterr().out)
    assert errors["class mean from y0"] < errors["class mean"] < errors["mean trajectory"]
    # a missing dataset: a SystemExit with one line, what the script prints to stderr (exit
    # status 1, no traceback)
    with pytest.raises(SystemExit) as bad:
        main(["--dataset", str(tmp_path / "none")])
    assert isinstance(bad.value.code, str) and bad.value.code.strip().startswith("error:")
    assert len(bad.value.code.strip().splitlines()) == 1
