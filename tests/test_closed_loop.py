"""Closed-loop linear analysis against python-control on the Pade closed loop
(poles, margins, frequency response), against the jacfwd linearisation of ``ClosedLoop``, against
bisection on a high-order Pade loop (critical delay), against the static limit (critical K_p) and
against central differences (gradients, elasticities)."""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.analysis import closed_loop as cl
from stance_jax.analysis import linear as lin
from stance_jax.analysis import loop_sensitivity as ls
from stance_jax.model import FullModel, QuasiStaticModel
from stance_jax.model.control import DelayedPD


@pytest.fixture(scope="module")
def mgh(thesis):
    return 2 * float(thesis.body.gravity_coefficient)


@pytest.fixture(scope="module", params=["full", "quasistatic"])
def plant(request, thesis):
    model = FullModel() if request.param == "full" else QuasiStaticModel()
    return model, jax.jit(cl.linear_plant, static_argnums=1)(thesis.scaled(0.15, 1.0), model)


def oracle_loop(plant, kp, kd, tau, order, ki=None):
    """python-control: plant with outputs (alpha, alpha'), controller = control.pade delay of
    K_p alpha + K_d alpha' (+ an undelayed K_i int alpha state); returns
    (plant ss, controller ss)."""
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    C2 = np.stack([np.asarray(plant.alpha_row), np.asarray(plant.rate_row)])
    P2 = control.ss(A, B, C2, np.zeros((2, 1)))
    num, den = control.pade(tau, order)
    delay = control.tf2ss(control.tf(num, den))
    Ad, Bd, Cd, Dd = (
        np.atleast_2d(np.asarray(m, dtype=float)) for m in (delay.A, delay.B, delay.C, delay.D)
    )
    gain = np.array([[kp, kd]])
    Ac, Bc, Cc, Dc = Ad, Bd @ gain, Cd, Dd @ gain
    if ki is not None:
        m = Ad.shape[0]
        Ac = np.block([[Ad, np.zeros((m, 1))], [np.zeros((1, m + 1))]])
        Bc = np.vstack([Bd @ gain, [[1.0, 0.0]]])
        Cc = np.hstack([Cd, [[ki]]])
    return P2, control.ss(Ac, Bc, Cc, Dc)


def match(ours, theirs):
    """Largest relative distance from each of ``theirs`` to the nearest of ``ours``."""
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    assert ours.shape == theirs.shape
    d = np.abs(theirs[:, None] - ours[None, :]).min(axis=1)
    return np.max(d / np.maximum(np.abs(theirs), 1.0))


@pytest.mark.parametrize("ki", [None, 40.0])
def test_closed_loop_poles_match_python_control_and_jacfwd(plant, thesis, mgh, ki):
    model, pl = plant
    c = DelayedPD(stiffness=1.3 * mgh, damping=0.3 * mgh, delay=0.15, integral=ki, pade_order=4)
    ours = jax.jit(cl.assemble)(pl, c)
    jacfwd = cl.closed_loop_state_space(thesis.scaled(0.15, 1.0), c, model)
    np.testing.assert_allclose(ours.A, jacfwd.A, atol=1e-9 * float(jnp.max(jnp.abs(ours.A))))
    P2, K = oracle_loop(pl, 1.3 * mgh, 0.3 * mgh, 0.15, 4, ki)
    poles = control.feedback(P2, K, sign=-1).poles()
    assert match(np.linalg.eigvals(np.asarray(ours.A)), poles) < 1e-7
    # The typical controller stabilises the 15 % plant (unstable alone: a positive real root).
    assert float(lin.max_real_part(pl.state_space)) > 0
    assert float(lin.max_real_part(ours)) < 0 and bool(
        jnp.all(
            cl.stability_region(
                pl, np.array([1.3 * mgh]), np.array([0.3 * mgh]), np.array([0.15]), integral=ki
            )[0]
        )
    )


