"""Static equilibrium of the reduced dynamics (section 5.3.1), solved with optimistix.

At rest the free dynamics (3.15) reduce to G1(p) = 0: tendon balance
``k_b y = (k_a + k_b) x`` in every unit and ``A sin(alpha) + B cos(alpha) = 0`` for the angle.
"""

import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Float

from . import geometry as geo
from .full import FullModel
from .inputs import ConstantTorque
from .params import ANGLE_SIGN, Params


def static_residual(p: Float[Array, "9"], args) -> Float[Array, "9"]:
    """Accelerations at configuration ``p = (alpha, x_l, x_r)`` at rest under a constant torque."""
    params, torque = args
    z = jnp.concatenate([p, jnp.zeros(9)])
    return FullModel().rhs(0.0, z, params, ConstantTorque(torque))[9:]


def equilibrium(
    params: Params, alpha_guess: float = 0.0, torque: float = 0.0, *, throw: bool = True
) -> Float[Array, "18"]:
    """The equilibrium state (velocities zero) nearest ``alpha_guess``.

    ``torque`` is a constant external torque about the left ankle (N m).  The static residual
    is driven to zero by Levenberg-Marquardt (optimistix), which, unlike plain Newton, copes
    with the 1e5 spread of scales between the angle and tendon equations.  Raises if it does
    not converge; with ``throw=False`` it returns NaN instead, which keeps error callbacks out
    of ``vmap``-ed programs (under ``vmap`` they run for every point, and callbacks inside
    batched loops have been seen to deadlock JAX's CPU runtime).
    """
    p0 = FullModel().initial_state(alpha_guess, params)[:9]
    sol = optx.least_squares(
        static_residual,
        optx.LevenbergMarquardt(rtol=1e-12, atol=1e-14),
        p0,
        args=(params, jnp.asarray(torque, dtype=jnp.float64)),
        max_steps=200,
        throw=throw,
    )
    value = (
        sol.value if throw else jnp.where(sol.result == optx.RESULTS.successful, sol.value, jnp.nan)
    )
    return jnp.concatenate([value, jnp.zeros(9)])


def thesis_angle_residual(alpha, params: Params):
    """``A sin(alpha) + B cos(alpha)`` of section 5.3.1, tendon balance substituted, both legs
    alike."""
    g, k = params.geometry, params.tissue.stiffness
    ybar = geo.unit_lengths(alpha, g)
    y = ybar - geo.natural_lengths(g)
    x = k[:, 1] / (k[:, 0] + k[:, 1]) * y
    beta = 2 * g.d * g.r / ybar * ((k[:, 1] + k[:, 2]) * y - k[:, 1] * x)
    a = jnp.sum(beta * jnp.cos(g.alpha)) - 2 * params.body.gravity_coefficient
    b = jnp.sum(ANGLE_SIGN * beta * jnp.sin(g.alpha))
    return a * jnp.sin(alpha) + b * jnp.cos(alpha)
