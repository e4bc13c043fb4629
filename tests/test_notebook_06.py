"""Notebook 06 fits the real recordings, passive and active (its cells assert the findings).

Checked here against independent computations: the AIC difference from the printed log-likelihoods
and the free-parameter counts of the two models, and the mocap trial's RMS sway from the raw marker
table."""

import re

import numpy as np
import pytest

from notebooks import run_notebook

AIC_LINE = re.compile(
    r"AIC (\S+): log L passive (\S+) \(k=(\d+)\) active (\S+) \(k=(\d+)\) dAIC (\S+)"
)
K_PASSIVE = 3  # stiffness_scale + noise_torque + measurement_noise
K_ACTIVE = 6  # stiffness_scale, K_p, K_d, tau + the same two nuisances


def _raw_mocap_rms_deg(path):
    """RMS of atan2(COG_X - ankle_X, COG_Y - ankle_Y), ankle the mean of both ankle centres (data
    README)."""
    table = np.genfromtxt(path, delimiter=",", names=True)
    ankle_x = 0.5 * (table["RAnkle_X"] + table["LAnkle_X"])
    ankle_y = 0.5 * (table["RAnkle_Y"] + table["LAnkle_Y"])
    return float(np.degrees(np.arctan2(table["COG_X"] - ankle_x, table["COG_Y"] - ankle_y)).std())


@pytest.mark.slow
def test_notebook_06_active_control(shared_data):
    notebook = run_notebook("06_active_control.ipynb")
    text = "".join(
        o.get("text", "")
        for c in notebook.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    rows = AIC_LINE.findall(text)
    assert len(rows) == 3, text  # quick mode: the mocap trial and the first trial of subjects 0, 1
    for name, ll_passive, k_passive, ll_active, k_active, d_aic in rows:
        assert (int(k_passive), int(k_active)) == (K_PASSIVE, K_ACTIVE), name
        expected = 2 * (K_ACTIVE - K_PASSIVE) - 2 * (float(ll_active) - float(ll_passive))
        assert float(d_aic) == pytest.approx(expected, abs=1e-5), name
    wins = sum(float(row[-1]) < 0 for row in rows)
    assert f"active preferred by AIC on {wins} of 3 trials" in text
    # the readers' 10 Hz low-pass leaves the RMS of a sway below 1 Hz unchanged to well under 0.1 %
    rms = float(re.search(r"mocap rms (\S+) deg", text).group(1))
    assert rms == pytest.approx(
        _raw_mocap_rms_deg(shared_data / "mocap" / "bmc_posture_quiet_standing.csv"), rel=1e-3
    )
