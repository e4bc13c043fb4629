"""Stance on a moving surface and before a moving scene: the models against Lagrange's equations
written out here, and the sensory weighting of the controller."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.model import FullModel, QuasiStaticModel
from stance_jax.model import geometry as geo
from stance_jax.model.control import ClosedLoop, DelayedPD, Passive
from stance_jax.model.full import split_state, tendon_balance
from stance_jax.model.inputs import AbstractInput, HeldSurroundings, Surroundings
from stance_jax.model.params import thesis_parameters

PARAMS = thesis_parameters().scaled(0.4, 1.0)


class SineTilts(AbstractInput):
    """A torque ``u sin(w t)``, a surface tilt ``s sin(w t)`` and a scene tilt ``v sin(w t)``."""

    torque: float = 0.0
    surface: float = 0.0
    visual: float = 0.0
    omega: float = 2 * np.pi * 0.7

    def __call__(self, t):
        return self.torque * jnp.sin(self.omega * t)

    def surroundings(self, t):
        w = self.omega
        sin, cos = jnp.sin(w * t), jnp.cos(w * t)
        return Surroundings(
            self.torque * sin,
            self.surface * sin,
            self.surface * w * cos,
            -self.surface * w**2 * sin,
            self.visual * sin,
            self.visual * w * cos,
        )


def _state(seed):
    rng = np.random.default_rng(seed)
    alpha, alpha_dot = 0.02 * rng.standard_normal(), 0.05 * rng.standard_normal()
    x = np.asarray(tendon_balance(alpha, PARAMS)) + 1e-4 * rng.standard_normal((2, 4))
    x_dot = 1e-3 * rng.standard_normal((2, 4))
    return jnp.concatenate(
        [jnp.array([alpha]), jnp.ravel(x), jnp.array([alpha_dot]), x_dot.ravel()]
    )


def _lagrange_accelerations(z, t, tilt: SineTilts, params):
    """``q''`` of ``d/dt dL/dq' - dL/dq = -dR/dq' + Q`` for ``q = (alpha, x_l, x_r)`` with the
    kinetic energy, potential and dissipation of the thesis' model (3.5)-(3.15), the units'
    lengths taken at the body-to-foot angle ``alpha - s(t)``; derivatives by autodiff."""
    tissue, g = params.tissue, params.geometry
    k, c, m = tissue.stiffness, tissue.damping, tissue.mass
    mu = m[:, 1] + m[:, 2]

    def surface(t):
        return tilt.surroundings(t).surface

    def y_of(q, t):
        return geo.elongations(q[0] - surface(t), g)

    def lagrangian(q, qd, t):
        x = q[1:].reshape(2, 4)
        xd = qd[1:].reshape(2, 4)
        y = y_of(q, t)
        yd = jax.jvp(lambda qq, tt: y_of(qq, tt), (q, t), (qd, jnp.ones(())))[1]
        kinetic = params.body.inertia * qd[0] ** 2 + 0.5 * jnp.sum(m[:, 0] * xd**2 + mu * yd**2)
        potential = 2 * params.body.gravity_coefficient * jnp.cos(q[0]) + 0.5 * jnp.sum(
            k[:, 0] * x**2 + k[:, 1] * (y - x) ** 2 + k[:, 2] * y**2
        )
        return kinetic - potential

    def dissipation(q, qd, t):
        xd = qd[1:].reshape(2, 4)
        yd = jax.jvp(lambda qq, tt: y_of(qq, tt), (q, t), (qd, jnp.ones(())))[1]
        return 0.5 * jnp.sum(c[:, 0] * xd**2 + c[:, 1] * (yd - xd) ** 2 + c[:, 2] * yd**2)

    alpha, x, alpha_dot, x_dot = split_state(z)
    q = jnp.concatenate([jnp.array([alpha]), x.ravel()])
    qd = jnp.concatenate([jnp.array([alpha_dot]), x_dot.ravel()])
    momentum = jax.grad(lagrangian, argnums=1)
    mass = jax.jacfwd(momentum, argnums=1)(q, qd, t)
    force = (
        jax.grad(lagrangian, argnums=0)(q, qd, t)
        - jax.jacfwd(momentum, argnums=0)(q, qd, t) @ qd
        - jax.jacfwd(momentum, argnums=2)(q, qd, t)
        - jax.grad(dissipation, argnums=1)(q, qd, t)
    )
    force = force.at[0].add(tilt(t))
    return jnp.linalg.solve(mass, force)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_full_model_on_a_moving_surface_follows_lagranges_equations(seed):
    tilt = SineTilts(torque=3.0, surface=0.02)
    z = _state(seed)
    for t in (0.1, 0.37):
        rate = FullModel().rhs(t, z, PARAMS, tilt)
        expected = _lagrange_accelerations(z, t, tilt, PARAMS)
        np.testing.assert_allclose(
            rate[9:], expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max()
        )


def test_the_surface_acceleration_term_is_there_and_small():
    """Holding the tilt's acceleration at zero changes alpha'' by ``2 sum mu y'^2 s'' / M11``:
    present, and below 1e-3 of the gravity torque of a sway as large as the tilt (muscle and
    ligament masses are light)."""
    z = _state(2)
    tilt = SineTilts(surface=0.02)
    level = tilt.surroundings(0.2)
    still = Surroundings(
        level.torque,
        level.surface,
        level.surface_rate,
        jnp.zeros(()),
        level.visual,
        level.visual_rate,
    )
    full = FullModel()
    rate = full.rhs(0.2, z, PARAMS, HeldSurroundings(level))[9]
    without = full.rhs(0.2, z, PARAMS, HeldSurroundings(still))[9]
    kin = full.kinematics(z, PARAMS, level)
    mu = PARAMS.tissue.mass[:, 1] + PARAMS.tissue.mass[:, 2]
    inertia = 2 * PARAMS.body.inertia + 2 * jnp.sum(mu * kin.arm**2)
    expected = 2 * jnp.sum(mu * kin.arm**2) * level.surface_acceleration / inertia
    assert float(rate - without) == pytest.approx(float(expected), rel=1e-9)
    gravity = 2 * PARAMS.body.gravity_coefficient * 0.02 / inertia
    assert 0 < abs(float(expected)) < 1e-3 * float(gravity)


@pytest.mark.parametrize("plant", [FullModel(), QuasiStaticModel()])
def test_a_held_tilt_shifts_the_tissue_not_gravity(plant):
    """On a surface held at ``s`` the tissue torque at sway alpha is the level one at alpha - s
    and gravity is that of alpha: ``alpha''_tilted(alpha) - alpha''_level(alpha - s)`` is the
    difference of the gravity terms over the same inertia."""
    s = 0.03
    alpha = 0.01
    tilted = HeldSurroundings(Surroundings(*(jnp.asarray(v) for v in (0.0, s, 0.0, 0.0, 0.0, 0.0))))
    level = HeldSurroundings(Surroundings.of_torque(0.0))
    z_tilted = plant.state_from_sway(alpha, 0.0, PARAMS)
    if isinstance(plant, FullModel):  # tendons in balance at the body-to-foot angle
        z_tilted = z_tilted.at[1:9].set(jnp.ravel(tendon_balance(alpha - s, PARAMS)))
    z_level = plant.state_from_sway(alpha - s, 0.0, PARAMS)
    index = 9 if isinstance(plant, FullModel) else 1
    a_tilted = plant.rhs(0.0, z_tilted, PARAMS, tilted)[index]
    a_level = plant.rhs(0.0, z_level, PARAMS, level)[index]
    kin = plant.kinematics(z_level, PARAMS, level.value)
    _, moving_mass = plant.unit_loads(z_level, PARAMS, kin)
    inertia = 2 * PARAMS.body.inertia + 2 * jnp.sum(moving_mass * kin.arm**2)
    gravity = 2 * PARAMS.body.gravity_coefficient * (jnp.sin(alpha) - jnp.sin(alpha - s))
    assert float(a_tilted - a_level) == pytest.approx(float(gravity / inertia), rel=1e-9)


def test_a_scene_tilt_moves_only_a_controller_that_weighs_vision():
    z_plant = QuasiStaticModel().state_from_sway(0.01, 0.02, PARAMS)
    scene = SineTilts(visual=0.05)
    plant = QuasiStaticModel()
    np.testing.assert_array_equal(
        plant.rhs(0.3, z_plant, PARAMS, scene),
        plant.rhs(0.3, z_plant, PARAMS, SineTilts()),
    )
    blind = DelayedPD(stiffness=700.0, damping=230.0, delay=0.12, proprioceptive_weight=0.7)
    seeing = DelayedPD(
        stiffness=700.0, damping=230.0, delay=0.12, proprioceptive_weight=0.5, visual_weight=0.2
    )
    env = scene.surroundings(0.3)
    for controller, moved in ((blind, False), (seeing, True)):
        loop = ClosedLoop(plant, controller)
        z = jnp.concatenate([z_plant, controller.steady_state(0.01, 0.02)])
        torque = loop.feedback_torque(z, env)
        still = loop.feedback_torque(z, SineTilts().surroundings(0.3))
        if not moved:
            assert float(torque) == float(still)
            continue
        # The delay's feed-through D = (-1)^n passes the sensed signal's change at once.
        theta_change = -0.2 * env.visual
        rate_change = -0.2 * env.visual_rate
        sign = (-1.0) ** controller.pade_order
        expected = -sign * (700.0 * theta_change + 230.0 * rate_change)
        assert float(torque - still) == pytest.approx(float(expected), rel=1e-10)


def test_default_weights_sense_body_sway_and_passive_senses_nothing():
    env = SineTilts(surface=0.02, visual=0.05).surroundings(0.3)
    theta, theta_dot = DelayedPD(640.0, 250.0, 0.15).sensed(0.01, 0.02, env)
    assert (float(theta), float(theta_dot)) == (0.01, 0.02)
    assert Passive().sensed(0.01, 0.02, env) == (0.01, 0.02)
    weighted = DelayedPD(640.0, 250.0, 0.15, proprioceptive_weight=0.6, visual_weight=0.1)
    theta, theta_dot = weighted.sensed(0.01, 0.02, env)
    assert float(theta) == pytest.approx(0.01 - 0.6 * float(env.surface) - 0.1 * float(env.visual))
    assert float(theta_dot) == pytest.approx(
        0.02 - 0.6 * float(env.surface_rate) - 0.1 * float(env.visual_rate)
    )


@pytest.mark.parametrize(
    "weights, message",
    [
        ({"proprioceptive_weight": 1.2}, r"proprioceptive_weight = 1.2; expected a sensory weight"),
        ({"visual_weight": -0.1}, r"visual_weight = -0.1; expected a sensory weight"),
        ({"proprioceptive_weight": 0.7, "visual_weight": 0.5}, r"at most 1"),
        ({"visual_weight": float("nan")}, r"visual_weight = nan; expected a finite number"),
    ],
)
def test_sensory_weights_outside_the_simplex_are_refused(weights, message):
    with pytest.raises(ValueError, match=message):
        DelayedPD(640.0, 250.0, 0.15, **weights)
