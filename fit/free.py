"""Free quantities of a fit as values: what moves, on which scale, under which prior.

A fit moves a few free quantities; every other parameter keeps its base value (thesis or file):

* :class:`Scale` multiplies every tissue stiffness or damping (the thesis' "% of K_o"), one
  sub-unit column (``tissue="tendon"``) or one unit row (``unit="CD"``) of the (4, 3) tables;
* :class:`Parameter` is one named model parameter (its SI value);
* :class:`ControlGain` is a gain of the objective's feedback controller (K_p, K_d, tau, K_i),
  :class:`NoiseCorner` the corner of low-pass torque noise;
* :class:`Nuisance` is a quantity of the objective alone (start angle, noise intensities).

Each carries a transform to unconstrained coordinates ``u`` (:class:`Log`: ``u = log value``;
:class:`LogBounded`: ``log value = log lo + (log hi - log lo) sigmoid(u)``; :class:`Identity`
and :class:`Bounded` for signed quantities) and an optional prior of :mod:`fit.priors` on the
value (``Scale("stiffness").bounded(0.1, 10).with_prior(1.0, 0.5)``: a Gaussian :class:`Normal`).
"""

import abc
import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from stance_jax.model import params as P
from stance_jax.model.control import DEFAULT_PD
from stance_jax.model.names import split_name

from .errors import FitError as FitError
from .priors import Flat as Flat
from .priors import LogNormal as LogNormal
from .priors import Normal as Normal


class AbstractTransform(abc.ABC):
    """The map between a value and its unconstrained coordinate ``u``."""

    positive: ClassVar[bool]
    bounds: tuple[float, float] | None

    @abc.abstractmethod
    def to_internal(self, value: float) -> float:
        """``u`` of a valid ``value`` (host-side)."""

    @abc.abstractmethod
    def to_value(self, u):
        """The value at ``u`` (traceable)."""

    @abc.abstractmethod
    def check(self, value: float) -> str | None:
        """Why ``value`` is outside the transform's range, or None."""


@dataclasses.dataclass(frozen=True)
class Identity(AbstractTransform):
    """``value = u``."""

    positive = False
    bounds = None

    def to_internal(self, value):
        return value

    def to_value(self, u):
        return u

    def check(self, value):
        return None


@dataclasses.dataclass(frozen=True)
class Log(AbstractTransform):
    """``value = exp(u)``: a positive quantity."""

    positive = True
    bounds = None

    def to_internal(self, value):
        return math.log(value)

    def to_value(self, u):
        return jnp.exp(u)

    def check(self, value):
        return None if value > 0 else "must be positive (it is fitted on a log scale)"


def _check_bounds(lo: float, hi: float, positive: bool):
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise FitError(f"bounds ({lo!r}, {hi!r}) must be finite")
    if not lo < hi:
        raise FitError(f"bounds ({lo!r}, {hi!r}) must satisfy lo < hi")
    if positive and not lo > 0:
        raise FitError(f"lower bound {lo!r} must be positive (log scale)")


@dataclasses.dataclass(frozen=True)
class Bounded(AbstractTransform):
    """``value = lo + (hi - lo) sigmoid(u)``."""

    lo: float
    hi: float
    positive = False

    def __post_init__(self):
        _check_bounds(self.lo, self.hi, self.positive)

    @property
    def bounds(self):
        return (self.lo, self.hi)

    def _limits(self):
        return self.lo, self.hi

    def to_internal(self, value):
        lo, hi = self._limits()
        x = math.log(value) if self.positive else value
        s = (x - lo) / (hi - lo)
        return math.log(s / (1 - s))

    def to_value(self, u):
        lo, hi = self._limits()
        x = lo + (hi - lo) * jax.nn.sigmoid(u)
        return jnp.exp(x) if self.positive else x

    def check(self, value):
        if self.positive and not value > 0:
            return "must be positive (it is fitted on a log scale)"
        if not self.lo < value < self.hi:
            return f"lies outside its bounds ({self.lo!r}, {self.hi!r})"
        return None


@dataclasses.dataclass(frozen=True)
class LogBounded(Bounded):
    """``log value = log lo + (log hi - log lo) sigmoid(u)``: a positive quantity in (lo, hi)."""

    positive = True

    def _limits(self):
        return math.log(self.lo), math.log(self.hi)


