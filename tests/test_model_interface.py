"""The ankle-model interface: an abstract base with one feedback hook, final models that override
none of its concrete methods, and a closed loop that differs from its plant by the controller's
torque alone."""

import argparse
import inspect

import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.cli._controller import PD_DEFAULTS, controller_from_args
from stance_jax.model import DEFAULT_PD, AbstractAnkleModel, FullModel, QuasiStaticModel
from stance_jax.model import geometry as geo
from stance_jax.model.control import ClosedLoop, DelayedPD, Passive
from stance_jax.model.full import tendon_balance
from stance_jax.model.inputs import ConstantTorque
from stance_jax.model.params import thesis_parameters

PARAMS = thesis_parameters().scaled(0.15, 1.0)
TORQUE = ConstantTorque(1.7)


def _random_state(model, seed=0):
    """A state near upright with tendons off their balance and non-zero rates."""
    rng = np.random.default_rng(seed)
    alpha, alpha_dot = 0.03 * rng.standard_normal(), 0.05 * rng.standard_normal()
    if isinstance(model, QuasiStaticModel):
        return jnp.array([alpha, alpha_dot])
    x = np.asarray(tendon_balance(alpha, PARAMS)) + 1e-4 * rng.standard_normal((2, 4))
    x_dot = 1e-3 * rng.standard_normal((2, 4))
    return jnp.concatenate(
        [jnp.array([alpha]), jnp.ravel(x), jnp.array([alpha_dot]), jnp.ravel(x_dot)]
    )


@pytest.mark.parametrize("plant", [FullModel(), QuasiStaticModel(), FullModel(friction=True)])
def test_a_passive_closed_loop_has_the_plants_state_rate(plant):
    z = _random_state(plant)
    loop = ClosedLoop(plant, Passive())
    assert loop.n_states == plant.n_states and loop.friction == plant.friction
    np.testing.assert_array_equal(
        loop.rhs(0.3, z, PARAMS, TORQUE), plant.rhs(0.3, z, PARAMS, TORQUE)
    )
    level = TORQUE.surroundings(0.3)
    assert float(plant.feedback_torque(z, level)) == 0.0 == float(loop.feedback_torque(z, level))


@pytest.mark.parametrize("plant", [FullModel(), QuasiStaticModel()])
def test_a_pd_closed_loop_adds_the_controllers_torque_over_the_sway_inertia(plant):
    """After a long hold at the plant's sway ``(a, a')`` the Pade delay passes the signal unchanged
    (unit gain at zero frequency), so ``u = -(K_p a + K_d a')``; it enters (3.15) as an input
    torque, so ``alpha''`` changes by ``u / M11(alpha)``, ``M11 = 2 I + 2 sum_i mu_i y_i'^2``."""
    controller = DelayedPD(stiffness=700.0, damping=230.0, delay=0.12)
    z_plant = _random_state(plant, seed=1)
    alpha, alpha_dot = (float(v) for v in plant.sway(z_plant))
    z = jnp.concatenate([z_plant, controller.steady_state(alpha, alpha_dot)])
    loop = ClosedLoop(plant, controller)
    u = -(700.0 * alpha + 230.0 * alpha_dot)
    assert abs(u) > 1.0
    arm = np.asarray(geo.moment_arms(alpha, PARAMS.geometry))
    mu = np.asarray(PARAMS.tissue.mass[:, 1] + PARAMS.tissue.mass[:, 2])
    if isinstance(plant, QuasiStaticModel):
        from stance_jax.model.quasistatic import unit_impedance

        mu = mu + np.asarray(unit_impedance(PARAMS).mass)
    inertia = 2 * float(PARAMS.body.inertia) + 2 * np.sum(mu * arm**2)
    level = TORQUE.surroundings(0.3)

    def acceleration(model, z):
        return model.acceleration(z, PARAMS, level, model.kinematics(z, PARAMS, level))

    difference = float(acceleration(loop, z) - acceleration(plant, z_plant))
    assert difference == pytest.approx(u / inertia, rel=1e-10)
    assert float(loop.feedback_torque(z, level)) == pytest.approx(u, rel=1e-10)


def test_the_base_is_abstract_and_the_feedback_hook_is_required():
    with pytest.raises(TypeError):
        AbstractAnkleModel()

    class NoHook(AbstractAnkleModel):
        friction: bool = False
        name = "no hook"
        n_states = 2
        initial_step = 1e-3

        def sway(self, z):
            return z[0], z[1]

        def state_from_sway(self, alpha, alpha_dot, params):
            return jnp.stack([alpha, alpha_dot])

        def full_state(self, z, params):
            return jnp.zeros(18)

        def unit_loads(self, z, params, kin):
            return jnp.zeros((2, 4)), jnp.zeros(4)

        def state_rate(self, z, params, alpha_ddot, kin, surroundings):
            return jnp.stack([z[1], alpha_ddot])

        @property
        def default_settings(self):
            return None

    with pytest.raises(TypeError, match="feedback_torque"):
        NoHook()


@pytest.mark.parametrize("cls", [FullModel, QuasiStaticModel, ClosedLoop])
def test_no_model_overrides_a_concrete_method_of_the_base(cls):
    concrete = {
        name
        for name, value in vars(AbstractAnkleModel).items()
        if inspect.isfunction(value)
        and not name.startswith("__")
        and not getattr(value, "__isabstractmethod__", False)
    }
    assert concrete and concrete.isdisjoint(vars(cls))
    assert getattr(cls, "__final__", False)


def test_the_command_lines_pd_defaults_are_the_model_layers():
    assert PD_DEFAULTS == {
        "control_stiffness": DEFAULT_PD.stiffness,
        "control_damping": DEFAULT_PD.damping,
        "control_delay": DEFAULT_PD.delay,
    }
    assert (DEFAULT_PD.stiffness, DEFAULT_PD.damping, DEFAULT_PD.delay) == (640.0, 250.0, 0.15)
    args = argparse.Namespace(
        controller="pd",
        control_stiffness=None,
        control_damping=None,
        control_delay=None,
        control_integral=None,
        pade_order=None,
    )
    assert controller_from_args(args) == DEFAULT_PD
    passive = argparse.Namespace(**{**vars(args), "controller": "passive"})
    assert controller_from_args(passive) == Passive()
