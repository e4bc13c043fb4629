"""The quasi-static tendon model against the full 18-state model (docs/model.md, "Solver
choice")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.analysis import linear
from stance_jax.model import QuasiStaticModel
from stance_jax.model import geometry as geo
from stance_jax.model import quasistatic as qs
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import sample_times, simulate, solve
from stance_jax.solver import solver_settings

SWAY = -0.013727 + 6.51395j  # thesis parameters, full model (verified fact of the core)


@pytest.fixture(scope="module")
def params():
    return thesis_parameters()


@pytest.fixture(scope="module")
def solve_qs():
    model = QuasiStaticModel()
    return jax.jit(lambda p, ts: solve(model, p, model.initial_state(0.01, p), ts))


def test_sway_eigenvalue_within_half_a_percent(params):
    ev = np.linalg.eigvals(np.asarray(linear.state_space(params, model=QuasiStaticModel()).A))
    ev = ev[np.argmax(ev.imag)]
    assert abs(ev - SWAY) / abs(SWAY) < 5e-3
    # In fact it agrees with the full model's jacfwd linearisation to far better than that.
    full = np.linalg.eigvals(np.asarray(linear.state_space(params).A))
    full = full[np.argmin(np.abs(full - SWAY))]
    assert abs(ev - full) / abs(full) < 1e-5


def test_static_stiffness_is_exact(params):
    # Series tendon-muscle plus ligament: 2 sum K arm^2 - 2 g-bar = 2489.08 N m/rad (core fact).
    K = np.asarray(qs.unit_impedance(params).stiffness)
    arm = np.asarray(geo.moment_arms(0.0, params.geometry))
    assert 2 * np.sum(K * arm**2) - 2 * float(params.body.gravity_coefficient) == pytest.approx(
        2489.08, abs=0.01
    )


def test_impedance_matches_the_unit_transfer_function(params):
    # K + C s + M s^2 is the Taylor expansion of the exact unit impedance at s = 0.
    imp = qs.unit_impedance(params)
    k, c, m = (
        np.asarray(a) for a in (params.tissue.stiffness, params.tissue.damping, params.tissue.mass)
    )

    def exact(s):
        return (
            (k[:, 1] + k[:, 2])
            + (c[:, 1] + c[:, 2]) * s
            - (k[:, 1] + c[:, 1] * s) ** 2
            / (k[:, 0] + k[:, 1] + (c[:, 0] + c[:, 1]) * s + m[:, 0] * s**2)
        )

    s = 6.5j  # the sway frequency
    approx = np.asarray(imp.stiffness) + np.asarray(imp.damping) * s + np.asarray(imp.mass) * s**2
    assert np.max(np.abs(approx - exact(s)) / np.abs(exact(s))) < 1e-6
    h = 1e-2
    numeric_c = (exact(h) - exact(-h)).real / (2 * h)
    np.testing.assert_allclose(np.asarray(imp.damping), numeric_c, rtol=1e-6)


def test_trajectory_over_100_s_matches_full_model(params, solve_qs):
    full = simulate(params, 0.01, 100.0, settings=solver_settings("rodas5", rtol=1e-7, atol=1e-10))
    reduced = solve_qs(params, sample_times(100.0, 100.0))
    assert bool(reduced.ok)
    assert float(jnp.max(jnp.abs(reduced.alpha - full.alpha))) < 1e-7  # rad; amplitude 1e-2
    assert float(reduced.alpha[-1]) == pytest.approx(-1.2000e-3, abs=5e-8)  # core fact alpha(100)
    np.testing.assert_allclose(
        np.asarray(reduced.internal_torque), np.asarray(full.internal_torque), atol=1e-3
    )  # N m; peak 15.6
    np.testing.assert_allclose(
        np.asarray(reduced.state[:, 1:9]), np.asarray(full.state[:, 1:9]), atol=1e-8
    )


def test_softer_condition_and_gradient(params, solve_qs):
    # At half stiffness and double damping the reduced model still tracks the full one, and its
    # gradient with respect to a tissue stiffness agrees with a central finite difference.
    soft = params.scaled(0.5, 2.0)
    ts = sample_times(10.0, 100.0)
    full = simulate(soft, 0.01, 10.0, settings=solver_settings("rodas5", rtol=1e-8, atol=1e-11))
    reduced = solve_qs(soft, ts)
    assert float(jnp.max(jnp.abs(reduced.alpha - full.alpha))) < 1e-7

    def loss(scale):
        return jnp.mean(solve_qs(soft.scaled(scale, 1.0), ts).alpha ** 2)

    g = float(jax.grad(loss)(1.0))
    fd = (float(loss(1.0 + 1e-5)) - float(loss(1.0 - 1e-5))) / 2e-5
    assert g == pytest.approx(fd, rel=1e-4)
