"""The reduced free dynamics (3.15) of the 2x4 nine-element ankle model.

State layout (18 entries): ``z = [alpha, x_l1..x_l4, x_r1..x_r4, d/dt of the same]`` with the
shared sway angle alpha (rad, forward positive) and the tendon coordinates x (m) of the left
and right legs.  The unit elongations ``y`` follow from alpha by the constraint (3.1)-(3.2).

The equations are Lagrange's with generalised coordinates ``p = (alpha, x_l, x_r)`` of

* kinetic energy  T = I alpha'^2 + sum_{v,i} [m_a x_vi'^2 + (m_b + m_c) y_i'^2] / 2,
* potential       V = 2 g cos(alpha) + sum_{v,i} [k_a x^2 + k_b (y - x)^2 + k_c y^2] / 2,
* dissipation     R = sum_{v,i} [c_a x'^2 + c_b (y' - x')^2 + c_c y'^2] / 2,

(I-bar and g-bar of (3.8)), which reproduce (3.5)-(3.6) for each unit and M1, C1, G1 of
Appendix A for alpha, including the Coriolis term of the angle-dependent inertia
``M11(alpha) = 2 I + 2 sum_i (m_b,i + m_c,i) (dy_i/dalpha)^2``.  Ankle friction (5.1)-(5.3)
and an external torque u(t) enter the alpha equation
(:func:`~stance_jax.model.base.sway_acceleration`).
"""

from typing import ClassVar, final

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..solver.settings import DEFAULT
from . import geometry as geo
from .base import AbstractAnkleModel, friction_torque
from .inputs import Surroundings
from .params import Params

N_STATES = 18


def split_state(z: Float[Array, "18"]):
    """``(alpha, x (2, 4), alpha_dot, x_dot (2, 4))`` from the flat state; legs are rows l, r."""
    return z[0], z[1:9].reshape(2, 4), z[9], z[10:18].reshape(2, 4)


def join_state(alpha, x, alpha_dot, x_dot) -> Float[Array, "18"]:
    """Inverse of :func:`split_state`."""
    return jnp.concatenate(
        [jnp.reshape(alpha, (1,)), jnp.ravel(x), jnp.reshape(alpha_dot, (1,)), jnp.ravel(x_dot)]
    )


def _mu(params: Params) -> Float[Array, "4"]:
    """Mass moved with the unit length: muscle plus ligament, m_b + m_c (matrix M0)."""
    return params.tissue.mass[:, 1] + params.tissue.mass[:, 2]


def tendon_balance(alpha, params: Params) -> Float[Array, "2 4"]:
    """Static tendon balance x = k_b / (k_a + k_b) y at angle alpha, both legs (section 5.3.1)."""
    k = params.tissue.stiffness
    y = geo.elongations(alpha, params.geometry)
    return jnp.broadcast_to(k[:, 1] / (k[:, 0] + k[:, 1]) * y, (2, 4))


@final
class FullModel(AbstractAnkleModel):
    """The reduced free dynamics (3.15): 18 states ``[alpha, x_l, x_r, d/dt of the same]``."""

    friction: bool = eqx.field(static=True, default=False)
    name: ClassVar[str] = "full"
    n_states: ClassVar[int] = N_STATES
    initial_step: ClassVar[float] = 1e-4

    def sway(self, z):
        return z[0], z[9]

    def state_from_sway(self, alpha, alpha_dot, params: Params) -> Float[Array, "18"]:
        """Tendon balance at ``alpha``; tendon velocities follow the balance at ``alpha_dot``."""
        x, x_dot = jax.jvp(lambda a: tendon_balance(a, params), (alpha,), (alpha_dot,))
        return join_state(alpha, x, alpha_dot, x_dot)

    def full_state(self, z, params: Params) -> Float[Array, "18"]:
        return z

    def unit_loads(self, z, params: Params, kin: geo.UnitKinematics):
        """Forces (3.6), ``(k_b + k_c) y - k_b x + (c_b + c_c) y' - c_b x'`` per leg and unit, and
        m_b + m_c."""
        _, x, _, x_dot = split_state(z)
        k, c = params.tissue.stiffness, params.tissue.damping
        y_dot = kin.rate
        forces = (
            (k[:, 1] + k[:, 2]) * kin.elongation
            - k[:, 1] * x
            + (c[:, 1] + c[:, 2]) * y_dot
            - c[:, 1] * x_dot
        )
        return forces, _mu(params)

    def state_rate(
        self, z, params: Params, alpha_ddot, kin: geo.UnitKinematics, surroundings: Surroundings
    ) -> Float[Array, "18"]:
        """Tendon equations (3.5):
        ``m_a x'' = -(c_a + c_b) x' - (k_a + k_b) x + c_b y' + k_b y``."""
        _, x, alpha_dot, x_dot = split_state(z)
        k, c, m = params.tissue.stiffness, params.tissue.damping, params.tissue.mass
        x_ddot = (
            -(c[:, 0] + c[:, 1]) * x_dot
            - (k[:, 0] + k[:, 1]) * x
            + c[:, 1] * kin.rate
            + k[:, 1] * kin.elongation
        ) / m[:, 0]
        return join_state(alpha_dot, x_dot, alpha_ddot, x_ddot)

    def feedback_torque(self, z, surroundings: Surroundings) -> Float[Array, ""]:
        """Zero: no controller."""
        return jnp.zeros(())

    @property
    def default_settings(self):
        """:data:`~stance_jax.solver.settings.DEFAULT`: ExpRK4 at rtol 1e-7, atol 1e-10
        (``docs/model.md``, "Solver choice")."""
        return DEFAULT


def gravity_torque(z: Float[Array, "18"], params: Params) -> Float[Array, ""]:
    """Gravitational torque on each shank, g-bar sin(alpha) (destabilising, (3.8))."""
    return params.body.gravity_coefficient * jnp.sin(z[0])


def energy(z: Float[Array, "18"], params: Params) -> Float[Array, ""]:
    """Total mechanical energy T + V (J); conserved when damping, friction and input are zero."""
    alpha, x, alpha_dot, x_dot = split_state(z)
    g, tissue = params.geometry, params.tissue
    k, m = tissue.stiffness, tissue.mass
    y = geo.elongations(alpha, g)
    y_dot = geo.moment_arms(alpha, g) * alpha_dot
    kinetic = (
        params.body.inertia * alpha_dot**2
        + 0.5 * jnp.sum(m[:, 0] * x_dot**2)
        + jnp.sum(_mu(params) * y_dot**2)
    )
    potential = 2 * params.body.gravity_coefficient * jnp.cos(alpha) + 0.5 * jnp.sum(
        k[:, 0] * x**2 + k[:, 1] * (y - x) ** 2 + k[:, 2] * y**2
    )
    return kinetic + potential


def dissipation(z: Float[Array, "18"], params: Params, friction: bool = False) -> Float[Array, ""]:
    """Power dissipated, 2R: tissue dampers plus ankle friction; equals -dE/dt without input."""
    alpha, x, alpha_dot, x_dot = split_state(z)
    c = params.tissue.damping
    y_dot = geo.moment_arms(alpha, params.geometry) * alpha_dot
    power = jnp.sum(c[:, 0] * x_dot**2 + c[:, 1] * (y_dot - x_dot) ** 2 + c[:, 2] * y_dot**2)
    if friction:
        power = power + 2 * friction_torque(alpha, alpha_dot, params) * alpha_dot
    return power
