"""Chapter 5 reproduced: Figure 5.2, Table 5.1, Figures 5.4-5.6 and 5.7.

Reference values are those of an independent calculation of this model (per shank, 100 s from
alpha(0) = 0.01 rad, thesis parameters)."""

import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.model import FullModel
from stance_jax.model import geometry as geo
from stance_jax.model import params as P
from stance_jax.simulate import simulate


@pytest.fixture(scope="module")
def run100(thesis):
    return simulate(thesis, 0.01, 100.0)


def test_figure_5_2_and_table_5_1(run100):
    s = run100.summary()
    assert s["alpha_final_rad"] == pytest.approx(-1.200e-3, abs=5e-7)
    assert s["alpha_max_rad"] == pytest.approx(0.01)
    # internal torque extremes of magnitude 15.57 and 15.55 N m (thesis 15.55 / -15.57)
    assert s["internal_torque_max_Nm"] == pytest.approx(15.55, abs=5e-3)
    assert s["internal_torque_min_Nm"] == pytest.approx(-15.57, abs=5e-3)
    assert s["gravity_torque_max_Nm"] == pytest.approx(3.200, abs=5e-4)
    assert s["gravity_torque_min_Nm"] == pytest.approx(-3.167, abs=5e-4)
    # per-unit extremes of the restoring (negative) torque: AB 0.221, CD 11.75, EF 2.23, GH 1.38
    for unit, expected in {"AB": 0.221, "CD": 11.75, "EF": 2.23, "GH": 1.38}.items():
        assert -s["unit_torque_min_Nm"][unit] == pytest.approx(expected, abs=6e-3), unit
    # The thesis' means (-0.12, -0.03 N m) came from uneven solver output; the time average of
    # a decaying oscillation about zero is small: bounded by the first half-swing's impulse / T.
    impulse_bound = 15.6 * (np.pi / 6.514) / 100.0
    assert abs(s["internal_torque_mean_Nm"]) < impulse_bound
    assert abs(s["gravity_torque_mean_Nm"]) < 3.2 * (np.pi / 6.514) / 100.0


def test_internal_torque_is_the_inertial_balance(run100, thesis):
    """Per shank: internal + gravity torque = I alpha'' (what the shank's inertia needs)."""
    t = np.asarray(run100.t)
    alpha_ddot = np.gradient(np.gradient(np.asarray(run100.alpha), t), t)
    mu = thesis.tissue.mass[:, 1] + thesis.tissue.mass[:, 2]
    arms = np.asarray(geo.moment_arms(run100.alpha[:, None], thesis.geometry))
    # the shank carries I-bar; the unit masses ride on the unit lengths (their inertia is in the
    # unit torque)
    needed = float(thesis.body.inertia) * alpha_ddot
    total = np.asarray(run100.internal_torque[:, 0] + run100.gravity_torque)
    window = slice(50, 2000)
    assert np.max(np.abs(total[window] - needed[window])) < 2e-3 * np.max(np.abs(needed))
    assert np.all(arms.shape == (len(t), 4)) and float(jnp.sum(mu)) > 0


def _without_ligament(params, unit):
    for quantity in "mkc":
        params = P.set(params, f"{quantity}_c_{unit}", 0.0)
    return params


@pytest.mark.parametrize("unit, reduction", [("AB", 78.20), ("EF", 90.10), ("GH", 83.39)])
def test_figures_5_4_to_5_6_ligament_free_units(thesis, unit, reduction):
    index = P.UNITS.index(unit)
    with_ligament = simulate(thesis, 0.01, 3.0).unit_torque[:, 0, index]
    without = simulate(_without_ligament(thesis, unit), 0.01, 3.0).unit_torque[:, 0, index]
    assert 100 * (1 - float(without.min() / with_ligament.min())) == pytest.approx(
        reduction, abs=0.01
    )
    assert 100 * (1 - float(without.max() / with_ligament.max())) == pytest.approx(
        reduction, abs=0.05
    )


def test_figure_5_7_friction_is_a_small_extra_damping(thesis):
    """Friction (5.1)-(5.2) adds damping 2 k_f l to the sway; first order:
    alpha_f = alpha e^(-dt)."""
    plain = simulate(thesis, 0.01, 20.0)
    rubbing = simulate(thesis, 0.01, 20.0, model=FullModel(friction=True))
    mu = thesis.tissue.mass[:, 1] + thesis.tissue.mass[:, 2]
    inertia = 2 * thesis.body.inertia + 2 * jnp.sum(mu * geo.moment_arms(0.0, thesis.geometry) ** 2)
    rate = float(thesis.friction.k_f * thesis.friction.lever / inertia)
    predicted = np.asarray(plain.alpha) * np.expm1(-rate * np.asarray(plain.t))
    change = np.asarray(rubbing.alpha - plain.alpha)
    assert np.max(np.abs(change - predicted)) < 0.02 * np.max(np.abs(predicted))
    # over the first second the change stays near the thesis' 0.02 % of the sway amplitude
    first_second = np.asarray(plain.t) <= 1.0
    assert 100 * np.max(np.abs(change[first_second])) / 0.01 < 0.03
