"""The thesis discrepancy (docs/linearisation.md): the Appendix C matrices rebuilt literally from
the Appendix D code reproduce the thesis' (5.5) and Tables 5.2-5.3; with its two sign slips
corrected they equal the jax.jacfwd linearisation, whose numbers differ."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.analysis import frequency_domain as fd
from stance_jax.analysis import linear as lin
from stance_jax.verification import thesis_appendix_c as tc

THESIS_W2_REDUCED = 63.42  # (5.5): s^2 + 0.02718 s + 63.42
THESIS_TABLE_5_2_CONSTANT = (62.42, 49.29, 36.17)  # numerators -1.973 s + c, 100/75/50 %
THESIS_TABLE_5_3 = np.array(
    [  # Gm (ratio, printed as "db"), Pm (deg), Wg, Wp (rad/s)
        [1.01, 0.19, 8.02, 7.96],
        [1.01, 0.22, 7.14, 7.08],
        [1.01, 0.26, 6.14, 6.09],
        [1.01, 0.33, 4.93, 4.89],
    ]
)


def _literal(length_angle=None):
    def linearise(params):
        return lin.LinearSystem(
            *tc.appendix_c_state_space(params, literal=True, length_angle=length_angle)
        )

    return linearise


def _sway_w2(A):
    lam = np.linalg.eigvals(np.asarray(A))
    return float(np.min(np.abs(lam)) ** 2)


@pytest.fixture(scope="module")
def literal_table(thesis):
    return jax.jit(lambda p: lin.stability_table(p, linearise=_literal()))(thesis)


def test_corrected_appendix_c_equals_the_jacfwd_linearisation(thesis):
    ss = jax.jit(lin.state_space)(thesis)
    A, B, C, D = tc.appendix_c_state_space(thesis, literal=False)
    np.testing.assert_allclose(
        np.asarray(A), np.asarray(ss.A), rtol=1e-12, atol=1e-12 * float(jnp.abs(ss.A).max())
    )
    np.testing.assert_allclose(np.asarray(B), np.asarray(ss.B), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.asarray(C), np.asarray(ss.C))
    np.testing.assert_allclose(_sway_w2(A), 42.43, rtol=1e-4)


@pytest.mark.parametrize("length_angle, expected", [(None, 62.56), (0.0, 62.70)])
def test_literal_appendix_c_recovers_the_thesis_sway_frequency(thesis, length_angle, expected):
    A, B, C, D = (
        np.asarray(m)
        for m in tc.appendix_c_state_space(thesis, literal=True, length_angle=length_angle)
    )
    w2 = _sway_w2(A)
    np.testing.assert_allclose(w2, expected, atol=0.01)  # before reduction
    reduced = lin.balanced_reduction(lin.LinearSystem(*(jnp.asarray(m) for m in (A, B, C, D))), 2)
    num, den = (np.asarray(c) for c in fd.tf_coefficients(reduced))
    ref = control.ss2tf(control.balred(control.ss(A, B, C, D), 2, method="matchdc"))
    np.testing.assert_allclose(den, ref.den[0][0], rtol=1e-6)
    # After reduction, against the thesis' (5.5): 0.01705 exactly, omega^2 within 1.5 %, and the
    # damping coefficient 0.02718 within 0.5 % -- where the corrected model is 33 % lower.
    np.testing.assert_allclose(num[-1], 0.01705, rtol=2e-4)
    np.testing.assert_allclose(den[2], THESIS_W2_REDUCED, rtol=0.015)
    np.testing.assert_allclose(den[1], 0.02718, rtol=0.005)
    assert abs(42.43 / THESIS_W2_REDUCED - 1) > 0.3


def test_literal_tables_5_2_and_5_3(literal_table):
    pnum = np.asarray(literal_table.pseudo_num)
    np.testing.assert_allclose(
        np.asarray(literal_table.pseudo_den), np.tile([1.0, 2.0, 1.0], (4, 1))
    )
    np.testing.assert_allclose(pnum[:, 0], -1.973, atol=0.001)  # the "-1.973 s" of every row
    np.testing.assert_allclose(pnum[:3, 1], THESIS_TABLE_5_2_CONSTANT, rtol=0.015)
    m = literal_table.margins
    got = np.stack([m.gain_margin, m.phase_margin_deg, m.phase_crossover, m.gain_crossover], axis=1)
    np.testing.assert_allclose(got[:, 0], THESIS_TABLE_5_3[:, 0], atol=0.005)
    np.testing.assert_allclose(got[:, 1], THESIS_TABLE_5_3[:, 1], atol=0.011)
    np.testing.assert_allclose(got[:, 2:], THESIS_TABLE_5_3[:, 2:], rtol=0.01)


def test_the_thesis_gravity_term_has_the_wrong_sign(thesis, literal_table):
    """omega^2 of the reduced model is linear in the stiffness scale; its intercept is the
    gravity term 2 gbar / M11(0).  The thesis' own Table 5.2 (100/75/50 %) has it positive
    (stabilising); the model it simulates, and the jacfwd linearisation, negative."""
    scales = np.array([1.0, 0.75, 0.5])
    thesis_w2 = np.array(THESIS_TABLE_5_2_CONSTANT) + 1.0  # numerator constant = omega^2 - 1
    _, thesis_intercept = np.polyfit(scales, thesis_w2, 1)
    m11 = float(tc.appendix_c_matrices(thesis)[0][0, 0])
    gravity = 2 * float(thesis.body.gravity_coefficient) / m11
    np.testing.assert_allclose(thesis_intercept, +gravity, rtol=0.01)
    # The corrected matrices equal the jacfwd ones (test above); their sway omega^2 per scale.
    corrected = [
        _sway_w2(tc.appendix_c_state_space(thesis.scaled(s), literal=False)[0]) for s in scales
    ]
    _, corrected_intercept = np.polyfit(scales, corrected, 1)
    np.testing.assert_allclose(corrected_intercept, -gravity, rtol=0.01)
    _, literal_intercept = np.polyfit(scales, np.asarray(literal_table.reduced_den)[:3, 2], 1)
    np.testing.assert_allclose(literal_intercept, +gravity, rtol=0.01)


def test_each_slip_alone(thesis):
    """Only the two documented slips differ, in the entries and by the amounts they predict."""
    Mb, Cb, Gb = (np.asarray(m) for m in tc.appendix_c_matrices(thesis, literal=False))
    Mb_l, Cb_l, Gb_l = (
        np.asarray(m) for m in tc.appendix_c_matrices(thesis, literal=True, length_angle=0.0)
    )
    np.testing.assert_allclose(Mb_l, Mb, rtol=1e-12)
    np.testing.assert_allclose(Cb_l, Cb, rtol=1e-12)
    diff = Gb_l - Gb
    # Only column alpha of rows alpha, x_l,AB and x_r,AB (p = [alpha, x_l(4), x_r(4)]).
    rows, cols = np.nonzero(np.abs(diff) > 1e-9 * np.abs(Gb).max())
    assert sorted(zip(rows.tolist(), cols.tolist())) == [(0, 0), (1, 0), (5, 0)]
    d, r, a = (np.asarray(x) for x in (thesis.geometry.d, thesis.geometry.r, thesis.geometry.alpha))
    k = np.asarray(thesis.tissue.stiffness)
    y0 = np.sqrt(d**2 + r**2 - 2 * d * r * np.cos(a))
    arm_ab = d[0] * r[0] * np.sin(a[0]) / y0[0]
    # AB's tissue term (k_b + k_c) arm^2 per leg flips sign, and gravity's -gbar becomes +gbar per
    # leg.
    predicted = 4 * float(thesis.body.gravity_coefficient) - 4 * (k[0, 1] + k[0, 2]) * arm_ab**2
    np.testing.assert_allclose(diff[0, 0], predicted, rtol=1e-9)
    # AB's tendon sees the muscle stretch -k_b y through the same flipped lyr1.
    np.testing.assert_allclose(diff[1, 0], -2 * k[0, 1] * arm_ab, rtol=1e-9)
    np.testing.assert_allclose(diff[5, 0], diff[1, 0], rtol=1e-12)
