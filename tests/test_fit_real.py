"""The real recordings fitted by objective 3b (notebook 04 asserts the numbers)."""

import pytest

from notebooks import run_notebook


@pytest.mark.slow
def test_notebook_04_fits_recorded_sway(shared_data):
    notebook = run_notebook("04_fit_recorded_sway.ipynb")
    text = "".join(
        o.get("text", "")
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    assert "stiffness scale" in text and "converged=" in text
