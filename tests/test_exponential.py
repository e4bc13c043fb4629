"""ExpRK4 (stance_jax.solver.exponential): phi-functions, accuracy on the model against a tight
Rodas5 reference, the fall event, exact gradients (reverse = forward mode = central differences),
vmap."""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.model import FullModel
from stance_jax.model.inputs import ZeroTorque
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import integrate, sample_times, simulate, solve
from stance_jax.solver import ExpRK4, SolverSettings, solver_settings
from stance_jax.solver.exponential import phi_functions

MODEL = FullModel()
TS = sample_times(20.0, 100.0)


@pytest.fixture(scope="module")
def thesis():
    return thesis_parameters()


@pytest.fixture(scope="module")
def reference(thesis):
    """Rodas5 at rtol 1e-11 (agrees with CVODES at 1e-12 to ~1e-10 rad, docs/benchmarks.md)."""
    tight = SolverSettings(rtol=1e-11, atol=1e-14, max_steps=1_000_000)
    return np.asarray(
        solve(MODEL, thesis, MODEL.initial_state(0.01, thesis), TS, settings=tight).alpha
    )


def test_phi_functions_match_their_definitions():
    z = jnp.array([-800.0, -3.0 + 2.0j, -1.0001, -0.9999, 0.5j, 1e-9, 2.0], dtype=jnp.complex128)
    phis = phi_functions(z)
    zn = np.asarray(z)
    exact = [np.exp(zn), (np.exp(zn) - 1) / zn, (np.exp(zn) - 1 - zn) / zn**2]
    exact[1][5], exact[2][5] = (
        1.0 + 5e-10,
        0.5,
    )  # near the removable singularity: the series' first terms
    for k in (0, 1):
        np.testing.assert_allclose(np.asarray(phis[k]), exact[k], rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(phis[2])[[0, 1, 4, 6]], exact[2][[0, 1, 4, 6]], rtol=1e-10
    )
    # The Taylor branch (|z| < 1) and the recurrence (|z| >= 1) meet continuously.
    np.testing.assert_allclose(np.asarray(phis[3][2]), np.asarray(phis[3][3]), rtol=1e-3)


@pytest.mark.parametrize("h, bound", [(0.1, 3e-7), (0.05, 4e-8)])
def test_fixed_steps_follow_the_reference(thesis, reference, h, bound):
    """Measured: 1.4e-7 rad at 0.1 s steps over 20 s, 1.75e-8 at 0.05 s over 100 s (order ~3); dense
    output included."""
    settings = SolverSettings(
        ExpRK4(), stepsize_controller=dfx.ConstantStepSize(), dt0=h, max_steps=10_000
    )
    alpha = np.asarray(
        solve(MODEL, thesis, MODEL.initial_state(0.01, thesis), TS, settings=settings).alpha
    )
    assert np.abs(alpha - reference).max() < bound


def test_adaptive_steps_meet_the_tolerance(thesis, reference):
    settings = solver_settings("exprk4", rtol=1e-5, atol=1e-8)
    sol = solve(MODEL, thesis, MODEL.initial_state(0.01, thesis), TS, settings=settings)
    assert bool(sol.ok)
    assert np.abs(np.asarray(sol.alpha) - reference).max() < 1e-7  # measured 1.1e-8 over 100 s
    assert int(sol.num_steps) < 1_000  # Rodas5 at rtol 1e-7: ~3,400


@pytest.mark.slow
def test_a_fall_is_found_at_the_reference_time(thesis):
    soft = thesis.scaled(0.1, 1.0)
    settings = solver_settings("exprk4", rtol=1e-6, atol=1e-9)
    exp = simulate(soft, 0.01, 5.0, settings=settings)
    rodas = simulate(soft, 0.01, 5.0, settings=SolverSettings(rtol=1e-9, atol=1e-12))
    assert bool(exp.fell) and bool(rodas.fell)
    assert float(exp.fall_time) == pytest.approx(float(rodas.fall_time), abs=1e-5)
    keep = np.asarray(rodas.standing)
    assert np.nanmax(np.abs(np.asarray(exp.alpha - rodas.alpha)[keep])) < 1e-6


