"""The known stimulus in the closed-loop likelihood: its input matrix against the linearisation's
own entries, its response against the nonlinear simulation, and a fit that recovers the passive
stiffness, the gains and the delay from a simulated perturbed recording."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import fit
from fit.free import ControlGain, Scale
from fit.groups import ParameterSpace
from fit.kalman import LinearSDE
from fit.perturbed import KnownInput, input_matrix, response
from fit.stochastic import StochasticObjective
from helpers import linear_trace
from stance_jax.analysis.linear import state_space
from stance_jax.io.trace import StimulusRecord, Trace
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


@pytest.mark.parametrize(
    "kind, rms, slope",
    [
        (ExternalTorque, 30.0, 2.0),
        (SurfaceTilt, np.radians(0.6), 1.0),
        (VisualTilt, np.radians(2.5), 1.0),
    ],
)
def test_the_linear_response_is_within_2_percent_of_the_nonlinear_at_half_a_degree(
    kind, rms, slope
):
    """At 0.2-0.5 deg rms of forced sway (the experiments' range) the linear forced response on the
    100 Hz grid differs from diffrax's solve of the nonlinear closed loop under the continuous
    stimulus by under 2 % of its rms (the linearisation's second-order error plus the first-order
    hold's 0.1 %)."""
    signal = Multisine.design(20.0, 0.05, 3.0, slope=slope, rms=rms)
    ts = jnp.arange(0, 40.0, 0.01)
    simulated = solve(
        LOOP, PARAMS, LOOP.state_from_sway(0.0, 0.0, PARAMS), ts, kind(signal), falls=None
    )
    assert simulated.ok
    alpha = np.asarray(simulated.state[:, 0])
    A = state_space(PARAMS, jnp.zeros(LOOP.n_states), model=LOOP).A
    known = KnownInput(signal(ts), jnp.asarray(0.01), kind=kind, stride=1)
    linear = np.asarray(response(A, input_matrix(LOOP, PARAMS, kind), known))
    scale = np.std(alpha)
    assert np.degrees(scale) > 0.2
    assert np.std(linear - alpha) < 0.02 * scale


@pytest.fixture(scope="module")
def torque_trial():
    """120 s of stance under a multisine torque rising as f^2 (30 N m rms, 0.44 deg of forced
    sway): the nonlinear closed loop's forced response (diffrax, continuous stimulus) plus the
    linearisation's stochastic sway under white torque noise of intensity 2 N m s^0.5 (0.27 deg),
    sampled exactly, at 100 Hz, with 1e-4 rad of white measurement noise."""
    signal = Multisine.design(20.0, 0.05, 3.0, slope=2.0, rms=30.0)
    ts = jnp.arange(0, 120.0, 0.01)
    forced = solve(
        LOOP, PARAMS, LOOP.state_from_sway(0.0, 0.0, PARAMS), ts, ExternalTorque(signal), falls=None
    )
    assert forced.ok
    ss = state_space(PARAMS, jnp.zeros(LOOP.n_states), model=LOOP)
    sway = linear_trace(LinearSDE(ss.A, ss.B), 2.0, 1e-4, 0.01, len(ts), 4)
    y = np.asarray(forced.state[:, 0]) + sway
    record = StimulusRecord("torque", np.asarray(signal(ts)), "torque_Nm")
    return Trace(np.asarray(ts), y, "perturbed synthetic", {}, record)


FREE = [Scale("stiffness"), ControlGain("stiffness"), ControlGain("damping"), ControlGain("delay")]
TRUTH = {
    "stiffness_scale": 0.4,
    "control_stiffness": 700.0,
    "control_damping": 250.0,
    "control_delay": 0.15,
}


def _objective(trace):
    start = DelayedPD(600.0, 200.0, 0.12, proprioceptive_weight=0.6, visual_weight=0.2)
    return StochasticObjective.from_trace(
        trace, model=ClosedLoop(QuasiStaticModel(), start), sample_rate=10.0
    )


def test_a_known_torque_separates_the_passive_from_the_neural_stiffness(torque_trial):
    """The known-input fit recovers the passive stiffness scale, K_p, K_d and tau within 3
    standard errors, with corr(passive, K_p) above -0.95; the same trace without its stimulus has,
    at the truth, corr(passive, K_p) below -0.99 (quiet sway cannot tell them apart)."""
    result = fit.fit(_objective(torque_trial), FREE)
    assert result.converged, result.message
    for name, truth in TRUTH.items():
        error = (result.estimates[name] - truth) / result.std_errors[name]
        assert abs(error) < 3, (name, result.estimates[name], result.std_errors[name])
    names = list(result.estimates)
    corr = np.asarray(result.correlation)
    passive, neural = names.index("stiffness_scale"), names.index("control_stiffness")
    assert corr[passive, neural] > -0.95
    quiet = _objective(dataclasses.replace(torque_trial, stimulus=None))
    space = ParameterSpace(quiet.free_quantities(FREE))
    quiet = quiet.bind(space)
    values = quiet.start_values(TRUTH) | {"noise_torque": 2.0, "measurement_noise": 1e-4}
    info = np.asarray(quiet.linearise(jnp.asarray(space.to_internal(values))).information)
    quiet_corr = np.linalg.inv(info)
    quiet_corr = quiet_corr / np.sqrt(np.outer(np.diag(quiet_corr), np.diag(quiet_corr)))
    assert quiet_corr[0, 1] < -0.99
