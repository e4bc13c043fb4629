"""Notebook 09 compares groups with fit.hierarchy (its cells assert the findings).

Checked here from its printed numbers: the simulated study's difference interval covers the
0.03 s simulated and excludes zero, the shrunk estimates of the subjects' delays are closer to the
truth than their trial means, and the dominant leg of the shared recordings carries a plausible
share of the weight."""

import re

import pytest

from notebooks import run_notebook


@pytest.mark.slow
def test_notebook_09_group_comparison():
    notebook = run_notebook("09_group_comparison.ipynb")
    text = "".join(
        o.get("text", "")
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    lo, hi = map(float, re.search(r"95 % interval (\S+) \.\. (\S+) \(truth 0\.03\)", text).groups())
    assert 0 < lo < 0.03 < hi
    raw, shrunk = map(float, re.search(r"trial means (\S+) s, shrunk (\S+) s", text).groups())
    assert shrunk < raw
    assert "sampler converged True" in text
    if "part 2 skipped" not in text:
        share = float(re.search(r"dominant leg's weight_share: mean (\S+),", text).group(1))
        assert 0.3 < share < 0.7