@pytest.mark.slow
def test_gradients_are_those_of_the_discrete_solution(thesis):
    """Reverse and forward mode agree; central differences of the same solver confirm both (the
    Jacobian and its eigendecomposition are differentiated, not held constant)."""
    ts = sample_times(2.0, 50.0)

    def loss(scales, settings):
        q = thesis.scaled(scales[0], scales[1])
        return jnp.sum(
            solve(MODEL, q, MODEL.initial_state(0.01, q), ts, settings=settings).alpha ** 2
        )

    fixed = dict(stepsize_controller=dfx.ConstantStepSize(), dt0=0.02, max_steps=1_000)
    x = jnp.array([0.9, 1.2])
    reverse = np.asarray(jax.jit(jax.grad(lambda s: loss(s, SolverSettings(ExpRK4(), **fixed))))(x))
    forward = np.asarray(
        jax.jit(
            jax.jacfwd(
                lambda s: loss(s, SolverSettings(ExpRK4(), adjoint=dfx.ForwardMode(), **fixed))
            )
        )(x)
    )
    value = jax.jit(lambda s: loss(s, SolverSettings(ExpRK4(), **fixed)))
    h = 1e-6
    fd = np.array(
        [(float(value(x + h * e)) - float(value(x - h * e))) / (2 * h) for e in np.eye(2)]
    )
    np.testing.assert_allclose(forward, reverse, rtol=1e-8)
    np.testing.assert_allclose(reverse, fd, rtol=1e-6)


@pytest.mark.slow
def test_vmap_over_parameters_equals_single_solves(thesis):
    settings = solver_settings("exprk4", rtol=1e-5, atol=1e-8)
    ts = sample_times(5.0, 100.0)

    def alpha(scale):
        q = thesis.scaled(scale, 1.0)
        return solve(MODEL, q, MODEL.initial_state(0.01, q), ts, settings=settings).alpha

    scales = jnp.array([0.7, 1.3])
    batch = np.asarray(jax.jit(jax.vmap(alpha))(scales))
    for i, s in enumerate(scales):
        np.testing.assert_allclose(batch[i], np.asarray(alpha(s)), rtol=0, atol=1e-12)


def test_a_step_of_one_sway_period_is_refused_at_every_phase(thesis):
    """Regression: over one period of the slowest mode the step's end can be accurate and the error
    estimate's samples of the remainder alias; at one of 40 phases the estimate was 4e-6 of an
    rtol-1e-3 tolerance, so a vmapped sweep at rtol 3e-4 took a 1.05 s step whose dense output was
    1.4e-4 rad off."""
    args = (thesis, ZeroTorque())
    term = dfx.ODETerm(lambda t, z, a: MODEL.rhs(t, z, a[0], a[1]))
    z0 = MODEL.initial_state(0.01, thesis)
    linearisation = ExpRK4().init(term, 0.0, 1.0, z0, args)
    period = 2 * np.pi / float(linearisation.slowest)
    starts = 30.0 + np.linspace(0.0, period, 40, endpoint=False)
    tight = SolverSettings(rtol=1e-11, atol=1e-14, max_steps=1_000_000)
    times = jnp.concatenate([jnp.zeros(1), jnp.asarray(starts)])
    states = integrate(MODEL, thesis, z0, times, settings=tight).ys[0][1:]

    @jax.jit
    @jax.vmap
    def error_ratio(
        t0, y0
    ):  # diffrax's RMS norm of error / (atol + rtol |y|), at rtol 1e-3, atol 1e-6
        y1, error, _, _, _ = ExpRK4().step(term, t0, t0 + period, y0, args, linearisation, False)
        return jnp.sqrt(
            jnp.mean((error / (1e-6 + 1e-3 * jnp.maximum(jnp.abs(y0), jnp.abs(y1)))) ** 2)
        )

    assert np.asarray(error_ratio(jnp.asarray(starts), states)).min() > 1e3  # measured 2.0e5


@pytest.mark.slow
def test_vmapped_error_control_is_the_single_solves(thesis):
    """Regression: with its error filter computed in (2, n) real arithmetic, the vmapped program
    (jaxlib 0.10.2) came out with the slow mode's filter wrong, and the batched solve at
    stiffness x0.9639 took 614 steps where the single solve takes 1,117, 6.4e-5 rad off; 100x the
    median error over a 64-point sweep."""
    settings = solver_settings("exprk4", rtol=1e-4, atol=1e-7)
    ts = sample_times(100.0, 100.0)

    def run(scale):
        q = thesis.scaled(scale, 1.0)
        sol = solve(MODEL, q, MODEL.initial_state(0.01, q), ts, settings=settings)
        return sol.alpha, sol.num_steps

    scales = jnp.array([0.9639215686274509, 1.0])
    batch, steps = jax.jit(jax.vmap(run))(scales)
    single, single_steps = jax.jit(run)(scales[0])
    assert abs(int(steps[0]) - int(single_steps)) < 0.05 * int(
        single_steps
    )  # measured 1,131 and 1,117
    assert np.abs(np.asarray(batch[0] - single)).max() < 1e-5  # measured 3.0e-6: the error level
