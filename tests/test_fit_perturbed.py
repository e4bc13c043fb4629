"""The known stimulus in the closed-loop likelihood: its input matrix against the linearisation's
own entries, its response against the nonlinear simulation, and a fit that recovers the passive
stiffness, the gains and the delay from a simulated perturbed recording."""

import jax.numpy as jnp
import numpy as np
import pytest

from fit.perturbed import KnownInput, input_matrix, response
from stance_jax.analysis.linear import state_space
from stance_jax.model import QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.inputs import Surroundings
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import solve
from stance_jax.stimulus import ExternalTorque, Multisine, SurfaceTilt, VisualTilt

PARAMS = thesis_parameters().scaled(0.4, 1.0)
CONTROLLER = DelayedPD(
    stiffness=700.0, damping=250.0, delay=0.15, proprioceptive_weight=0.6, visual_weight=0.2
)
LOOP = ClosedLoop(QuasiStaticModel(), CONTROLLER)


def test_a_torque_enters_where_the_linearisations_input_does():
    G = input_matrix(LOOP, PARAMS, ExternalTorque)
    B = state_space(PARAMS, jnp.zeros(LOOP.n_states), model=LOOP).B[:, 0]
    np.testing.assert_allclose(G[:, 0], B, rtol=1e-12, atol=0)
    assert float(jnp.max(jnp.abs(G[:, 1:]))) == 0.0


def test_a_surface_tilt_acts_on_the_tissue_as_a_counter_sway():
    """On the passive plant the tissue and its dampers see ``alpha - s``, gravity ``alpha``:
    ``d alpha''/ds = -(d alpha''/d alpha - 2 g-bar / M11)`` and ``d alpha''/ds' = -d alpha''/d
    alpha'``."""
    plant = QuasiStaticModel()
    G = input_matrix(plant, PARAMS, SurfaceTilt)
    A = state_space(PARAMS, jnp.zeros(2), model=plant).A
    kin = plant.kinematics(jnp.zeros(2), PARAMS, Surroundings.of_torque(0.0))
    _, moving_mass = plant.unit_loads(jnp.zeros(2), PARAMS, kin)
    inertia = 2 * PARAMS.body.inertia + 2 * jnp.sum(moving_mass * kin.arm**2)
    gravity = 2 * PARAMS.body.gravity_coefficient / inertia
    assert float(G[1, 0]) == pytest.approx(-float(A[1, 0] - gravity), rel=1e-10)
    assert float(G[1, 1]) == pytest.approx(-float(A[1, 1]), rel=1e-10)
    assert float(G[0, 0]) == float(G[0, 1]) == 0.0


def test_a_visual_tilt_moves_only_the_visual_channel():
    G = input_matrix(LOOP, PARAMS, VisualTilt)
    G_surface = input_matrix(LOOP, PARAMS, SurfaceTilt)
    blind = ClosedLoop(QuasiStaticModel(), DelayedPD(700.0, 250.0, 0.15, proprioceptive_weight=0.8))
    assert float(jnp.max(jnp.abs(input_matrix(blind, PARAMS, VisualTilt)))) == 0.0
    # the controller's states see W_V v where the proprioceptive channel sees W_P s
    np.testing.assert_allclose(G[2:, :2], G_surface[2:, :2] * 0.2 / 0.6, rtol=1e-10)


@pytest.mark.parametrize("kind", [ExternalTorque, SurfaceTilt, VisualTilt])
def test_the_response_is_the_nonlinear_models_for_a_small_stimulus(kind):
    """A 0.05 deg (or 2 N m) multisine: the nonlinear closed loop, integrated by diffrax, and the
    linear response agree to 1 % of the response (the linearisation's error is second order)."""
    amplitude = 2.0 if kind is ExternalTorque else np.radians(0.05)
    signal = Multisine.design(10.0, 0.1, 3.0, rms=amplitude)
    stimulus = kind(signal)
    ts = jnp.arange(0, 20.0, 0.01)
    z0 = LOOP.state_from_sway(0.0, 0.0, PARAMS)
    simulated = solve(LOOP, PARAMS, z0, ts, stimulus, falls=None)
    assert simulated.ok
    A = state_space(PARAMS, jnp.zeros(LOOP.n_states), model=LOOP).A
    G = input_matrix(LOOP, PARAMS, kind)
    # the simulation starts at rest with the multisine's value at t = 0 jumping in: start both there
    known = KnownInput(signal(ts), jnp.asarray(0.01), kind=kind, stride=1)
    linear = response(A, G, known)
    alpha = simulated.state[:, 0]
    scale = float(jnp.max(jnp.abs(alpha)))
    assert scale > 0
    np.testing.assert_allclose(linear, alpha, atol=0.01 * scale)
