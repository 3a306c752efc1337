"""The notebooks of examples/ are stored without outputs and run from top to bottom (nbclient), so they cannot rot."""
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "examples").glob("*.ipynb"))


def test_there_is_a_notebook_and_it_is_stored_without_outputs():
    import nbformat
    assert NOTEBOOKS
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: strip the outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_executes(path, tmp_path):
    import nbformat
    from nbclient import NotebookClient
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    if path.name == "getting_started.ipynb":
        assert any("image/png" in o.get("data", {}) for o in outputs)  # the run's figure is displayed
        text = "".join(o.get("text", "") for o in outputs)
        assert "RMSE from the DataFrame" in text and "A = 47" in text
        assert (tmp_path / "run.rrd").stat().st_size > 10_000  # the Rerun recording, meshes and 1000 samples
