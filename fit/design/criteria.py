"""Design criteria on the targets' covariance, and the constraints a laboratory states.

A-optimal: the sum of the targets' variances relative to their values squared (for one target,
its squared coefficient of variation); D-optimal: the log-determinant of their covariance.  A
prior over truths enters as the mean criterion over draws (Bayesian design; Chaloner & Verdinelli
1995, Stat Sci 10:273).  Constraints bound the forced sway and the stimulus; every variance is
linear in the line powers, so the largest feasible multiple of a spectrum is found in closed form.
"""

import math
from typing import Literal, final

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..free import FitError
from .information import LineInformation

CRITERIA = ("A", "D")
LIMITS = ("sway_rms", "sway_peak", "stimulus_rms", "stimulus_peak")
"""The fields of :class:`Constraints`."""


def criterion(
    info: LineInformation, amplitudes: Float[Array, " k"], kind: Literal["A", "D"]
) -> Float[Array, ""]:
    """The ``kind``-optimality criterion (smaller is better) of ``amplitudes`` under ``info``."""
    cov = info.covariance(amplitudes)
    if kind == "A":
        return jnp.sum(jnp.diagonal(cov) / info.target_values**2)
    return jnp.linalg.slogdet(cov)[1]


@final
class Constraints(eqx.Module):
    """The limits of an experiment: rms and peak of the forced sway (rad), rms and peak of the
    stimulus (N m for a torque, rad for a tilt); None: no limit.  The sway's rms limit is the
    regime the linear model describes (default 0.5 deg)."""

    sway_rms: float | None = math.radians(0.5)
    sway_peak: float | None = None
    stimulus_rms: float | None = None
    stimulus_peak: float | None = None

    def __check_init__(self):
        for name in LIMITS:
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise FitError(f"constraint {name} = {value!r}; expected a positive finite limit")
        if all(getattr(self, n) is None for n in LIMITS):
            raise FitError("no constraint: give a limit of the sway or of the stimulus")

    def rms_limits(
        self, sway_crest: float = math.sqrt(2), stimulus_crest: float = math.sqrt(2)
    ) -> tuple[float, float]:
        """(sway, stimulus) rms limits, each peak limit read as an rms limit at the given crest
        factor (inf where unlimited)."""

        def limit(rms, peak, crest):
            return min(math.inf if rms is None else rms, math.inf if peak is None else peak / crest)

        return (
            limit(self.sway_rms, self.sway_peak, sway_crest),
            limit(self.stimulus_rms, self.stimulus_peak, stimulus_crest),
        )


def feasible_scale(
    info: LineInformation,
    amplitudes: Float[Array, " k"],
    limits: tuple[float, float] | Float[Array, "2"],
) -> Float[Array, ""]:
    """The largest factor on ``amplitudes`` whose forced sway and stimulus rms meet ``limits``
    (sway rad, stimulus; both rms values are linear in the factor)."""
    sway, stimulus = limits
    stimulus_rms = jnp.sqrt(jnp.sum(amplitudes**2) / 2)
    return jnp.minimum(sway / info.sway_rms(amplitudes), stimulus / stimulus_rms)