def test_margins_and_disturbance_response_match_python_control(plant, mgh):
    _, pl = plant
    kp, kd, tau, order = 1.3 * mgh, 0.3 * mgh, 0.15, 4
    c = DelayedPD(stiffness=kp, damping=kd, delay=tau, pade_order=order)
    P2, K = oracle_loop(pl, kp, kd, tau, order)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.series(P2, K))
    ours = jax.jit(cl.loop_margins, static_argnums=2)(pl, c, order)
    np.testing.assert_allclose(
        [ours.gain_margin, ours.phase_margin_deg, ours.phase_crossover, ours.gain_crossover],
        [gm, pm, wpc, wgc],
        rtol=1e-6,
    )
    omega = np.logspace(-1, 2, 40)
    theirs = control.feedback(P2, K, sign=-1).frequency_response(omega).complex[0, 0]
    np.testing.assert_allclose(cl.disturbance_response(pl, c, omega, order), theirs, rtol=1e-7)
    # The exact delay against a high-order Pade loop; the delay margin is phase margin / crossover.
    exact = jax.jit(cl.loop_margins)(pl, c)
    P2, K = oracle_loop(pl, kp, kd, tau, 8)
    gm8, pm8, _, _, wgc8, _ = control.stability_margins(control.series(P2, K))
    np.testing.assert_allclose(
        [exact.gain_margin, exact.phase_margin_deg, exact.gain_crossover],
        [gm8, pm8, wgc8],
        rtol=1e-5,
    )
    np.testing.assert_allclose(exact.delay_margin, np.radians(pm8) / wgc8, rtol=1e-5)


def test_critical_delay_exact_against_pade_bisection_and_python_control(plant, mgh):
    _, pl = plant
    c = DelayedPD(stiffness=1.3 * mgh, damping=0.3 * mgh, delay=0.15)
    exact = float(jax.jit(cl.critical_delay)(pl, c))
    pade = float(jax.jit(cl.critical_delay_pade, static_argnums=2)(pl, c, 10))
    assert 0.15 < exact < 1.0
    np.testing.assert_allclose(exact, pade, rtol=1e-3)
    margins = jax.jit(cl.loop_margins)(pl, c)
    np.testing.assert_allclose(exact, 0.15 + float(margins.delay_margin), rtol=1e-6)
    for factor, stable in (
        (0.99, True),
        (1.01, False),
    ):  # python-control's poles on either side, Pade order 6
        P2, K = oracle_loop(pl, 1.3 * mgh, 0.3 * mgh, factor * exact, 6)
        assert (np.max(control.feedback(P2, K, sign=-1).poles().real) < 0) == stable
    # Differentiable: d tau_c / d K_d against central differences of the root.
    f = jax.jit(
        lambda kd: cl.critical_delay(pl, DelayedPD(stiffness=1.3 * mgh, damping=kd, delay=0.15))
    )
    h = 1e-3 * 0.3 * mgh
    fd = (f(0.3 * mgh + h) - f(0.3 * mgh - h)) / (2 * h)
    np.testing.assert_allclose(jax.grad(f)(0.3 * mgh), fd, rtol=1e-5)


def test_critical_stiffness_static_limit_and_python_control(plant, mgh):
    _, pl = plant
    k_static = float(
        lin.static_stiffness(pl.state_space)
    )  # m g h - passive elastic stiffness at 15 %
    c = DelayedPD(stiffness=1.3 * mgh, damping=1.0 * mgh, delay=1e-3)
    kc = float(jax.jit(cl.critical_stiffness)(pl, c))
    np.testing.assert_allclose(kc, -k_static, rtol=1e-7)
    np.testing.assert_allclose(kc / mgh, 0.2667, atol=1e-3)
    for factor, stable in ((0.999, False), (1.001, True)):
        P2, K = oracle_loop(pl, factor * kc, 1.0 * mgh, 1e-3, 4)
        assert (np.max(control.feedback(P2, K, sign=-1).poles().real) < 0) == stable
    # With the typical delay the static boundary still binds; vmappable over the delay.
    kcs = jax.jit(
        jax.vmap(
            lambda tau: cl.critical_stiffness(
                pl, DelayedPD(stiffness=1.3 * mgh, damping=0.3 * mgh, delay=tau)
            )
        )
    )(jnp.array([0.05, 0.15]))
    np.testing.assert_allclose(kcs, -k_static, rtol=1e-7)


