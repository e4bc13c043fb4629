"""The jacfwd linearisation and the stability analysis (sections 3.5, 5.6-5.7) against oracles:
central differences, python-control on the same (A, B, C, D), the nonlinear simulation, and
independently computed numbers (sway pair, static stiffness, Hankel singular values,
reduced model, critical stiffness scale)."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import curve_fit, fsolve

from stance_jax.analysis import frequency_domain as fd
from stance_jax.analysis import linear as lin
from stance_jax.model import FullModel
from stance_jax.model import params as P
from stance_jax.model.equilibrium import static_residual
from stance_jax.simulate import simulate
from stance_jax.solver import solver_settings

OMEGA = np.logspace(-2, 4, 300)


@pytest.fixture(scope="module")
def ss(thesis):
    return jax.jit(lin.state_space)(thesis)


@pytest.fixture(scope="module")
def oracle(ss):
    return control.ss(*(np.asarray(m) for m in (ss.A, ss.B, ss.C, ss.D)))


@pytest.fixture(scope="module")
def table(thesis):
    return jax.jit(lin.stability_table)(thesis)


@pytest.fixture(scope="module")
def critical():
    return jax.jit(lin.critical_stiffness_scale)


def test_jacobian_matches_central_differences(thesis, ss):
    z_eq = ss.z_eq
    # A state scale per coordinate: 1e-6 rad, 1e-9 m, 1e-6 rad/s, 1e-9 m/s.
    h = jnp.where(jnp.arange(18) % 9 == 0, 1e-6, 1e-9)

    def f(z):
        return FullModel().rhs(0.0, z, thesis)

    columns = jax.vmap(lambda e, hk: (f(z_eq + hk * e) - f(z_eq - hk * e)) / (2 * hk))(
        jnp.eye(18), h
    )
    A_fd = columns.T
    scale = jnp.max(jnp.abs(ss.A), axis=1, keepdims=True)
    assert float(jnp.max(jnp.abs(A_fd - ss.A) / scale)) < 1e-6
    from stance_jax.model.inputs import ConstantTorque

    B_fd = (
        FullModel().rhs(0.0, z_eq, thesis, ConstantTorque(1e-3))
        - FullModel().rhs(0.0, z_eq, thesis, ConstantTorque(-1e-3))
    ) / 2e-3
    np.testing.assert_allclose(np.asarray(ss.B[:, 0]), np.asarray(B_fd), rtol=1e-8, atol=1e-14)
    # The input enters only the alpha equation, 1 / M11(0).
    assert np.count_nonzero(np.asarray(ss.B)) == 1


def test_sway_pair_modes_and_static_stiffness(thesis, ss):
    m = lin.modes(ss)
    sway = lin.sway_mode(ss)
    assert abs(float(sway.real) - (-0.013727)) < 2e-6
    assert abs(float(sway.imag) - 6.51395) < 2e-5
    np.testing.assert_allclose(complex(m.eigenvalues[0]), complex(sway), rtol=1e-12)
    np.testing.assert_allclose(
        float(m.natural_frequency_hz[0]), abs(complex(sway)) / (2 * np.pi), rtol=1e-12
    )
    np.testing.assert_allclose(float(m.damping_ratio[0]), 0.013727 / 6.51396, rtol=1e-4)
    # The 16 other eigenvalues are the tendon modes, 550-4700 rad/s, all damped.
    fast = np.abs(np.asarray(m.eigenvalues[2:]))
    assert fast.min() > 550 and fast.max() < 4800
    assert bool(lin.is_stable(ss))
    k = float(lin.static_stiffness(ss))
    np.testing.assert_allclose(k, 2489.08, rtol=2e-6)
    # Independent: the nonlinear static equilibrium under a small constant left-ankle torque,
    # solved by scipy (MINPACK) on the static residual of the dynamics.
    tau = jnp.asarray(0.1)
    p = fsolve(
        lambda q: np.asarray(static_residual(jnp.asarray(q), (thesis, tau))),
        np.zeros(9),
        xtol=1e-10,
    )
    np.testing.assert_allclose(float(tau) / p[0], k, rtol=5e-5)


def test_frequency_response_matches_python_control(ss, oracle):
    g = np.asarray(fd.frequency_response(ss, OMEGA))
    g_ref = oracle(1j * OMEGA).ravel()
    np.testing.assert_allclose(g, g_ref, rtol=1e-8)
    mag, phase = fd.bode(ss, OMEGA)
    mag_ref, phase_ref, _ = control.frequency_response(oracle, OMEGA)
    np.testing.assert_allclose(np.asarray(mag), 20 * np.log10(mag_ref.ravel()), atol=1e-7)
    np.testing.assert_allclose(np.asarray(phase), np.degrees(phase_ref.ravel()), atol=1e-6)
    # The static limit is the reciprocal of the static stiffness.
    np.testing.assert_allclose(abs(g[0]), 1 / 2489.08, rtol=1e-3)


def test_hankel_singular_values_match_python_control(ss, oracle):
    hsv = np.asarray(lin.hankel_singular_values(ss))
    hsv_ref = np.real(control.hsvd(oracle))
    np.testing.assert_allclose(hsv[:2], hsv_ref[:2], rtol=1e-7)
    np.testing.assert_allclose(hsv[:2], [0.0478, 0.0476], atol=1e-4)
    assert hsv[2:].max() < 1e-9 and np.abs(hsv_ref[2:]).max() < 1e-9


@pytest.mark.parametrize("method", ["matchdc", "truncate"])
def test_balanced_reduction_matches_python_control(ss, oracle, method):
    reduced = lin.balanced_reduction(ss, 2, method)
    ref = control.balred(oracle, 2, method=method)
    g, g_ref = np.asarray(fd.frequency_response(reduced, OMEGA)), ref(1j * OMEGA).ravel()
    np.testing.assert_allclose(g, g_ref, rtol=1e-6)
    num, den = (np.asarray(c) for c in fd.tf_coefficients(reduced))
    # 0.01705 / (s^2 + 0.02745 s + 42.43): the independently computed reduced model.
    np.testing.assert_allclose(den, [1.0, 0.02745, 42.43], rtol=2e-4)
    np.testing.assert_allclose(num[-1], 0.01705, rtol=2e-4)
    assert abs(num[0]) < 1e-9
    # The reduced model keeps the sway pair; 'matchdc' keeps the static gain exactly.
    np.testing.assert_allclose(
        np.sort_complex(np.roots(den)),
        np.sort_complex([complex(lin.sway_mode(ss)), complex(lin.sway_mode(ss)).conjugate()]),
        rtol=1e-6,
    )
    if method == "matchdc":
        np.testing.assert_allclose(float(lin.dc_gain(reduced)), float(lin.dc_gain(ss)), rtol=1e-9)


def test_full_transfer_function_coefficients_match_python_control(ss, oracle):
    num, den = (np.asarray(c) for c in fd.tf_coefficients(ss))
    tf = control.ss2tf(oracle)
    np.testing.assert_allclose(den, tf.den[0][0], rtol=1e-6)
    ref = tf.num[0][0]
    # num = det(sI - A + BC) - det(sI - A): its leading coefficients are differences of much larger
    # ones, so they carry the eigenvalues' rounding, which depends on the processor's LAPACK kernels
    # (the first two were 3.4e-5 and 1.5e-5 off slycot's, which equal C A B and C A^2 B + a_1 C A B,
    # on an AMD EPYC; within 1e-5 on the machine before); the transfer function they give is
    # accurate over the body's band
    np.testing.assert_allclose(num[-ref.size :], ref, rtol=1e-4)
    band = OMEGA[OMEGA <= 100.0]
    s = 1j * band
    exact = np.asarray(fd.frequency_response(ss, band))
    np.testing.assert_allclose(np.polyval(num, s) / np.polyval(den, s), exact, rtol=1e-7)
    # relative degree 2: the s^17 coefficient cancels, to round-off of the trace it is the
    # difference of
    assert np.all(num[: -ref.size] == 0) or abs(num[0]) < 1e-15 * abs(den[1])


def test_pseudo_open_loop_and_margins_match_python_control(ss, oracle):
    reduced = lin.balanced_reduction(ss, 2)
    poles = jnp.array([-1.0, -1.0], dtype=jnp.complex128)
    _, den = fd.tf_coefficients(reduced)
    pnum, pden = (np.asarray(c) for c in fd.pseudo_open_loop_tf(den, poles))
    np.testing.assert_allclose(pden, [1.0, 2.0, 1.0])
    tf = control.tf(pnum, pden)
    np.testing.assert_allclose(
        np.asarray(fd.pseudo_open_loop(reduced, poles, OMEGA)),
        tf(1j * OMEGA),
        rtol=1e-9,
        atol=1e-12,
    )
    m = fd.margins(lambda w: fd.pseudo_open_loop(reduced, poles, w))
    gm, pm, wg, wp = control.margin(tf)
    np.testing.assert_allclose(
        [
            float(m.gain_margin),
            float(m.phase_margin_deg),
            float(m.phase_crossover),
            float(m.gain_crossover),
        ],
        [gm, pm, wg, wp],
        rtol=1e-7,
    )
    # 1 + Dbar vanishes at the system's poles: Dbar(j w) = D(j w) / P(j w) - 1, with
    # D = det(sI - A).
    lam = complex(lin.sway_mode(ss))
    full = fd.pseudo_open_loop(ss, jnp.full(18, -1.0 + 0j), jnp.array([6.0]))
    d_over_p = np.prod((6j - np.linalg.eigvals(np.asarray(ss.A))) / (6j + 1.0))
    np.testing.assert_allclose(complex(full[0]), d_over_p - 1, rtol=1e-9)
    assert lam.imag > 0


def test_margins_of_the_full_model_match_python_control(ss, oracle):
    # T(s) itself: |T| < 1 everywhere, so no gain crossover; python-control agrees.
    m = fd.margins(lambda w: fd.frequency_response(ss, w))
    gm, pm, _, _ = control.margin(oracle)
    assert np.isinf(float(m.phase_margin_deg)) and np.isinf(pm)
    # A loop gain of 30 N m/rad around T has crossings; both margins against python-control.
    k = 30.0
    m = fd.margins(lambda w: k * fd.frequency_response(ss, w))
    gm, pm, wg, wp = control.margin(k * oracle)
    np.testing.assert_allclose(float(m.phase_margin_deg), pm, rtol=1e-6)
    np.testing.assert_allclose(float(m.gain_crossover), wp, rtol=1e-6)
    if np.isfinite(gm):
        np.testing.assert_allclose(float(m.gain_margin), gm, rtol=1e-5)
        np.testing.assert_allclose(float(m.phase_crossover), wg, rtol=1e-5)


def test_critical_stiffness_scale_and_its_gradient(thesis, critical):
    s = float(critical(thesis))
    np.testing.assert_allclose(s, 0.2046, atol=5e-5)
    # Independent: the static stiffness (1 / DC gain, no eigenvalues) vanishes there, and the
    # equilibrium is stable just above and unstable just below.
    k = float(lin.static_stiffness(lin.state_space(thesis.scaled(s))))
    assert abs(k) < 1e-4 * 2489
    assert bool(lin.is_stable(lin.state_space(thesis.scaled(s * 1.001))))
    assert not bool(lin.is_stable(lin.state_space(thesis.scaled(s * 0.999))))
    # Implicit-function-theorem gradient against central differences of the root itself.
    grad = jax.jit(jax.grad(lin.critical_stiffness_scale))(thesis)
    for name, rel in (
        ("h", 1e-3),
        ("k_b_CD", 1e-3),
        ("alpha_CD", 1e-3),
        ("d_AB", 1e-4),
        ("r_AB", 1e-4),
    ):
        v = float(P.get(thesis, name))
        e = rel * abs(v)
        fd = (
            float(critical(P.set(thesis, name, v + e)))
            - float(critical(P.set(thesis, name, v - e)))
        ) / (2 * e)
        np.testing.assert_allclose(float(P.get(grad, name)), fd, rtol=2e-3)
    # Damping does not move a static (divergence) boundary.
    assert abs(float(P.get(grad, "c_b_CD"))) < 1e-12


def test_stability_table_is_vectorised_and_matches_the_scalar_path(thesis, table):
    np.testing.assert_allclose(np.asarray(table.stiffness_scale), [1.0, 0.75, 0.5, 0.25])
    den = np.asarray(table.reduced_den)
    np.testing.assert_allclose(den[0], [1.0, 0.02745, 42.43], rtol=2e-4)
    # omega^2 falls linearly with the stiffness scale and vanishes at the critical scale.
    slope, intercept = np.polyfit([1.0, 0.75, 0.5, 0.25], den[:, 2], 1)
    np.testing.assert_allclose(-intercept / slope, 0.2046, atol=2e-3)
    # 25 %: barely stable at about 0.25 Hz.
    sway25 = complex(table.sway_mode[3])
    assert -0.05 < sway25.real < 0
    np.testing.assert_allclose(abs(sway25) / (2 * np.pi), 0.248, atol=0.005)
    for i in range(4):
        tf = control.tf(np.asarray(table.pseudo_num[i]), np.asarray(table.pseudo_den[i]))
        gm, pm, wg, wp = control.margin(tf)
        m = table.margins
        np.testing.assert_allclose(
            [
                float(m.gain_margin[i]),
                float(m.phase_margin_deg[i]),
                float(m.phase_crossover[i]),
                float(m.gain_crossover[i]),
            ],
            [gm, pm, wg, wp],
            rtol=1e-6,
        )
    # The phase margin grows as stiffness falls (as in the thesis' Table 5.3), while the
    # crossover frequency collapses with the sway frequency towards the stability boundary.
    wg = np.asarray(table.margins.phase_crossover)
    assert np.all(np.diff(wg) < 0) and wg[-1] < 1.6


def test_sway_mode_matches_a_long_nonlinear_simulation(thesis, ss):
    settings = solver_settings("kvaerno5", rtol=1e-7, atol=1e-10)
    sol = simulate(thesis, 0.002, 40.0, sample_rate=50, settings=settings)
    t, a = np.asarray(sol.t), np.asarray(sol.alpha)
    keep = t > 1.0  # after the tendon transients (they decay at > 550 s^-1)
    t, a = t[keep], a[keep]
    crossings = t[1:][np.diff(np.sign(a)) != 0]
    w0 = np.pi / np.mean(np.diff(crossings))

    def model(t, amp, sigma, w, phi, c):
        return amp * np.exp(sigma * t) * np.cos(w * t + phi) + c

    popt, _ = curve_fit(model, t, a, p0=[0.002, 0.0, w0, 0.0, 0.0], maxfev=20000)
    sway = complex(lin.sway_mode(ss))
    np.testing.assert_allclose(popt[2], sway.imag, rtol=2e-5)
    np.testing.assert_allclose(popt[1], sway.real, rtol=2e-2)


def test_step_response_matches_python_control(ss, oracle):
    t, y = (np.asarray(a) for a in lin.step_response(ss, 4.0, 0.02, torque=2.0))
    _, y_ref = control.step_response(2.0 * oracle, T=t)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-8 * np.abs(y_ref).max())
    # A lightly damped second-order step overshoots to twice its static value 2 N m / 2489 N m/rad.
    np.testing.assert_allclose(y.max(), 2 * 2.0 / 2489.08, rtol=0.02)