@dataclasses.dataclass(frozen=True)
class AbstractFree(abc.ABC):
    """A free quantity: its name and unit, its transform and optional prior, its default start,
    and what it does to the model parameters."""

    kind: ClassVar[str]

    @property
    @abc.abstractmethod
    def name(self) -> str:
        """The name in results and reports."""

    @property
    @abc.abstractmethod
    def unit(self) -> str:
        """The unit of the value."""

    @property
    @abc.abstractmethod
    def transform(self) -> AbstractTransform:
        """The map to the unconstrained coordinate."""

    @property
    @abc.abstractmethod
    def prior(self) -> Normal | Flat | None:
        """The Gaussian prior of the value, :class:`Flat` or None (no prior)."""

    @abc.abstractmethod
    def default_start(self, base: P.Params) -> float:
        """The start value on the base parameters ``base``."""

    @abc.abstractmethod
    def apply(self, params: P.Params, value) -> P.Params:
        """``params`` with this quantity at ``value`` (traceable)."""

    @property
    def positive(self) -> bool:
        return self.transform.positive

    @property
    def bounds(self) -> tuple[float, float] | None:
        return self.transform.bounds

    def to_internal(self, value: float) -> float:
        """``u`` of the start ``value``, or :class:`FitError` naming the quantity."""
        value = float(value)
        if not math.isfinite(value):
            raise FitError(f"{self.name} = {value!r}: expected a finite start value")
        why = self.transform.check(value)
        if why is not None:
            raise FitError(
                f"{self.name} = {value!r} {why}"
                if why.startswith("lies")
                else f"{self.name} = {value!r}: {why}"
            )
        return self.transform.to_internal(value)

    def to_value(self, u):
        return self.transform.to_value(u)

    def bounded(self, lo: float, hi: float) -> "AbstractFree":
        """This quantity within ``(lo, hi)``: :class:`LogBounded` if positive, else Bounded."""
        transform = LogBounded(lo, hi) if self.positive else Bounded(lo, hi)
        return dataclasses.replace(self, transform=transform)

    def with_prior(self, mean: float, sd: float) -> "AbstractFree":
        """This quantity with the Gaussian prior ``Normal(mean, sd)``."""
        return dataclasses.replace(self, prior=Normal(mean, sd))


TISSUES = {"tendon": 0, "muscle": 1, "ligament": 2, "a": 0, "b": 1, "c": 2}
"""The sub-unit columns of the tissue tables, by tissue and by thesis letter."""


@dataclasses.dataclass(frozen=True)
class Scale(AbstractFree):
    """A multiplier of the tissue ``field`` (``"stiffness"`` or ``"damping"``): of every entry,
    of one ``tissue`` column (tendon/a, muscle/b, ligament/c) or of one ``unit`` row (AB, CD, EF,
    GH)."""

    field: str
    tissue: str | None = None
    unit_row: str | None = None
    transform: AbstractTransform = Log()
    prior: Normal | Flat | None = None
    kind = "scale"
    unit = "1"

    def __post_init__(self):
        if self.field not in ("stiffness", "damping"):
            raise FitError(f"Scale field {self.field!r}; expected 'stiffness' or 'damping'")
        if self.tissue is not None and self.unit_row is not None:
            raise FitError("a Scale selects a tissue column or a unit row, not both")
        if self.tissue is not None and self.tissue not in TISSUES:
            raise FitError(f"tissue {self.tissue!r}; expected one of {', '.join(TISSUES)}")
        if self.unit_row is not None and self.unit_row not in P.UNITS:
            raise FitError(f"unit {self.unit_row!r}; expected one of {', '.join(P.UNITS)}")

    @property
    def name(self):
        which = self.tissue or self.unit_row
        return f"{self.field}_scale" + (f"_{which}" if which else "")

    @property
    def mask(self) -> np.ndarray:
        """The (4, 3) entries of the tissue table this scale multiplies."""
        m = np.zeros((4, 3), dtype=bool)
        rows = slice(None) if self.unit_row is None else P.UNITS.index(self.unit_row)
        cols = slice(None) if self.tissue is None else TISSUES[self.tissue]
        m[rows, cols] = True
        return m

    def default_start(self, base):
        return 1.0

    def apply(self, params, value):
        factor = jnp.where(self.mask, value, 1.0)
        tissue = params.tissue
        tissue = P.Tissue(
            tissue.mass,
            tissue.stiffness * factor if self.field == "stiffness" else tissue.stiffness,
            tissue.damping * factor if self.field == "damping" else tissue.damping,
        )
        return P.Params(params.body, params.geometry, tissue, params.friction)


@dataclasses.dataclass(frozen=True)
class Parameter(AbstractFree):
    """One named model parameter (:data:`stance_jax.model.params.PARAMETER_NAMES`), in SI."""

    parameter: str
    transform: AbstractTransform | None = None
    prior: Normal | Flat | None = None
    kind = "parameter"
    unit = "SI"

    def __post_init__(self):
        if self.parameter not in P.PARAMETER_NAMES:
            raise FitError(f"unknown parameter {self.parameter!r}; expected a name such as k_b_CD")
        signed = split_name(self.parameter)[0] in SIGNED_STEMS
        _default_transform(self, Identity() if signed else Log())

    @property
    def name(self):
        return self.parameter

    def default_start(self, base):
        return float(P.get(base, self.parameter))

    def apply(self, params, value):
        return P.set(params, self.parameter, value)


