"""The delayed controller and the closed loop: the Pade delay against python-control and against the
exact delay, the passive closed loop against the plant, gradients against finite differences, and
refused values.  The errors these tests bound (the Pade delay's phase error by order and frequency,
and the nonlinear full model's against the method-of-steps integration below) are tabulated in
``docs/model.md``, "Active control".
"""

import math

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.analysis.linear import max_real_part, state_space, static_stiffness
from stance_jax.model import FullModel, QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD, Passive, pade_realisation
from stance_jax.model.inputs import ConstantTorque
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import sample_times, simulate, solve
from stance_jax.solver.settings import solver_settings

TAU = 0.15
KP, KD = 400.0, 250.0  # with the passive 0.73 m g h at stiffness scale 0.15: total 1.36 m g h
PARAMS = thesis_parameters().scaled(0.15, 1.0)


def _response(A, B, C, D, omega):
    A, B, C, D = (np.asarray(x) for x in (A, B, C, D))
    return np.array(
        [(C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D)[0, 0] for w in omega]
    )


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6])
def test_pade_realisation_is_python_controls_pade(order):
    omega = np.logspace(-2, 3, 60)
    num, den = control.pade(TAU, order)
    expected = np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega)
    np.testing.assert_allclose(
        _response(*pade_realisation(TAU, order), omega), expected, rtol=1e-11, atol=1e-12
    )


def test_pade_phase_error_converges_like_the_pade_remainder():
    """All-pass, and phase error (n!)^2 / ((2n)! (2n+1)!) (omega tau)^(2n+1) to leading order."""
    errors = {}
    for f in (0.5, 1.0):
        w = 2 * np.pi * f
        for n in range(1, 7):
            H = _response(*pade_realisation(TAU, n), [w])[0]
            assert abs(H) == pytest.approx(1.0, abs=1e-14)
            errors[f, n] = np.angle(H * np.exp(1j * w * TAU))
            leading = (
                math.factorial(n) ** 2
                / (math.factorial(2 * n) * math.factorial(2 * n + 1))
                * (w * TAU) ** (2 * n + 1)
            )
            if leading > 1e-12:
                assert errors[f, n] == pytest.approx(leading, rel=0.15)
    assert np.degrees(errors[0.5, 1]) == pytest.approx(0.4836, rel=1e-3)
    assert np.degrees(errors[1.0, 4]) == pytest.approx(1.289e-6, rel=1e-3)
    assert all(
        abs(errors[f, n + 1]) < 0.05 * abs(errors[f, n]) for f in (0.5, 1.0) for n in range(1, 5)
    )


@pytest.mark.parametrize("plant", [FullModel(), QuasiStaticModel()], ids=["full", "quasistatic"])
def test_passive_closed_loop_is_the_plant(plant):
    params = thesis_parameters()
    alone = simulate(params, 0.02, 2.0, model=plant)
    closed = simulate(
        params, 0.02, 2.0, model=ClosedLoop(plant, Passive()), settings=plant.default_settings
    )
    np.testing.assert_array_equal(np.asarray(closed.state), np.asarray(alone.state))
    np.testing.assert_array_equal(np.asarray(closed.unit_torque), np.asarray(alone.unit_torque))


def _method_of_steps(params, kp, kd, tau, alpha0, duration, dt=1e-4):
    """RK4 at ``dt`` of the full model with the exact delay:
    u(t) = -(kp alpha(t - tau) + kd alpha'(t - tau)), the delayed (alpha, alpha') read from the
    stored history (Hermite-interpolated at the RK4 midpoints), constant (alpha0, 0) before
    release.  Returns alpha on the 1e-4 s grid."""
    plant, lag, n = FullModel(), int(round(tau / dt)), int(round(duration / dt))
    assert abs(lag * dt - tau) < 1e-12

    def f(z, u):
        return plant.rhs(0.0, z, params, ConstantTorque(u))

    def history(h, j, before):
        return jnp.where(j >= 0, h[jnp.maximum(j, 0)], before)

    def step(carry, k):
        z, ha, hv = carry
        a0, v0 = history(ha, k - lag, alpha0), history(hv, k - lag, 0.0)
        a1, v1 = history(ha, k - lag + 1, alpha0), history(hv, k - lag + 1, 0.0)
        am, vm = 0.5 * (a0 + a1) + dt / 8 * (v0 - v1), 1.5 * (a1 - a0) / dt - 0.25 * (v0 + v1)
        u0, um, u1 = (-(kp * a + kd * v) for a, v in ((a0, v0), (am, vm), (a1, v1)))
        k1 = f(z, u0)
        k2 = f(z + dt / 2 * k1, um)
        k3 = f(z + dt / 2 * k2, um)
        k4 = f(z + dt * k3, u1)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return (z, ha.at[k + 1].set(z[0]), hv.at[k + 1].set(z[1])), None

    start = (plant.initial_state(alpha0, params), jnp.full(n + 1, alpha0), jnp.zeros(n + 1))
    (_, ha, _), _ = jax.jit(lambda c: jax.lax.scan(step, c, jnp.arange(n)))(start)
    return np.asarray(ha)


