"""The reduced dynamics (3.15) against independent facts: autodiff, the constrained form
(3.10)-(3.16), energy conservation and dissipation, symmetry, and static equilibrium."""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.analysis.linear import state_space
from stance_jax.model import FullModel
from stance_jax.model import equilibrium as eq
from stance_jax.model import full as dyn
from stance_jax.model import geometry as geo
from stance_jax.model import params as P
from stance_jax.model.inputs import ConstantTorque
from stance_jax.simulate import simulate
from stance_jax.solver import solver_settings
from stance_jax.verification import constrained as cf


def _accelerations(z, params, torque):
    """``(alpha'', x'' (2, 4))`` of the full model under a constant torque."""
    rate = FullModel().rhs(0.0, z, params, ConstantTorque(torque))
    return rate[9], rate[10:].reshape(2, 4)


def _random_states(params, n, seed=0):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(-0.05, 0.05, n)
    z = jax.vmap(lambda a: FullModel().initial_state(a, params))(jnp.asarray(alpha))
    scale = np.concatenate([[0.0], np.full(8, 2e-5), [0.05], np.full(8, 2e-3)])
    return z + jnp.asarray(rng.normal(size=(n, 18)) * scale)


def test_moment_arms_are_derivatives_of_elongations(thesis):
    alphas = jnp.linspace(-0.2, 0.2, 9)
    dy = jax.vmap(jax.jacfwd(lambda a: geo.elongations(a, thesis.geometry)))(alphas)
    d2y = jax.vmap(jax.jacfwd(jax.jacfwd(lambda a: geo.elongations(a, thesis.geometry))))(alphas)
    np.testing.assert_allclose(
        jax.vmap(lambda a: geo.moment_arms(a, thesis.geometry))(alphas), dy, rtol=1e-12
    )
    np.testing.assert_allclose(
        jax.vmap(lambda a: geo.moment_arm_slopes(a, thesis.geometry))(alphas),
        d2y,
        rtol=1e-10,
        atol=1e-14,
    )


def test_reduced_accelerations_satisfy_constrained_form(thesis):
    torque = 0.7
    for z in _random_states(thesis, 4):
        red = cf.reduce(z, thesis, torque)
        alpha_ddot, x_ddot = _accelerations(z, thesis, torque)
        np.testing.assert_allclose(
            red.p_ddot,
            jnp.concatenate([alpha_ddot[None], x_ddot.ravel()]),
            rtol=1e-9,
            atol=1e-9 * float(jnp.max(jnp.abs(x_ddot))),
        )
        # M q'' + C q' + G(q) = F' lambda with lambda from (3.16)
        form = cf.ConstrainedForm(thesis)
        F = cf.constraint_jacobian(red.q, thesis)
        lhs = form.M @ red.q_ddot + form.C @ red.q_dot + cf.gravity_vector(red.q, thesis)
        lhs = lhs - jnp.zeros(18).at[0].set(torque)
        scale = float(jnp.max(jnp.abs(F.T @ red.lam)))
        np.testing.assert_allclose(lhs, F.T @ red.lam, atol=1e-7 * scale)
        # Appendix D's per-unit torque -d r s lambda_r equals the mean of the legs' unit torques
        units = FullModel().unit_torques(0.0, z, thesis, ConstantTorque(torque))
        np.testing.assert_allclose(
            cf.unit_torques_from_multipliers(z, red.lam, thesis), units.mean(axis=0), rtol=1e-6
        )


def test_unit_torques_balance_the_shank_equation(thesis):
    """Sum over shanks of I alpha'' = g-bar sin(alpha) + unit torques + u (the (3.10) alpha
    rows)."""
    torque = -0.4
    for z in _random_states(thesis, 3, seed=1):
        alpha_ddot, _ = _accelerations(z, thesis, torque)
        units = FullModel().unit_torques(0.0, z, thesis, ConstantTorque(torque))
        lhs = 2 * thesis.body.inertia * alpha_ddot
        rhs = 2 * dyn.gravity_torque(z, thesis) + units.sum() + torque
        assert float(lhs) == pytest.approx(float(rhs), rel=1e-10)


def _augmented_solve(params, z0, duration, friction, settings):
    def f(t, y, args):
        return jnp.concatenate(
            [
                FullModel(friction=friction).rhs(t, y[:18], params),
                dyn.dissipation(y[:18], params, friction)[None],
            ]
        )

    ts = jnp.linspace(0.0, duration, 201)
    sol = dfx.diffeqsolve(
        dfx.ODETerm(f),
        settings.solver,
        0.0,
        duration,
        1e-5,
        jnp.concatenate([z0, jnp.zeros(1)]),
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=dfx.PIDController(rtol=settings.rtol, atol=settings.atol),
        max_steps=settings.max_steps,
    )
    return sol.ys


