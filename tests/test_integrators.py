"""The integrator interface (stance_jax.solver.integrator): both integrators implement it, a third
written here plugs into solve, simulate and sweep unchanged, and the two give the trajectories of
a direct diffrax solve and of the fixed-step solve itself."""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from stance_jax import simulate as sim
from stance_jax import sweep as sw
from stance_jax.model import Auto, FullModel, QuasiStaticModel
from stance_jax.model.falls import DEFAULT_FALLS
from stance_jax.model.params import thesis_parameters
from stance_jax.solver import (
    DEFAULT,
    QUASISTATIC,
    AbstractIntegrator,
    ExpAB2,
    Samples,
    SolverSettings,
)
from stance_jax.solver.exponential_adams import integrate as fixed_step_integrate
from stance_jax.solver.exponential_adams import step_count
from stance_jax.solver.settings import FALL_TIME_TOLERANCE
from stance_jax.sweep.run import _check_options


class ClassicalRK4(AbstractIntegrator):
    """Classical Runge-Kutta, ``substeps`` equal steps per sample interval; no fall event."""

    substeps: int = 10
    name = "rk4"

    @property
    def max_steps(self) -> int:
        return 10**9

    def describe(self) -> dict:
        return {"name": self.name, "rtol": None, "atol": None, "substeps": self.substeps}

    def integrate(self, model, params, z0, ts, torque, falls):
        def f(t, z):
            return model.rhs(t, z, params, torque)

        def interval(z, t_pair):
            t0, t1 = t_pair
            h = (t1 - t0) / self.substeps

            def step(k, z):
                t = t0 + k * h
                k1 = f(t, z)
                k2 = f(t + h / 2, z + h / 2 * k1)
                k3 = f(t + h / 2, z + h / 2 * k2)
                k4 = f(t + h, z + h * k3)
                return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

            z = jax.lax.fori_loop(0, self.substeps, step, z)
            return z, z

        _, ys = jax.lax.scan(interval, z0, (ts[:-1], ts[1:]))
        steps = jnp.asarray(self.substeps * (ts.shape[0] - 1), dtype=jnp.int32)
        return Samples(
            jnp.concatenate([z0[None], ys]), jnp.asarray(jnp.inf), steps, dfx.RESULTS.successful
        )


@pytest.fixture(scope="module")
def thesis():
    return thesis_parameters()


def test_both_integrators_implement_the_interface():
    for integrator in (DEFAULT, QUASISTATIC, SolverSettings(), ExpAB2(), ClassicalRK4()):
        assert isinstance(integrator, AbstractIntegrator)
        assert isinstance(integrator.name, str) and isinstance(integrator.max_steps, int)
        assert integrator.describe()["name"] == integrator.name
    with pytest.raises(TypeError):
        AbstractIntegrator()

    class Incomplete(AbstractIntegrator):
        max_steps = 1
        name = "incomplete"

    with pytest.raises(TypeError):
        Incomplete()  # no describe, no integrate


def test_a_new_integrator_plugs_into_solve_simulate_and_sweep(thesis):
    """No concrete-type dispatch: ClassicalRK4 follows the quasi-static model's Tsit5."""
    model = QuasiStaticModel()
    rk4 = sim.simulate(thesis, 0.01, 2.0, model=model, settings=ClassicalRK4(), falls=None)
    tsit5 = sim.simulate(thesis, 0.01, 2.0, model=model, falls=None)
    assert rk4.settings == ClassicalRK4() and rk4.summary()["solver"] == {
        "name": "rk4",
        "rtol": None,
        "atol": None,
        "substeps": 10,
        "steps": 2000,
    }
    np.testing.assert_allclose(rk4.alpha, tsit5.alpha, rtol=0, atol=1e-9)
    ts = sim.sample_times(1.0)
    solved = jax.jit(
        lambda z: sim.solve(model, thesis, z, ts, settings=ClassicalRK4(), falls=None)
    )(model.initial_state(0.01, thesis))
    assert bool(solved.ok) and solved.state.shape == (ts.shape[0], 18)
    _check_options(Auto(), None, ClassicalRK4(), None, 1.0, 100.0, 0.01, 4, 0)  # accepted
    with pytest.raises(sw.SweepError, match="AbstractIntegrator"):
        _check_options(Auto(), None, "rk4", None, 1.0, 100.0, 0.01, 4, 0)


def test_solver_settings_give_the_direct_diffrax_solve(thesis):
    """SolverSettings.integrate is diffrax.diffeqsolve with its solver, controller, step limit and
    adjoint, the fall event at FALL_TIME_TOLERANCE included."""
    model, settings = FullModel(), SolverSettings(rtol=1e-8, atol=1e-11, max_steps=50_000)
    ts = sim.sample_times(1.0)
    z0 = model.initial_state(0.01, thesis)
    solved = jax.jit(lambda z: sim.solve(model, thesis, z, ts, settings=settings))(z0)

    @jax.jit
    def direct(z):
        newton = optx.Newton(rtol=FALL_TIME_TOLERANCE, atol=FALL_TIME_TOLERANCE)
        event = dfx.Event(
            lambda t, y, args, **_: DEFAULT_FALLS.margin(model.sway(y)[0], thesis),
            root_finder=newton,
        )
        return dfx.diffeqsolve(
            dfx.ODETerm(lambda t, y, args: model.rhs(t, y, thesis)),
            settings.solver,
            0.0,
            1.0,
            model.initial_step,
            z,
            saveat=dfx.SaveAt(ts=ts),
            stepsize_controller=dfx.PIDController(rtol=1e-8, atol=1e-11),
            max_steps=50_000,
            adjoint=dfx.RecursiveCheckpointAdjoint(checkpoints=50_000),
            event=event,
            throw=False,
        )

    reference = direct(z0)
    assert reference.result == dfx.RESULTS.successful and bool(solved.ok)
    np.testing.assert_allclose(solved.state, reference.ys, rtol=0, atol=1e-13)
    assert int(solved.num_steps) == int(reference.stats["num_steps"])


def test_expab2_gives_the_fixed_step_solve_where_trusted_and_its_fallback_elsewhere(thesis):
    model = FullModel()
    ts = sim.sample_times(2.0)
    z0 = model.initial_state(0.01, thesis)
    fixed = jax.jit(lambda z: sim.solve(model, thesis, z, ts, settings=ExpAB2()))(z0)
    reference = jax.jit(
        lambda z: fixed_step_integrate(
            lambda t, y: model.rhs(t, y, thesis), z, ts, jnp.eye(18)[0], 4, 4
        )
    )(z0)
    assert float(reference.error) <= ExpAB2().tolerance
    np.testing.assert_allclose(fixed.state, reference.ys, rtol=0, atol=1e-13)
    assert int(fixed.num_steps) == step_count(ts.shape[0], 4) and bool(fixed.ok)
    strict = jax.jit(lambda z: sim.solve(model, thesis, z, ts, settings=ExpAB2(tolerance=1e-14)))(
        z0
    )
    adaptive = jax.jit(lambda z: sim.solve(model, thesis, z, ts, settings=DEFAULT))(z0)
    np.testing.assert_array_equal(strict.state, adaptive.state)
    assert int(strict.num_steps) == int(adaptive.num_steps)
