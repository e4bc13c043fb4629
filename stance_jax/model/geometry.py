"""Unit lengths and moment arms of the four units, (3.1)-(3.2), vectorised over units.

For unit i the length is ``ybar_i(alpha)^2 = d_i^2 + r_i^2 - 2 d_i r_i cos(alpha + s_i alpha_i)``
with ``s = (-1, +1, +1, +1)``: AB uses cos(alpha - alpha_1), the others cos(alpha + alpha_i).
The elongation is ``y_i = ybar_i(alpha) - y0_i`` with the natural length ``y0_i`` taken at the
unit's rest angle (zero in the thesis).  ``alpha`` broadcasts against the four units: a scalar
gives (4,), an array of shape (n, 1) gives (n, 4), four angles give one value per unit.
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .params import ANGLE_SIGN, Geometry


def _phase(alpha, geometry: Geometry):
    return alpha + ANGLE_SIGN * geometry.alpha


def unit_lengths(alpha: Float[ArrayLike, "..."], geometry: Geometry) -> Float[Array, "..."]:
    """Unit lengths ybar_i(alpha) of (3.1)-(3.2)."""
    d, r = geometry.d, geometry.r
    return jnp.sqrt(d**2 + r**2 - 2 * d * r * jnp.cos(_phase(alpha, geometry)))


def natural_lengths(geometry: Geometry) -> Float[Array, "4"]:
    """Natural lengths y0_i: the unit lengths at the rest angle (alpha = 0 in the thesis)."""
    return unit_lengths(geometry.rest_angle, geometry)


def elongations(alpha: Float[ArrayLike, "..."], geometry: Geometry) -> Float[Array, "..."]:
    """Unit elongations y_i = ybar_i(alpha) - y0_i."""
    return unit_lengths(alpha, geometry) - natural_lengths(geometry)


def moment_arms(alpha: Float[ArrayLike, "..."], geometry: Geometry) -> Float[Array, "..."]:
    """dy_i/dalpha = d_i r_i sin(alpha + s_i alpha_i) / ybar_i (the t_i of Appendix A)."""
    return (
        geometry.d * geometry.r * jnp.sin(_phase(alpha, geometry)) / unit_lengths(alpha, geometry)
    )


def moment_arm_slopes(alpha: Float[ArrayLike, "..."], geometry: Geometry) -> Float[Array, "..."]:
    """d^2 y_i/dalpha^2 = (d_i r_i cos(alpha + s_i alpha_i) - (dy_i/dalpha)^2) / ybar_i."""
    dr = geometry.d * geometry.r
    arm = moment_arms(alpha, geometry)
    return (dr * jnp.cos(_phase(alpha, geometry)) - arm**2) / unit_lengths(alpha, geometry)


class UnitKinematics(eqx.Module):
    """Elongation ``y``, moment arm ``dy/dalpha``, its slope ``d^2 y/dalpha^2`` and the elongation
    rate ``y'`` of each unit at one body-to-foot angle and rate."""

    elongation: Float[Array, "4"]
    arm: Float[Array, "4"]
    slope: Float[Array, "4"]
    rate: Float[Array, "4"]


def kinematics(
    alpha: Float[ArrayLike, ""], geometry: Geometry, alpha_dot: Float[ArrayLike, ""] = 0.0
) -> UnitKinematics:
    """:func:`elongations`, :func:`moment_arms`, :func:`moment_arm_slopes` and the rates
    ``y' = (dy/dalpha) alpha'`` at once (one cosine, one sine and one square root per unit: the
    right-hand sides evaluate them once per call).  ``alpha`` is the angle of the shank to the
    foot: the sway angle on a level surface, ``alpha - s`` on a surface tilted by ``s``."""
    phase = _phase(alpha, geometry)
    dr = geometry.d * geometry.r
    cos = jnp.cos(phase)
    length = jnp.sqrt(geometry.d**2 + geometry.r**2 - 2 * dr * cos)
    arm = dr * jnp.sin(phase) / length
    return UnitKinematics(
        elongation=length - natural_lengths(geometry),
        arm=arm,
        slope=(dr * cos - arm**2) / length,
        rate=arm * alpha_dot,
    )
