"""Notebook 07 simulates a surface-tilt trial, fits it with the known-input likelihood and draws its
Bode plot (its cells assert the findings).

Checked here against independent computations: the crest factors of Peterka's PRTS and of the
Schroeder multisine from their own definitions (GF(3) shift register, Schroeder's phase formula) in
NumPy, each printed (estimate - truth) / SE from the printed estimate, standard error and truth, and
the passive elastic stiffness in m g h from the stiffness scale and the thesis body."""

import re

import numpy as np
import pytest

from notebooks import run_notebook

ESTIMATE = re.compile(
    r"^(\w+)\s+(\S+)\s+±\s+(\S+)\s+truth\s+(\S+)\s+\(estimate - truth\) / SE (\S+)$", re.M
)
PASSIVE_PER_SCALE_MGH = 3129.1845 / 640.1025  # passive elastic N m/rad per unit scale, over m g h


def _prts_crest_factor(stages=5):
    """Velocity PRTS of x^5 + 2x + 1 (a[k+5] = a[k+1] + 2 a[k] mod 3, every stage 1 at the start),
    read 0, 1, 2 -> 0, +1, -1 as the rate; the waveform is its integral, piecewise linear, so its
    extremes are at the knots and its mean square over a state is (x0^2 + x0 x1 + x1^2) / 3."""
    a = [1] * stages
    while len(a) < 3**stages - 1:
        a.append((a[-4] + 2 * a[-5]) % 3)
    u = np.array([0, 1, -1])[np.array(a)]
    x = np.concatenate([[0.0], np.cumsum(u)])
    x0, x1 = x[:-1], x[1:]
    return np.abs(x).max() / np.sqrt(np.mean((x0**2 + x0 * x1 + x1**2) / 3))


def _schroeder_crest_factor(period=20.0, f_min=0.05, f_max=3.0):
    """Equal amplitudes at the odd harmonics of 1 / period in [f_min, f_max], phases
    -pi k (k + 1) / K in the line index k = 0, 1, ..., on a grid of 200 points per period of the
    top line."""
    m = np.arange(1, int(round(f_max * period)) + 1)
    m = m[(m % 2 == 1) & (m / period >= f_min - 1e-12) & (m / period <= f_max + 1e-12)]
    k = np.arange(len(m))
    phase = -np.pi * k * (k + 1) / len(m)
    t = np.linspace(0.0, period, int(200 * m.max()), endpoint=False)
    x = np.cos(2 * np.pi * np.outer(t, m) / period + phase).sum(axis=1)
    return np.abs(x).max() / np.sqrt(len(m) / 2)


@pytest.mark.slow
def test_notebook_07_perturbed_stance():
    notebook = run_notebook("07_perturbed_stance.ipynb")
    text = "".join(
        o.get("text", "")
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    crest = dict(re.findall(r"^(PRTS|multisine)[^\n]*crest factor (\S+)$", text, re.M))
    assert float(crest["PRTS"]) == pytest.approx(_prts_crest_factor(), abs=0.006)
    assert float(crest["multisine"]) == pytest.approx(_schroeder_crest_factor(), abs=0.006)
    assert "time_s,angle_rad,surface_tilt_rad" in text  # the CSV's header: the stimulus column

    rows = {name: [float(v) for v in values] for name, *values in ESTIMATE.findall(text)}
    assert set(rows) == {
        "stiffness_scale",
        "control_stiffness",
        "control_damping",
        "control_delay",
        "control_proprioceptive_weight",
    }, text
    for name, (estimate, se, truth, z) in rows.items():
        assert z == pytest.approx((estimate - truth) / se, rel=0.01, abs=0.01), name
        assert abs(z) < 4, name
    passive = float(re.search(r"passive elastic (\S+) ±", text).group(1))
    assert passive == pytest.approx(rows["stiffness_scale"][0] * PASSIVE_PER_SCALE_MGH, rel=1e-3)

    quiet, tilt = (
        float(x) for x in re.search(r"quiet stance (\S+) .* surface tilt (\S+) ", text).groups()
    )
    assert quiet < -0.99 < tilt
    inside, lines = (int(x) for x in re.search(r"band at (\d+) of (\d+) lines", text).groups())
    assert lines == 30 and inside >= 0.8 * lines
