"""Rodas4/Rodas5 (stance_jax.solver.rosenbrock): convergence order, dense output, the stiff
model."""

import diffrax as dfx
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.model import FullModel
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import simulate
from stance_jax.solver import ArrowSolve, SolverSettings, solver_settings
from stance_jax.solver.rosenbrock import Rodas4, Rodas5


def _forced_oscillator(t, y, args):
    return jnp.array([y[1], -y[0] - 0.1 * y[1] + jnp.sin(t)])


def _exact(t):
    # y'' + 0.1 y' + y = sin t, y(0) = 1, y'(0) = 0: particular -10 cos t plus the homogeneous part.
    w = np.sqrt(1 - 0.05**2)
    a = 11.0
    b = (0.05 * a) / w
    hom = np.exp(-0.05 * t) * (a * np.cos(w * t) + b * np.sin(w * t))
    return hom - 10 * np.cos(t)


@pytest.mark.parametrize("solver, order", [(Rodas4(), 4), (Rodas5(), 5)])
def test_convergence_order_and_dense_output(solver, order):
    ts = jnp.linspace(0.0, 2.0, 23)  # mostly between steps: exercises the dense output
    errors, dense = [], []
    for n in (20, 40):
        sol = dfx.diffeqsolve(
            dfx.ODETerm(_forced_oscillator),
            solver,
            0.0,
            2.0,
            2.0 / n,
            jnp.array([1.0, 0.0]),
            saveat=dfx.SaveAt(ts=ts),
        )
        error = np.abs(np.asarray(sol.ys[:, 0]) - _exact(np.asarray(ts)))
        errors.append(error[-1])
        dense.append(error.max())
    assert np.log2(errors[0] / errors[1]) == pytest.approx(order, abs=0.35)
    assert dense[1] < 1e-7 and dense[1] < dense[0] / 7


def test_stiff_linear_decay_is_l_stable():
    # y' = -1e6 (y - cos t): one step of h = 0.1 lands on the slow manifold (L-stability).
    term = dfx.ODETerm(lambda t, y, a: -1e6 * (y - jnp.cos(t)))
    sol = dfx.diffeqsolve(
        term, Rodas5(), 0.0, 1.0, 0.1, jnp.array([2.0]), stepsize_controller=dfx.ConstantStepSize()
    )
    assert float(sol.ys[-1, 0]) == pytest.approx(np.cos(1.0) + 1e-6 * np.sin(1.0), abs=1e-7)


def test_thesis_sway_agrees_with_kvaerno5():
    p = thesis_parameters()
    rodas = simulate(p, 0.01, 10.0, settings=solver_settings("rodas5", rtol=1e-8, atol=1e-11))
    kvaerno = simulate(p, 0.01, 10.0, settings=solver_settings("kvaerno5", rtol=1e-8, atol=1e-11))
    assert float(jnp.max(jnp.abs(rodas.alpha - kvaerno.alpha))) < 1e-8


def test_arrow_solver_matches_dense_solve_on_the_model():
    import jax

    from stance_jax.solver.rosenbrock import arrow_pattern

    p = thesis_parameters()
    z = FullModel().initial_state(0.02, p).at[9].set(0.05).at[12].set(1e-3)
    J = jax.jacfwd(lambda z: FullModel(friction=True).rhs(0.0, z, p))(z)
    # The reduced dynamics have the arrow structure the solver relies on ...
    assert float(jnp.max(jnp.abs(jnp.where(arrow_pattern(18), 0.0, J)))) == 0.0
    b = jnp.linspace(-1.0, 2.0, 18)
    for c in (10.0, 1e3, 1e5):
        factor, result = ArrowSolve().factor(J, c)
        assert result == dfx.RESULTS.successful
        k = ArrowSolve().solve(factor, b)
        np.testing.assert_allclose(
            np.asarray(k),
            np.asarray(jnp.linalg.solve(c * jnp.eye(18) - J, b)),
            rtol=1e-9,
            atol=1e-12 * float(jnp.abs(k).max()),
        )


def test_arrow_solver_refuses_other_structures():
    # ... and a system without it is reported as a failure, not solved wrongly.
    A = jnp.array(
        [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [-2.0, 1.0, 0.0, 0.0], [1.0, -2.0, 0.0, 0.0]]
    )
    B = A.at[0, 1].set(0.5)  # q1' depends on q2: not q' = v
    term = dfx.ODETerm(lambda t, y, a: a @ y)
    y0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    good = dfx.diffeqsolve(
        term,
        Rodas5(linear_solve=ArrowSolve()),
        0.0,
        1.0,
        0.01,
        y0,
        args=A,
        throw=False,
        stepsize_controller=dfx.PIDController(rtol=1e-8, atol=1e-10),
    )
    bad = dfx.diffeqsolve(
        term,
        Rodas5(linear_solve=ArrowSolve()),
        0.0,
        1.0,
        0.01,
        y0,
        args=B,
        throw=False,
        stepsize_controller=dfx.PIDController(rtol=1e-8, atol=1e-10),
    )
    assert good.result == dfx.RESULTS.successful
    assert bad.result != dfx.RESULTS.successful
    exact = dfx.diffeqsolve(
        term,
        dfx.Tsit5(),
        0.0,
        1.0,
        0.01,
        y0,
        args=A,
        stepsize_controller=dfx.PIDController(rtol=1e-12, atol=1e-14),
    )
    np.testing.assert_allclose(np.asarray(good.ys), np.asarray(exact.ys), atol=1e-7)


