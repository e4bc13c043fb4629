"""The fit solvers' interface, their outcomes, and the linearisation they step with."""

import abc
import enum
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import programs

DECREMENT_TOL = 0.05
"""The convergence test of :func:`fit.result.fit_result`: the optimum within 0.05 standard
errors."""


class RESULTS(enum.IntEnum):
    """How the optimisation of one problem ended (the ``status`` of :class:`Run`)."""

    successful = 0
    stationary = 1
    max_steps_reached = 2
    nonfinite = 3

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    RESULTS.successful: "converged",
    RESULTS.stationary: "converged (objective stationary)",
    RESULTS.max_steps_reached: "iteration cap reached",
    RESULTS.nonfinite: "non-finite objective or gradient",
}
ACTIVE = -1
"""The status of a problem still being optimised."""


class Run(NamedTuple):
    """One batch of optimisations: end points ``u`` (R, p), accepted steps, :class:`RESULTS` codes
    and the objective after every accepted step (one list per problem)."""

    u: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    history: list


class AbstractFitSolver(eqx.Module):
    """A solver of a batch of fit objectives (``objective`` with a leading axis R, starts ``U0``
    (R, p)); :func:`optimise` calls ``init``, then ``step`` until ``terminate``, then
    ``postprocess``.  ``rewhiten_rounds``: restarts from the end point, whitened anew there, of
    problems that stopped more than :data:`DECREMENT_TOL` standard errors from the optimum."""

    name: eqx.AbstractClassVar[str]
    rewhiten_rounds: eqx.AbstractClassVar[int]

    @abc.abstractmethod
    def init(self, objective, U0: np.ndarray, max_steps: int) -> Any:
        """The solver's state at the starts."""

    @abc.abstractmethod
    def step(self, objective, state) -> Any:
        """One step of every problem that is not done."""

    @abc.abstractmethod
    def terminate(self, objective, state) -> bool:
        """Whether every problem is done."""

    @abc.abstractmethod
    def postprocess(self, objective, state) -> Run:
        """The end points, steps, outcomes and histories."""

    @abc.abstractmethod
    def progress(self, state) -> tuple[int, float]:
        """The most accepted steps of a problem and the lowest objective, for reports."""

    @abc.abstractmethod
    def loosened(self, tol: float) -> "AbstractFitSolver":
        """This solver with its tolerance no tighter than ``tol`` standard errors."""


def whitener(F, floor: float = 1e-10):
    """``L`` with ``L' F L = I`` (eigenvalues of ``F`` taken in absolute value and floored); NaN
    for an ``F`` of a batch that is not finite (LAPACK's eigh fails on it, and would fail the
    whole batch)."""
    F = 0.5 * (F + np.swapaxes(F, -1, -2))
    finite = np.isfinite(F).all(axis=(-2, -1))[..., None, None]
    lam, Q = np.linalg.eigh(np.where(finite, F, np.eye(F.shape[-1])))
    top = np.max(np.abs(lam), axis=-1, keepdims=True)
    lam = np.maximum(np.abs(lam), floor * top + 1e-300)
    return np.where(finite, Q / np.sqrt(lam)[..., None, :], np.nan)


def whitened_gradient(F, g):
    """``(L, L' g)`` for a batch of informations ``F`` (R, p, p) and gradients ``g`` (R, p): the
    gradient in standard errors, whose norm is the Newton decrement ``sqrt(g' F^-1 g)``."""
    L = whitener(F)
    return L, np.einsum("rpq,rp->rq", L, g)


def newton_decrement(objective, U) -> np.ndarray:
    """``sqrt(g' F^-1 g)`` at each row of ``U`` (the distance to the optimum in standard errors;
    inf where the objective, its gradient or its information is not finite)."""
    lin = linearise(objective, jnp.asarray(U))
    _, g_v = whitened_gradient(np.asarray(lin.information), np.asarray(lin.grad))
    decrement = np.linalg.norm(g_v, axis=1)
    return np.where(np.asarray(lin.ok) & np.isfinite(decrement), decrement, np.inf)


class Linearised(NamedTuple):
    """``objective.linearise`` of every problem of a batch (arrays with a leading axis R)."""

    value: jax.Array
    grad: jax.Array
    information: jax.Array
    ok: jax.Array
    residuals: jax.Array | None
    jacobian: jax.Array | None

    @staticmethod
    def fields_of(lin) -> tuple:
        """The fields of ``objective.linearise``'s result as a plain tuple (what an exported
        program returns)."""
        return tuple(getattr(lin, field) for field in Linearised._fields)


def linearise(objective, U) -> Linearised:
    """The linearisation of each problem of the batch ``objective`` at the rows of ``U``."""
    return Linearised(*_linearised(objective, U))


@programs.compiled
def _linearised(objective, U):
    lin = eqx.filter_vmap(lambda obj, u: obj.linearise(u))(objective, U)
    return Linearised.fields_of(lin)


def evaluate(objective, U):
    lin = linearise(objective, jnp.asarray(U))
    return tuple(np.asarray(x) for x in (lin.value, lin.grad, lin.information, lin.ok))
