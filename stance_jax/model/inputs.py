"""What the surroundings do to the body: inputs as callable pytrees.

Every input is an :class:`AbstractInput` (an ``equinox.Module``), so it can be jitted, vmapped
and differentiated like the parameters.  At each instant it gives the :class:`Surroundings`: an
external torque about both ankles (N m, positive toward positive sway), the support surface's
tilt about the ankle axis (rad, with its rate and acceleration; the feet and the tissue
attachments rotate with it) and the visual scene's tilt (rad, with its rate; it enters only the
sensory channel of a controller).  ``input(t)`` is the external torque alone.

The torques here (:class:`ZeroTorque`, :class:`ConstantTorque`, :class:`TabulatedTorque`) leave
the surface and the scene level; the stimuli of :mod:`stance_jax.stimulus` tilt them.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


class Surroundings(eqx.Module):
    """The inputs at one instant: ``torque`` (N m), ``surface`` tilt (rad) with its ``surface_rate``
    and ``surface_acceleration``, ``visual`` tilt (rad) with its ``visual_rate``."""

    torque: Float[Array, ""]
    surface: Float[Array, ""]
    surface_rate: Float[Array, ""]
    surface_acceleration: Float[Array, ""]
    visual: Float[Array, ""]
    visual_rate: Float[Array, ""]

    @classmethod
    def of_torque(cls, torque: Float[ArrayLike, ""]) -> "Surroundings":
        """An external torque, the surface and the visual scene level and still."""
        torque = jnp.asarray(torque, dtype=jnp.float64)
        zero = jnp.zeros_like(torque)
        return cls(torque, zero, zero, zero, zero, zero)


class AbstractInput(eqx.Module):
    """An input of the ankle models: the :class:`Surroundings` at each time ``t`` (s)."""

    @abc.abstractmethod
    def __call__(self, t) -> Float[Array, ""]:
        """The external torque about both ankles at ``t`` (N m)."""

    @abc.abstractmethod
    def surroundings(self, t) -> Surroundings:
        """Everything the input does at ``t``."""


class AbstractTorque(AbstractInput):
    """An external torque alone: the surface and the visual scene stay level."""

    def surroundings(self, t) -> Surroundings:
        return Surroundings.of_torque(self(t))


class ZeroTorque(AbstractTorque):
    """No external torque."""

    def __call__(self, t) -> Float[Array, ""]:
        return jnp.zeros_like(jnp.asarray(t, dtype=jnp.float64))


class ConstantTorque(AbstractTorque):
    """A constant torque ``value`` (N m)."""

    value: Float[ArrayLike, ""]

    def __call__(self, t) -> Float[Array, ""]:
        return self.value + jnp.zeros_like(jnp.asarray(t, dtype=jnp.float64))


class TabulatedTorque(AbstractTorque):
    """A sampled torque ``values`` at increasing ``times``, linearly interpolated, held at the
    ends."""

    times: Float[Array, "n"]
    values: Float[Array, "n"]

    def __call__(self, t) -> Float[Array, ""]:
        return jnp.interp(t, self.times, self.values)


class HeldSurroundings(AbstractInput):
    """The surroundings ``value`` held at all times (linearisation about them, static tilts)."""

    value: Surroundings

    def __call__(self, t) -> Float[Array, ""]:
        return self.value.torque

    def surroundings(self, t) -> Surroundings:
        return self.value


class SummedInputs(AbstractInput):
    """The sum of ``parts``: their torques add, and so do their tilts (e.g. a stimulus and a noise
    torque)."""

    parts: tuple[AbstractInput, ...]

    def __call__(self, t) -> Float[Array, ""]:
        return sum(part(t) for part in self.parts)

    def surroundings(self, t) -> Surroundings:
        return jax.tree.map(lambda *x: sum(x), *(part.surroundings(t) for part in self.parts))