def test_default_solver_gradients_match_finite_differences():
    # Reverse and forward mode through the default solver (Rodas5, arrow solve) differentiate the
    # same discrete solution, so they agree to round-off; central differences of a tighter solve
    # check them against the true derivative of a release loss w.r.t. the stiffness/damping scales.
    import jax

    from stance_jax.simulate import sample_times, solve

    p = thesis_parameters()
    ts = sample_times(2.0, 50.0)
    assert SolverSettings().name == "rodas5"

    def loss(scales, settings=SolverSettings()):
        q = p.scaled(scales[0], scales[1])
        return jnp.sum(
            solve(FullModel(), q, FullModel().initial_state(0.01, q), ts, settings=settings).alpha
            ** 2
        )

    x = jnp.array([0.9, 1.2])
    reverse = np.asarray(jax.jit(jax.grad(loss))(x))
    forward = np.asarray(
        jax.jit(jax.jacfwd(lambda s: loss(s, SolverSettings(adjoint=dfx.ForwardMode()))))(x)
    )
    tight = jax.jit(lambda s: loss(s, SolverSettings(rtol=1e-10, atol=1e-13)))
    h = 1e-5  # truncation ~1e-9 relative; the rtol 1e-10 solve keeps step-choice noise below it
    fd = np.array(
        [(float(tight(x + h * e)) - float(tight(x - h * e))) / (2 * h) for e in np.eye(2)]
    )
    np.testing.assert_allclose(forward, reverse, rtol=1e-9)
    np.testing.assert_allclose(reverse, fd, rtol=1e-6)  # measured 3e-9


@pytest.mark.slow
@pytest.mark.parametrize("method", ["rodas5", "rodas5-lu"])
def test_reverse_mode_matches_forward_mode_over_a_long_adaptive_solve(method):
    # With diffrax's default ~log(max_steps) checkpoints the backward pass recomputes steps whose
    # round-off differs from the forward pass, and over 20 s of this stiff solve the gradient came
    # out 4-84 % wrong; SolverSettings keeps a checkpoint per step (see its adjoint_method).
    import jax

    from stance_jax.simulate import sample_times, solve

    p = thesis_parameters()
    ts = sample_times(20.0, 50.0)
    truth = p.scaled(1.05, 0.9)
    target = solve(FullModel(), truth, FullModel().initial_state(0.01, truth), ts).alpha

    def loss(scales, settings):
        q = p.scaled(scales[0], scales[1])
        return jnp.mean(
            (
                solve(
                    FullModel(), q, FullModel().initial_state(0.01, q), ts, settings=settings
                ).alpha
                - target
            )
            ** 2
        )

    x = jnp.array([1.0, 1.0])
    reverse = jax.jit(jax.grad(lambda s: loss(s, solver_settings(method, rtol=1e-6, atol=1e-9))))(x)
    forward = jax.jit(
        jax.jacfwd(
            lambda s: loss(
                s, solver_settings(method, rtol=1e-6, atol=1e-9, adjoint=dfx.ForwardMode())
            )
        )
    )(x)
    np.testing.assert_allclose(np.asarray(reverse), np.asarray(forward), rtol=1e-7)


def test_solver_names_map_to_settings_and_back():
    from stance_jax.solver import SOLVER_NAMES

    for name in SOLVER_NAMES:
        settings = solver_settings(name, rtol=1e-6, atol=1e-9, max_steps=1234)
        assert settings.describe() == {"name": name, "rtol": 1e-6, "atol": 1e-9}
        assert settings.max_steps == 1234 and isinstance(
            settings.stepsize_controller, dfx.PIDController
        )
    assert SolverSettings() == solver_settings("rodas5")
    with pytest.raises(ValueError, match="unknown solver 'rk4'"):
        solver_settings("rk4")
    with pytest.raises(ValueError, match="not both"):
        SolverSettings(rtol=1e-6, stepsize_controller=dfx.ConstantStepSize())
    fixed = SolverSettings(dfx.Tsit5(), stepsize_controller=dfx.ConstantStepSize(), dt0=0.01)
    assert fixed.describe() == {"name": "tsit5", "rtol": None, "atol": None}
