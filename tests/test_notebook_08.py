"""Notebook 08 designs perturbations with fit.design (its cells assert the findings).

Checked here from its printed numbers: every stimulus within its limits (0.5 deg rms of sway;
30 N m, 2 deg, 5 deg rms of stimulus), every design converged, the torque design at least 3x better
than the flat multisine for the passive stiffness, the standard errors falling as T^-1/2 (the
information of a periodic stimulus grows with its number of periods), and the Bayesian design no
worse on average over its prior."""

import re

import pytest

from notebooks import run_notebook

ROW = re.compile(
    r"^(torque|surface|visual)\s+(designed|flat multisine|PRTS)\s+passive SE (\S+) m g h, "
    r"sway (\S+) deg rms, stimulus (\S+) (N m|deg) rms",
    re.M,
)
LIMITS = {"torque": 30.0, "surface": 2.0, "visual": 5.0}


@pytest.mark.slow
def test_notebook_08_experiment_design():
    notebook = run_notebook("08_experiment_design.ipynb")
    text = "".join(
        o.get("text", "")
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    rows = {
        (k, s): (float(se), float(sway), float(rms)) for k, s, se, sway, rms, _ in ROW.findall(text)
    }
    assert len(rows) == 9
    for (kind, _), (_, sway, rms) in rows.items():
        assert sway <= 0.5 * (1 + 1e-3) and rms <= LIMITS[kind] * (1 + 1e-3)
    assert text.count("converged True") == 3
    assert rows["torque", "flat multisine"][0] >= 3 * rows["torque", "designed"][0]
    scaled = [float(x) for x in re.findall(r"SE x sqrt\(T / 180 s\) = (\S+)", text)]
    assert len(scaled) == 3 and max(scaled) / min(scaled) < 1.05
    robust, plain = map(
        float, re.search(r"Bayesian design (\S+), nominal design (\S+)", text).groups()
    )
    assert robust <= plain * (1 + 1e-3)