SIGNED_STEMS = ("rest_angle",)
"""Parameters that may take either sign (fitted without the log transform)."""


def _default_transform(free: AbstractFree, default: AbstractTransform):
    if free.transform is None:
        object.__setattr__(free, "transform", default)


@dataclasses.dataclass(frozen=True)
class _ObjectiveQuantity(AbstractFree):
    """A quantity read by the objective itself: the model parameters do not change."""

    def apply(self, params, value):
        return params


NUISANCES = {
    "alpha0": ("rad", 0.0, False),
    "alpha_dot0": ("rad/s", 0.0, False),
    "noise_torque": ("N m s^0.5", 1.0, True),
    "measurement_noise": ("rad", 1e-4, True),
}
"""Objective nuisances: unit, default start value, positive?"""
NOISE_NUISANCES = ("noise_torque", "measurement_noise")
"""The nuisances of the stochastic objective (always free there)."""


@dataclasses.dataclass(frozen=True)
class Nuisance(_ObjectiveQuantity):
    """A quantity of the objective: ``alpha0`` (rad) and ``alpha_dot0`` (rad/s) of release fits,
    ``noise_torque`` (N m s^1/2) and ``measurement_noise`` (rad) of the stochastic model."""

    quantity: str
    transform: AbstractTransform | None = None
    prior: Normal | Flat | None = None
    kind = "nuisance"

    def __post_init__(self):
        if self.quantity not in NUISANCES:
            raise FitError(f"nuisance {self.quantity!r}; expected one of {', '.join(NUISANCES)}")
        _default_transform(self, Log() if NUISANCES[self.quantity][2] else Identity())

    @property
    def name(self):
        return self.quantity

    @property
    def unit(self):
        return NUISANCES[self.quantity][0]

    def default_start(self, base):
        return NUISANCES[self.quantity][1]


CONTROL = {
    "stiffness": ("N m/rad", float(DEFAULT_PD.stiffness), (20.0, 5000.0)),
    "damping": ("N m s/rad", float(DEFAULT_PD.damping), (1.0, 3000.0)),
    "delay": ("s", float(DEFAULT_PD.delay), (0.02, 0.4)),
    "integral": ("N m/(rad s)", 10.0, (0.01, 2000.0)),
    "proprioceptive_weight": ("1", 0.5, (0.0, 1.0)),
    "visual_weight": ("1", 0.1, (0.0, 1.0)),
}
"""Controller gains: unit, default start (those of
:data:`~stance_jax.model.control.DEFAULT_PD`; K_i where the integral is free) and default bounds
for a 75 kg adult (m g h ~ 640 N m/rad): total stiffness 1.2-1.7 m g h with passive 0.1-0.9
m g h (Peterka 2002; Loram & Lakie 2002), K_d a few hundred N m s/rad, tau 0.1-0.2 s (Pasma et
al. 2017); the bounds are wide.  The sensory weights W_P and W_V (start 0.5 and 0.1: Peterka
2002's eyes-open firm-surface range) are fitted in (0, 1) on a logistic scale."""


@dataclasses.dataclass(frozen=True)
class ControlGain(_ObjectiveQuantity):
    """A gain of the objective's :class:`~stance_jax.model.control.DelayedPD`: ``"stiffness"``
    K_p (N m/rad), ``"damping"`` K_d (N m s/rad), ``"delay"`` tau (s), ``"integral"`` K_i
    (N m/(rad s)), or a sensory weight ``"proprioceptive_weight"`` W_P or ``"visual_weight"`` W_V;
    bounded by default (:data:`CONTROL`), so a fit of a recording needs none."""

    gain: str
    transform: AbstractTransform | None = None
    prior: Normal | Flat | None = None
    kind = "control"

    def __post_init__(self):
        if self.gain not in CONTROL:
            raise FitError(f"control gain {self.gain!r}; expected one of {', '.join(CONTROL)}")
        lo, hi = CONTROL[self.gain][2]
        _default_transform(self, LogBounded(lo, hi) if lo > 0 else Bounded(lo, hi))

    @property
    def name(self):
        return f"control_{self.gain}"

    @property
    def unit(self):
        return CONTROL[self.gain][0]

    def default_start(self, base):
        return CONTROL[self.gain][1]


NOISE_CORNER_HZ = (1.0, (0.01, 20.0))
"""Default start and bounds (Hz) of the corner of low-pass torque noise."""


@dataclasses.dataclass(frozen=True)
class NoiseCorner(_ObjectiveQuantity):
    """The corner frequency (Hz) of first-order low-pass torque noise."""

    transform: AbstractTransform | None = None
    prior: Normal | Flat | None = None
    kind = "control"
    unit = "Hz"
    name = "noise_corner_hz"

    def __post_init__(self):
        _default_transform(self, LogBounded(*NOISE_CORNER_HZ[1]))

    def default_start(self, base):
        return NOISE_CORNER_HZ[0]
