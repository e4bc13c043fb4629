"""notebooks/03_sweeps_and_perturbation.ipynb runs top to bottom (quick settings) and its assertions
hold."""

import pytest

from notebooks import run_notebook


@pytest.mark.slow
def test_sweeps_and_perturbation_notebook_runs():
    notebook = run_notebook("03_sweeps_and_perturbation.ipynb")
    errors = [
        o
        for cell in notebook.cells
        if cell.cell_type == "code"
        for o in cell.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors
