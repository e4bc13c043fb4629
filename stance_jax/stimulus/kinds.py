"""The three kinds of stimulus, each an input of the ankle models carrying one signal.

* :class:`ExternalTorque`: a torque about both ankles (N m, positive toward positive sway), the
  input torque of the sway equation, e.g. a push or pull at the pelvis.
* :class:`SurfaceTilt`: the support surface tilts about the ankle axis (rad, positive toes-down,
  the sense of forward lean).  The feet and the tissue attachments rotate with it, so the tissue
  follows the body-to-foot angle ``alpha - s`` while gravity follows ``alpha`` (Peterka 2002,
  J Neurophysiol 88:1097).
* :class:`VisualTilt`: the visual surround tilts (rad, same sense); only a controller's sensed
  angle sees it.

Each is an :class:`~stance_jax.model.inputs.AbstractInput`: ``stimulus(t)`` is the external
torque (zero for the tilts), ``stimulus.surroundings(t)`` everything it does at ``t``.
"""

import abc
from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Real

from ..model.inputs import AbstractInput, Surroundings
from .signals import AbstractSignal, RecordedSignal


class AbstractStimulus(AbstractInput):
    """An input that carries one :class:`~stance_jax.stimulus.signals.AbstractSignal`."""

    signal: eqx.AbstractVar[AbstractSignal]
    name: eqx.AbstractClassVar[str]
    unit: eqx.AbstractClassVar[str]

    @classmethod
    @abc.abstractmethod
    def surroundings_of(cls, value, rate, acceleration) -> Surroundings:
        """The surroundings where this kind's signal has ``value``, ``rate`` and ``acceleration``
        (how the kind enters the model; its Jacobian is the linearisation's input matrix)."""

    def surroundings(self, t) -> Surroundings:
        return self.surroundings_of(
            self.signal(t), self.signal.rate(t), self.signal.acceleration(t)
        )

    def describe(self) -> dict:
        """The kind, its unit and the signal's description, as JSON values."""
        return {"kind": self.name, "unit": self.unit, "signal": self.signal.describe()}


@final
class ExternalTorque(AbstractStimulus):
    """The torque ``signal(t)`` (N m) about both ankles, positive toward positive sway."""

    signal: AbstractSignal
    name: ClassVar[str] = "torque"
    unit: ClassVar[str] = "N m"

    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return self.signal(t)

    @classmethod
    def surroundings_of(cls, value, rate, acceleration) -> Surroundings:
        return Surroundings.of_torque(value)


@final
class SurfaceTilt(AbstractStimulus):
    """The support surface's tilt ``s = signal(t)`` (rad, positive toes-down), with its rate and
    acceleration; no external torque."""

    signal: AbstractSignal
    name: ClassVar[str] = "surface"
    unit: ClassVar[str] = "rad"

    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jnp.zeros_like(self.signal(t))

    @classmethod
    def surroundings_of(cls, value, rate, acceleration) -> Surroundings:
        zero = jnp.zeros_like(value)
        return Surroundings(zero, value, rate, acceleration, zero, zero)


@final
class VisualTilt(AbstractStimulus):
    """The visual surround's tilt ``v = signal(t)`` (rad, positive in the sense of forward lean),
    with its rate; no external torque, the surface level."""

    signal: AbstractSignal
    name: ClassVar[str] = "visual"
    unit: ClassVar[str] = "rad"

    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jnp.zeros_like(self.signal(t))

    @classmethod
    def surroundings_of(cls, value, rate, acceleration) -> Surroundings:
        zero = jnp.zeros_like(value)
        return Surroundings(zero, zero, zero, zero, value, rate)


KINDS: dict[str, type[AbstractStimulus]] = {
    kind.name: kind for kind in (ExternalTorque, SurfaceTilt, VisualTilt)
}
"""The stimulus kinds by name: ``"torque"``, ``"surface"``, ``"visual"``."""


def from_record(
    kind: str, times: Float[ArrayLike, "n"], values: Float[ArrayLike, "n"]
) -> AbstractStimulus:
    """The stimulus ``kind`` (a name of :data:`KINDS`) of a recorded column: ``values`` (N m for
    a torque, rad for a tilt) at ``times`` (s), as a
    :class:`~stance_jax.stimulus.signals.RecordedSignal`."""
    if kind not in KINDS:
        raise ValueError(f"stimulus kind {kind!r}; expected one of {sorted(KINDS)}")
    return KINDS[kind](RecordedSignal(times, values))
