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
and an external torque u(t) about the left ankle enter the alpha equation.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

from . import geometry as geo
from .inputs import ZeroTorque
from .params import Params

N_STATES = 18
STATE_NAMES = (
    ("alpha",) + tuple(f"x_{leg}_{u}" for leg in "lr" for u in ("AB", "CD", "EF", "GH"))
)
STATE_NAMES = STATE_NAMES + tuple(f"{name}_dot" for name in STATE_NAMES)


def split_state(z: Float[Array, "18"]):
    """``(alpha, x (2, 4), alpha_dot, x_dot (2, 4))`` from the flat state; legs are rows l, r."""
    return z[0], z[1:9].reshape(2, 4), z[9], z[10:18].reshape(2, 4)


def join_state(alpha, x, alpha_dot, x_dot) -> Float[Array, "18"]:
    """Inverse of :func:`split_state`."""
    return jnp.concatenate([jnp.reshape(alpha, (1,)), jnp.ravel(x),
                            jnp.reshape(alpha_dot, (1,)), jnp.ravel(x_dot)])


def _mu(params: Params) -> Float[Array, "4"]:
    """Mass moved with the unit length: muscle plus ligament, m_b + m_c (matrix M0)."""
    return params.tissue.mass[:, 1] + params.tissue.mass[:, 2]


def tissue_forces(z: Float[Array, "18"], params: Params) -> Float[Array, "2 4"]:
    """Spring and damper force on each unit's length coordinate y (tension positive), (3.6).

    ``(k_b + k_c) y - k_b x + (c_b + c_c) y' - c_b x'`` per leg and unit.
    """
    alpha, x, alpha_dot, x_dot = split_state(z)
    k, c = params.tissue.stiffness, params.tissue.damping
    y = geo.elongations(alpha, params.geometry)
    y_dot = geo.moment_arms(alpha, params.geometry) * alpha_dot
    return (k[:, 1] + k[:, 2]) * y - k[:, 1] * x + (c[:, 1] + c[:, 2]) * y_dot - c[:, 1] * x_dot


def friction_torque(z: Float[Array, "18"], params: Params) -> Float[Array, ""]:
    """Friction torque opposing the sway on each shank, tau_f = k_f l cos(alpha) alpha' (5.1)-(5.2)."""
    alpha, _, alpha_dot, _ = split_state(z)
    return params.friction.k_f * params.friction.lever * jnp.cos(alpha) * alpha_dot


def accelerations(t, z: Float[Array, "18"], params: Params, torque=ZeroTorque(), friction: bool = False):
    """``(alpha'', x'' (2, 4))`` of the free dynamics (3.15) with input u(t) and friction (5.3)."""
    alpha, x, alpha_dot, x_dot = split_state(z)
    g, tissue = params.geometry, params.tissue
    arm = geo.moment_arms(alpha, g)
    slope = geo.moment_arm_slopes(alpha, g)
    y = geo.elongations(alpha, g)
    mu = _mu(params)
    inertia = 2 * params.body.inertia + 2 * jnp.sum(mu * arm**2)
    coriolis = 2 * jnp.sum(mu * arm * slope) * alpha_dot**2
    generalised_force = (
        torque(t)
        + 2 * params.body.gravity_coefficient * jnp.sin(alpha)
        - jnp.sum(arm * tissue_forces(z, params))
    )
    if friction:
        generalised_force = generalised_force - 2 * friction_torque(z, params)
    alpha_ddot = (generalised_force - coriolis) / inertia
    k, c, m = tissue.stiffness, tissue.damping, tissue.mass
    x_ddot = (
        -(c[:, 0] + c[:, 1]) * x_dot - (k[:, 0] + k[:, 1]) * x
        + c[:, 1] * arm * alpha_dot + k[:, 1] * y
    ) / m[:, 0]
    return alpha_ddot, x_ddot


def rhs(t, z: Float[Array, "18"], params: Params, torque=ZeroTorque(), friction: bool = False) -> Float[Array, "18"]:
    """dz/dt of the 18 first-order states (the right-hand side the solvers integrate)."""
    _, _, alpha_dot, x_dot = split_state(z)
    alpha_ddot, x_ddot = accelerations(t, z, params, torque, friction)
    return join_state(alpha_dot, x_dot, alpha_ddot, x_ddot)


def unit_torques(t, z: Float[Array, "18"], params: Params, torque=ZeroTorque(), friction: bool = False) -> Float[Array, "2 4"]:
    """Torque each unit applies to its shank about the ankle (N m, positive towards +alpha).

    The constraint force on a unit's length coordinate is its tissue force plus the inertia
    of the muscle and ligament masses, ``(F' lambda)_y = N + (m_b + m_c) y''``; its torque on
    the shank is ``(F' lambda)_alpha = -(dy/dalpha) (F' lambda)_y``.
    """
    alpha, _, alpha_dot, _ = split_state(z)
    alpha_ddot, _ = accelerations(t, z, params, torque, friction)
    arm = geo.moment_arms(alpha, params.geometry)
    y_ddot = geo.moment_arm_slopes(alpha, params.geometry) * alpha_dot**2 + arm * alpha_ddot
    return -arm * (tissue_forces(z, params) + _mu(params) * y_ddot)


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
    kinetic = (params.body.inertia * alpha_dot**2
               + 0.5 * jnp.sum(m[:, 0] * x_dot**2) + jnp.sum(_mu(params) * y_dot**2))
    potential = (2 * params.body.gravity_coefficient * jnp.cos(alpha)
                 + 0.5 * jnp.sum(k[:, 0] * x**2 + k[:, 1] * (y - x) ** 2 + k[:, 2] * y**2))
    return kinetic + potential


def dissipation(z: Float[Array, "18"], params: Params, friction: bool = False) -> Float[Array, ""]:
    """Power dissipated, 2R: tissue dampers plus ankle friction; equals -dE/dt without input."""
    alpha, x, alpha_dot, x_dot = split_state(z)
    c = params.tissue.damping
    y_dot = geo.moment_arms(alpha, params.geometry) * alpha_dot
    power = jnp.sum(c[:, 0] * x_dot**2 + c[:, 1] * (y_dot - x_dot) ** 2 + c[:, 2] * y_dot**2)
    if friction:
        power = power + 2 * friction_torque(z, params) * alpha_dot
    return power


def tendon_balance(alpha, params: Params) -> Float[Array, "2 4"]:
    """Static tendon balance x = k_b / (k_a + k_b) y at angle alpha, both legs (section 5.3.1)."""
    k = params.tissue.stiffness
    y = geo.elongations(alpha, params.geometry)
    return jnp.broadcast_to(k[:, 1] / (k[:, 0] + k[:, 1]) * y, (2, 4))


def initial_state(alpha0, params: Params) -> Float[Array, "18"]:
    """The thesis initial condition: alpha(0), static tendon balance, all velocities zero."""
    alpha0 = jnp.asarray(alpha0, dtype=jnp.float64)
    return join_state(alpha0, tendon_balance(alpha0, params), 0.0, jnp.zeros((2, 4)))
