"""The interface of fit objectives: a negative log-likelihood in unconstrained coordinates ``u``.
An objective holds its data, its model and its free groups (a :class:`~fit.groups.ParameterSpace`
mapping ``u`` to values) as fields; the solvers of :mod:`fit.solvers` see only this interface, so a
new objective (a new experiment's likelihood) plugs in by subclassing :class:`AbstractObjective`, or
:class:`AbstractLeastSquaresObjective` where its likelihood is a sum of squares.
"""

import abc
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float


class Linearisation(eqx.Module):
    """An objective at a point: value, gradient, information (Gauss-Newton or Fisher) and success;
    for least-squares objectives also the residuals and their Jacobian."""

    value: Float[Array, ""]
    grad: Float[Array, " p"]
    information: Float[Array, "p p"]
    ok: Bool[Array, ""]
    residuals: Float[Array, " m"] | None = None
    jacobian: Float[Array, "m p"] | None = None


@dataclasses.dataclass(frozen=True)
class Report:
    """What an objective says of its fit at the estimate: :func:`fit.uncertainty.summarise`'s
    ``stats``, ``goodness``, ``curves``, ``options`` and further :class:`~fit.FitResult` fields
    (``extras``: log-likelihood, AIC, derived quantities)."""

    stats: dict
    goodness: dict
    curves: dict
    options: dict
    extras: dict


class AbstractObjective(eqx.Module):
    """A negative log-likelihood (plus the free groups' negative log prior) of ``u``.

    ``value(u)`` is +inf where the model fails; ``linearise(u)`` gives the value, its gradient
    and the information matrix (expected Fisher or Gauss-Newton, plus the prior's curvature) the
    solvers step with and the standard errors come from.  The other methods are what
    :func:`fit.fit` asks of an objective: its free quantities, defaults, starts, stages and
    report.
    """

    name: eqx.AbstractClassVar[str]
    stackable: eqx.AbstractClassVar[bool]
    """Whether objectives of many recordings are optimised as one vmapped batch."""
    source: eqx.AbstractVar[str]
    """What the data are (a file name), for reports."""

    @abc.abstractmethod
    def value(self, u: Float[Array, " q"]) -> Float[Array, ""]:
        """The objective at ``u`` (+inf where the model fails)."""

    @abc.abstractmethod
    def linearise(self, u: Float[Array, " q"]) -> Linearisation:
        """Value, gradient and information at ``u``."""

    def information(self, u: Float[Array, " q"]) -> Float[Array, "q q"]:
        """The information matrix at ``u``."""
        return self.linearise(u).information

    @abc.abstractmethod
    def free_quantities(self, free: Sequence) -> list:
        """``free`` and the nuisances this objective always fits; :class:`~fit.FitError` for a
        quantity it cannot fit."""

    @abc.abstractmethod
    def bind(self, space) -> "AbstractObjective":
        """This objective over the free quantities ``space`` (a :class:`~fit.ParameterSpace`)."""

    @abc.abstractmethod
    def default_solver(self) -> Any:
        """The solver :func:`fit.fit` uses when none is given."""

    @abc.abstractmethod
    def default_max_steps(self) -> int:
        """The step cap :func:`fit.fit` uses when none is given."""

    @abc.abstractmethod
    def start_values(self, given: Mapping[str, float]) -> dict[str, float]:
        """Start values of every free quantity: ``given`` over the objective's defaults."""

    @abc.abstractmethod
    def internal_start(self, values: Mapping[str, float]) -> np.ndarray:
        """The unconstrained start ``u`` of ``values`` (with any coordinates of the objective's
        own after the free quantities')."""

    @abc.abstractmethod
    def stages(self) -> list[tuple["AbstractObjective", str]]:
        """The objectives optimised in turn, each from the previous end (the last is this one),
        with a label for progress reports."""

    @abc.abstractmethod
    def length(self) -> int:
        """The number of samples (a batch of stackable objectives is padded to the longest)."""

    @abc.abstractmethod
    def optimised_form(self, length: int) -> "AbstractObjective":
        """The objective the solvers see: padded to ``length`` samples, without what only the
        report uses (so that objectives of many recordings stack)."""

    @abc.abstractmethod
    def report(self, u: np.ndarray, lin: Linearisation, *, value: float, seed: int) -> Report:
        """The fit's report at the estimate ``u`` (``lin``: the linearisation there)."""


class AbstractLeastSquaresObjective(AbstractObjective):
    """An objective whose likelihood is Gaussian in weighted residuals: least-squares solvers
    minimise ``least_squares(u)``, whose half sum of squares is monotone in ``value(u)``."""

    @abc.abstractmethod
    def residuals(self, u: Float[Array, " q"]) -> tuple[Float[Array, " m"], Bool[Array, ""]]:
        """The weighted residuals and whether the model succeeded."""

    @abc.abstractmethod
    def least_squares(self, u: Float[Array, " q"]) -> Float[Array, " m"]:
        """Residuals for least-squares solvers (the prior folded in)."""

    @abc.abstractmethod
    def n_eff(self) -> Float[Array, ""]:
        """The number of residuals that count."""
