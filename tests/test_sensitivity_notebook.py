"""notebooks/05_sensitivity.ipynb runs top to bottom (quick settings); its cells assert the
numbers."""

import pytest

from notebooks import run_notebook


@pytest.mark.slow
def test_sensitivity_notebook_runs():
    notebook = run_notebook("05_sensitivity.ipynb")
    text = "".join(
        out.get("text", "")
        for cell in notebook.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
    )
    assert "share of elastic stiffness" in text and "largest relative difference AD vs FD" in text
