import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).parent.parent / "notebooks" / "traced_digits.ipynb"


def test_traced_digits_notebook_runs_on_a_tiny_dataset(tmp_path, monkeypatch):
    monkeypatch.setenv("NDP_IL_NOTEBOOK_NUM", "30")
    monkeypatch.setenv("NDP_IL_NOTEBOOK_EPOCHS", "1")
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in notebook.cells if cell.cell_type == "code"
               for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # traced grid, per-class bars, basis + forcing
    text = "".join(o.get("text", "") for o in outputs)
    assert "traced vs demonstration" in text
    assert os.environ.get("NDP_IL_NOTEBOOK_NUM") == "30"