def test_stability_region_against_python_control(plant, mgh):
    _, pl = plant
    kp = np.array([0.2, 1.3, 3.0]) * mgh
    kd = np.array([0.05, 0.3]) * mgh
    tau = np.array([0.1, 0.25])
    stable, re = jax.jit(cl.stability_region)(pl, kp, kd, tau)
    assert stable.shape == re.shape == (3, 2, 2)
    for i, j, k in np.ndindex(*stable.shape):
        P2, K = oracle_loop(pl, kp[i], kd[j], tau[k], 4)
        theirs = np.max(control.feedback(P2, K, sign=-1).poles().real)
        np.testing.assert_allclose(re[i, j, k], theirs, rtol=1e-6, atol=1e-8)
        assert bool(stable[i, j, k]) == (theirs < 0)
    assert stable.any() and not stable.all()


def test_elasticities_against_central_differences(plant, mgh):
    _, pl = plant
    c = DelayedPD(stiffness=1.3 * mgh, damping=0.3 * mgh, delay=0.15)
    E = np.asarray(jax.jit(ls.elasticities)(pl, c))
    metrics = jax.jit(ls.stability_metrics)
    m0 = np.asarray(metrics(pl, c))
    assert m0[0] < 0 and 0 < m0[2] < 1 and 0.1 < m0[1] < 3  # stable, damped sway in Hz
    h = 1e-5
    for j, name in enumerate(("stiffness", "damping", "delay")):
        p = float(getattr(c, name))
        up = np.asarray(metrics(pl, replaced(c, name, p * np.exp(h))))
        down = np.asarray(metrics(pl, replaced(c, name, p * np.exp(-h))))
        np.testing.assert_allclose(E[:, j], (up - down) / (2 * h) / m0, rtol=1e-5, atol=1e-7)


def replaced(c, name, value):
    import dataclasses

    return dataclasses.replace(c, **{name: value})


def test_critical_delay_rejects_integral(plant, mgh):
    _, pl = plant
    with pytest.raises(ValueError, match="integral"):
        cl.critical_delay(
            pl, DelayedPD(stiffness=1.3 * mgh, damping=0.3 * mgh, delay=0.15, integral=10.0)
        )


def test_stiff_plant_unstable_controller_and_unbracketed_bisection(thesis, mgh):
    """At 100 % stiffness the typical controller's delay exceeds the critical one (python-control
    agrees); the smallest stabilising K_p is then found from K_p = 0 (the stable passive plant), and
    a bisection that is not bracketed returns NaN instead of raising."""
    pl = jax.jit(cl.linear_plant, static_argnums=1)(thesis, QuasiStaticModel())
    c = DelayedPD(stiffness=1.3 * mgh, damping=0.3 * mgh, delay=0.15)
    P2, K = oracle_loop(pl, 1.3 * mgh, 0.3 * mgh, 0.15, 4)
    assert np.max(control.feedback(P2, K, sign=-1).poles().real) > 0
    tau_c = float(cl.critical_delay(pl, c))
    assert tau_c < 0.15
    np.testing.assert_allclose(tau_c, float(cl.critical_delay_pade(pl, c, 10)), rtol=1e-3)
    np.testing.assert_allclose(
        cl.critical_stiffness(pl, c), -float(lin.static_stiffness(pl.state_space)), rtol=1e-7
    )
    assert np.isnan(float(cl.critical_delay_pade(pl, c, 10, lower=1e-3, upper=0.5 * tau_c)))
