"""External torque inputs u(t) about the left ankle, as callable pytrees.

Every input is an ``equinox.Module`` with ``__call__(t) -> torque`` in N m, so it can be
jitted, vmapped and differentiated like the parameters.
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


class ZeroTorque(eqx.Module):
    """No external torque."""

    def __call__(self, t) -> Float[Array, ""]:
        return jnp.zeros_like(jnp.asarray(t, dtype=jnp.float64))


class ConstantTorque(eqx.Module):
    """A constant torque ``value`` (N m)."""

    value: Float[ArrayLike, ""]

    def __call__(self, t) -> Float[Array, ""]:
        return self.value + jnp.zeros_like(jnp.asarray(t, dtype=jnp.float64))


class TabulatedTorque(eqx.Module):
    """A sampled torque ``values`` at increasing ``times``, linearly interpolated, held at the
    ends."""

    times: Float[Array, "n"]
    values: Float[Array, "n"]

    def __call__(self, t) -> Float[Array, ""]:
        return jnp.interp(t, self.times, self.values)