def _delay_errors(kp, kd, orders):
    exact = _method_of_steps(PARAMS, kp, kd, TAU, 0.01, 20.0)[::100]
    errors = {}
    for n in orders:
        sol = simulate(
            PARAMS, 0.01, 20.0, model=ClosedLoop(FullModel(), DelayedPD(kp, kd, TAU, pade_order=n))
        )
        errors[n] = np.max(np.abs(np.asarray(sol.alpha) - exact)) / np.max(np.abs(exact))
    return errors


def test_the_case_is_physiological_and_stable_only_with_control():
    mgh = 2 * float(PARAMS.body.gravity_coefficient)
    assert mgh == pytest.approx(640, rel=0.01)
    passive = state_space(PARAMS)
    elastic = float(static_stiffness(passive)) + mgh
    assert (
        0.6 < elastic / mgh < 0.8 and float(max_real_part(passive)) > 1.0
    )  # unstable without control
    closed = state_space(PARAMS, model=ClosedLoop(FullModel(), DelayedPD(KP, KD, TAU)))
    assert 1.2 < (elastic + KP) / mgh < 1.5 and float(max_real_part(closed)) < -0.5


def test_pade_closed_loop_matches_the_exact_delay_to_1e4_of_the_peak():
    errors = _delay_errors(KP, KD, (2, 4))
    assert errors[4] < 1e-4 and errors[4] == pytest.approx(1.86e-5, rel=0.2)
    assert errors[2] > 1e-4  # the oracle can tell a too-low order
    assert DelayedPD(KP, KD, TAU).pade_order == 4


@pytest.mark.slow
def test_order_4_is_needed_in_a_lightly_damped_loop():
    kp, kd = 800.0, 200.0
    assert (
        -1.0
        < float(
            max_real_part(
                state_space(PARAMS, model=ClosedLoop(FullModel(), DelayedPD(kp, kd, TAU)))
            )
        )
        < 0
    )
    errors = _delay_errors(kp, kd, (3, 4))
    assert errors[3] > 1e-4 > errors[4]


def test_gradients_through_the_closed_loop_match_central_differences():
    model_of = lambda kp, tau: ClosedLoop(QuasiStaticModel(), DelayedPD(kp, KD, tau))  # noqa: E731
    ts = sample_times(3.0, 50.0)
    settings = solver_settings("tsit5", rtol=1e-10, atol=1e-13)  # not stiff; no arrow solve

    def loss(kp, tau):
        model = model_of(kp, tau)
        sol = solve(
            model,
            PARAMS,
            model.initial_state(0.01, PARAMS),
            ts,
            ConstantTorque(0.5),
            settings=settings,
        )
        return jnp.mean(sol.alpha**2) * 1e4

    grad = jax.jit(jax.grad(loss, argnums=(0, 1)))(KP, TAU)
    value = jax.jit(loss)
    h_kp, h_tau = 1e-2, 1e-5
    fd_kp = (value(KP + h_kp, TAU) - value(KP - h_kp, TAU)) / (2 * h_kp)
    fd_tau = (value(KP, TAU + h_tau) - value(KP, TAU - h_tau)) / (2 * h_tau)
    assert abs(float(fd_kp)) > 1e-4 and abs(float(fd_tau)) > 1e-2
    assert float(grad[0]) == pytest.approx(float(fd_kp), rel=1e-4)
    assert float(grad[1]) == pytest.approx(float(fd_tau), rel=1e-4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(pade_order=0), "pade_order"),
        (dict(pade_order=-1), "pade_order"),
        (dict(delay=-0.1), "delay"),
        (dict(delay=0.0), "delay"),
        (dict(stiffness=math.nan), "stiffness"),
        (dict(damping=math.inf), "damping"),
        (dict(integral=np.float64(-math.inf)), "integral"),
    ],
)
def test_bad_controller_values_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DelayedPD(**(dict(stiffness=KP, damping=KD, delay=TAU) | kwargs))


def test_traced_values_are_not_checked_and_still_work():
    delays = jnp.asarray([0.1, 0.2])
    torque = jax.vmap(lambda d: DelayedPD(KP, KD, d).torque(jnp.zeros(4), 0.01, 0.0))(delays)
    np.testing.assert_allclose(np.asarray(torque), -KP * 0.01, rtol=1e-12)  # D = +1 for even order
