import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

pytestmark = pytest.mark.slow  # every test here trains, rolls out or runs a subprocess

REPO = Path(__file__).parent.parent
NOTEBOOK = REPO / "notebooks" / "traced_digits.ipynb"
JUPYTER = Path(sys.executable).parent / "jupyter"


def test_traced_digits_notebook_runs_on_a_tiny_dataset(tmp_path):
    """The README's command (`.venv/bin/jupyter nbconvert --to notebook --execute ...`)."""
    temp = tmp_path / "tmp"  # the notebook's TMPDIR: must be left empty
    temp.mkdir()
    env = {**os.environ, "NDP_IL_NOTEBOOK_NUM": "30", "NDP_IL_NOTEBOOK_EPOCHS": "1",
           "TMPDIR": str(temp),
           # torch creates its (empty) compile cache folder in TMPDIR unless told otherwise
           "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "torchinductor")}
    command = [str(JUPYTER), "nbconvert", "--to", "notebook", "--execute",
               "notebooks/traced_digits.ipynb", "--output-dir", str(tmp_path / "out")]
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True,
                            timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    notebook = nbformat.read(tmp_path / "out" / "traced_digits.ipynb", as_version=4)
    outputs = [o for cell in notebook.cells if cell.cell_type == "code"
               for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # traced grid, per-class bars, basis + forcing
    text = "".join(o.get("text", "") for o in outputs)
    assert "traced vs demonstration" in text
    assert "IProgress" not in text and "TqdmWarning" not in text
    assert "removed " in text  # the last cell removed the tiny run's folder
    assert sorted(p.name for p in temp.iterdir()) == []
