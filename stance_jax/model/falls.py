"""When a standing body has fallen: its centre of mass has left the base of support.

The centre of mass lies ``x = h sin(alpha)`` in front of the ankles (the pendulum of (3.8));
the body has fallen once ``x`` passes the toe, in front, or the heel, behind.  A criterion is a
value with a ``margin(alpha, params)``, positive while standing and zero at the fall, which
:func:`stance_jax.simulate.solve` turns into a terminating diffrax event:

* :class:`BaseOfSupport` (the default) takes the toe and heel from the foot geometry already in the
  parameter set unless they are given: the foot reaches at least as far as its farthest unit
  attachment on either side, ``d`` of the anterior unit AB in front and the largest ``d`` of the
  posterior units CD, EF, GH behind (128.5 mm and 79.8 mm in the thesis set: a fall at 8.5 deg
  forward and 5.3 deg backward, ``docs/model.md``);
* :class:`AngleLimit` stops at a stated sway angle instead.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .params import Params

ANTERIOR_UNITS = (0,)
"""Units attached in front of the ankle (AB: it shortens as the body leans forward, (3.1))."""
POSTERIOR_UNITS = (1, 2, 3)
"""Units attached behind the ankle (CD, EF, GH: they lengthen as the body leans forward, (3.2))."""


class AbstractFallCriterion(eqx.Module):
    """Says how far a sway angle is from a fall."""

    @abc.abstractmethod
    def margin(self, alpha: Float[ArrayLike, ""], params: Params) -> Float[Array, ""]:
        """Positive while standing, zero at the fall, negative beyond it."""

    @abc.abstractmethod
    def describe(self, params: Params) -> dict:
        """The criterion in SI units, for JSON output, with the standing range's ends
        ``forward_limit_rad`` and ``backward_limit_rad`` (both positive)."""


class BaseOfSupport(AbstractFallCriterion):
    """A fall is the centre of mass passing the toe or the heel (m from the ankle, horizontally).

    ``toe`` / ``heel`` ``None``: the farthest unit attachment in front / behind (module docstring).
    """

    toe: float | None = None
    heel: float | None = None

    def __check_init__(self):
        for name, value in (("toe", self.toe), ("heel", self.heel)):
            _check_positive(f"BaseOfSupport.{name}", value, "m")

    def edges(self, params: Params) -> tuple[Float[Array, ""], Float[Array, ""]]:
        """``(toe, heel)``, both positive distances from the ankle (m)."""
        d = params.geometry.d
        toe = jnp.max(d[jnp.asarray(ANTERIOR_UNITS)]) if self.toe is None else jnp.asarray(self.toe)
        heel = (
            jnp.max(d[jnp.asarray(POSTERIOR_UNITS)])
            if self.heel is None
            else jnp.asarray(self.heel)
        )
        return toe, heel

    def margin(self, alpha: Float[ArrayLike, ""], params: Params) -> Float[Array, ""]:
        toe, heel = self.edges(params)
        x = params.body.h * jnp.sin(alpha)
        return jnp.minimum(toe - x, heel + x)

    def describe(self, params: Params) -> dict:
        toe, heel = (float(e) for e in _edges(self, params))
        h = float(params.body.h)
        return {
            "kind": "base_of_support",
            "toe_m": toe,
            "heel_m": heel,
            "forward_limit_rad": _lean_angle(toe, h),
            "backward_limit_rad": _lean_angle(heel, h),
        }


class AngleLimit(AbstractFallCriterion):
    """A fall is the sway angle leaving ``[-backward, forward]`` (rad; ``backward`` defaults to
    ``forward``)."""

    forward: float
    backward: float | None = None

    def __check_init__(self):
        _check_positive("AngleLimit.forward", self.forward, "rad")
        _check_positive("AngleLimit.backward", self.backward, "rad")

    def margin(self, alpha: Float[ArrayLike, ""], params: Params) -> Float[Array, ""]:
        backward = self.forward if self.backward is None else self.backward
        return jnp.minimum(self.forward - alpha, backward + alpha)

    def describe(self, params: Params) -> dict:
        backward = self.forward if self.backward is None else self.backward
        return {
            "kind": "angle_limit",
            "forward_limit_rad": float(self.forward),
            "backward_limit_rad": float(backward),
        }


def check_standing(falls: AbstractFallCriterion | None, alpha0: float, params: Params) -> None:
    """``ValueError`` if a simulation would start at ``alpha0`` already fallen by ``falls``: outside
    the described limits (not by the margin: it sees ``sin(alpha)``, positive upside down)."""
    if falls is None:
        return
    limits = falls.describe(params)
    if not -limits["backward_limit_rad"] < alpha0 < limits["forward_limit_rad"]:
        raise ValueError(
            f"alpha0 = {alpha0!r} rad starts the body fallen; expected a lean between "
            f"-{limits['backward_limit_rad']:.4g} and {limits['forward_limit_rad']:.4g} rad "
            f"({limits['kind'].replace('_', ' ')})"
        )


@eqx.filter_jit
def _edges(criterion: BaseOfSupport, params: Params) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """``criterion.edges(params)`` as one compiled program (op by op it is ten, each a program to
    load)."""
    return criterion.edges(params)


def _check_positive(name: str, value, unit: str) -> None:
    if isinstance(value, (int, float)) and not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r} {unit}; expected a positive finite number")


def _lean_angle(distance: float, h: float) -> float:
    """The lean at which the centre of mass is ``distance`` from the ankle (pi/2 if it never is)."""
    return math.asin(min(distance / h, 1.0))


DEFAULT_FALLS = BaseOfSupport()
"""The fall criterion simulations use unless told otherwise."""
