"""Priors of free quantities as values: :class:`Normal` (Gaussian in the value), :class:`LogNormal`
(Gaussian in its log, for a positive quantity) and :class:`Flat` (none, not even a default one).

Each gives ``log_density(value)``, the term it adds to the log-likelihood, and
``log_density_on(value, base)`` for a prior stated per body (:class:`fit.active.PassivePrior`).
"""

import dataclasses
import math

import jax.numpy as jnp

from .errors import FitError


@dataclasses.dataclass(frozen=True)
class Normal:
    """A Gaussian prior of the value: ``-0.5 ((value - mean) / sd)^2`` in the log-likelihood."""

    mean: float
    sd: float

    def __post_init__(self):
        if not (math.isfinite(self.mean) and math.isfinite(self.sd)):
            raise FitError(
                f"prior mean {self.mean!r} and standard deviation {self.sd!r} must be finite"
            )
        if not self.sd > 0:
            raise FitError(f"prior standard deviation {self.sd!r} must be positive")

    def log_density(self, value):
        return -0.5 * ((value - self.mean) / self.sd) ** 2

    def log_density_on(self, value, base):  # base: read by a prior stated per body (fit.active)
        return self.log_density(value)


@dataclasses.dataclass(frozen=True)
class LogNormal(Normal):
    """A log-normal prior of the value of this ``mean`` and ``sd``: ``log value`` Gaussian,
    ``-0.5 ((log value - mu) / s)^2`` with ``s^2 = log(1 + (sd / mean)^2)``,
    ``mu = log mean - s^2 / 2``."""

    def __post_init__(self):
        super().__post_init__()
        if not self.mean > 0:
            raise FitError(f"log-normal prior mean {self.mean!r} must be positive")

    @property
    def log_sd(self) -> float:
        return math.sqrt(math.log1p((self.sd / self.mean) ** 2))

    def log_density(self, value):
        s = self.log_sd
        mu = math.log(self.mean) - 0.5 * s**2
        return -0.5 * ((jnp.log(value) - mu) / s) ** 2


@dataclasses.dataclass(frozen=True)
class Flat:
    """No prior term; as a quantity's prior it also keeps off a default one (``fit_trace`` gives
    ``Scale("stiffness")`` of an active fit a prior unless the value carries one)."""

    def log_density(self, value):
        return jnp.zeros_like(value)

    log_density_on = Normal.log_density_on
