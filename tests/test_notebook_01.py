"""notebooks/01_chapter5_simulation.ipynb runs top to bottom (its cells assert chapter 5's
numbers)."""

import pytest

from notebooks import run_notebook


@pytest.mark.slow
def test_chapter5_notebook_runs():
    notebook = run_notebook("01_chapter5_simulation.ipynb")
    outputs = [
        o.get("text", "")
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    ]
    assert any("'AB': 78.2" in text for text in outputs)