def test_energy_is_conserved_without_damping(thesis):
    params = thesis.scaled(1.0, 0.0)
    solution = simulate(
        params,
        0.01,
        10.0,
        settings=solver_settings("tsit5", rtol=1e-10, atol=1e-13, max_steps=1_000_000),
    )
    energy = jax.vmap(lambda z: dyn.energy(z, params))(solution.state)
    drift = float(jnp.max(jnp.abs(energy - energy[0])))
    exchanged = float(
        jnp.max(energy)
        - dyn.energy(jnp.zeros(18), params)
        + 2 * params.body.gravity_coefficient * (1 - jnp.cos(0.01))
    )
    assert drift / float(energy[0]) <= 1e-8
    assert drift / exchanged <= 1e-6  # also small against the energy that sloshes around
    assert float(jnp.max(jnp.abs(solution.alpha))) == pytest.approx(0.01, rel=0.05)  # it did move


@pytest.mark.parametrize("friction", [False, True])
def test_energy_lost_equals_dissipation(thesis, friction):
    params = thesis if not friction else eqx_replace_friction(thesis, 50.0)
    z0 = FullModel().initial_state(0.01, params)
    ys = _augmented_solve(
        params,
        z0,
        2.0,
        friction,
        solver_settings("kvaerno5", rtol=1e-9, atol=1e-12, max_steps=100_000),
    )
    energy = jax.vmap(lambda z: dyn.energy(z, params))(ys[:, :18])
    lost = energy[0] - energy
    assert float(lost[-1]) > 0
    np.testing.assert_allclose(lost, ys[:, 18], atol=1e-6 * float(lost[-1]))


def eqx_replace_friction(params, k_f):
    return P.set(params, "k_f", k_f)


def test_legs_stay_identical_from_symmetric_start(thesis):
    solution = simulate(thesis, 0.01, 3.0)
    x = solution.state[:, 1:9].reshape(-1, 2, 4)
    # The default solver (ExpRK4) propagates the state through the eigenbasis of the Jacobian, which
    # mixes the legs at round-off: measured 1.2e-13 of the amplitude over 3 s (Rodas5: 0).
    assert float(jnp.max(jnp.abs(x[:, 0] - x[:, 1]))) <= 1e-12 * float(jnp.max(jnp.abs(x)))
    np.testing.assert_allclose(solution.unit_torque[:, 0], solution.unit_torque[:, 1], rtol=1e-11)


def test_thesis_equilibrium_is_upright(thesis):
    z = eq.equilibrium(thesis, alpha_guess=0.03)
    assert abs(float(z[0])) < 1e-12
    np.testing.assert_allclose(z[1:9], 0.0, atol=1e-14)


def _balance_holds(z, params):
    x = z[1:9].reshape(2, 4)
    np.testing.assert_allclose(x, dyn.tendon_balance(z[0], params), rtol=1e-9)


def test_asymmetric_rest_angle_moves_equilibrium(thesis):
    # the calf unit at its natural length only when leaning 0.02 rad forward
    params = P.set(thesis, "rest_angle_CD", 0.02)
    z = eq.equilibrium(params)
    alpha = float(z[0])
    assert 0.0 < alpha < 0.02  # pulled forward by the calf unit, held back by the other units
    _balance_holds(z, params)
    assert (
        abs(float(eq.thesis_angle_residual(alpha, params))) < 1e-9
    )  # section 5.3.1's A sin + B cos
    assert abs(float(eq.thesis_angle_residual(0.0, params))) > 1.0  # and upright is no longer one


def test_constant_torque_equilibrium_matches_static_stiffness(thesis):
    z = eq.equilibrium(thesis, torque=1.0)
    _balance_holds(z, thesis)
    assert float(z[0]) == pytest.approx(1.0 / 2489.08, rel=2e-3)  # independent static stiffness


def test_friction_adds_its_damping_to_the_sway_mode(thesis):
    def sway(friction):
        ev = np.linalg.eigvals(
            np.asarray(state_space(thesis, model=FullModel(friction=friction)).A)
        )
        return ev[np.argmin(np.abs(ev))]

    inertia = 2 * float(thesis.body.inertia) + 2 * float(
        jnp.sum(
            (thesis.tissue.mass[:, 1] + thesis.tissue.mass[:, 2])
            * geo.moment_arms(0.0, thesis.geometry) ** 2
        )
    )
    predicted = -2 * float(thesis.friction.k_f * thesis.friction.lever) / (2 * inertia)
    assert (sway(True).real - sway(False).real) == pytest.approx(predicted, rel=1e-3)
