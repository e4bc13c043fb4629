"""Fit solvers as values, and the one loop that drives them.

A fit's ``method`` is a solver *value* with optimistix's four-part interface, ``init``, ``step``,
``terminate`` and ``postprocess``, over a batch of independent problems (restarts or recordings,
one compiled evaluation of all of them per step, so ``progress`` can report):

* :class:`FisherScoring` (the default of passive fits) steps with the objective's expected
  information; the stochastic likelihood is not a sum of squares (its innovation variances
  depend on the parameters), and no optimistix solver takes an expected information;
* :class:`Optimistix` runs any optimistix solver: an ``optimistix.AbstractLeastSquaresSolver``
  (``optx.LevenbergMarquardt``, ``optx.GaussNewton``) minimises the residuals of a
  least-squares objective, an ``optimistix.AbstractMinimiser`` (``optx.BFGS``, the default of
  active fits, ``optx.LBFGS``) its value;
* :class:`Optax` runs an optax gradient transformation (``optax.adam(...)``) on the gradient.

All run in coordinates whitened by the information at the start, ``u = u0 + L v`` with
``L' F(u0) L = I``: one unit of ``v`` is one standard error, so a tolerance is a distance in
standard errors.  A problem that is done stays frozen.  Outcomes are :class:`RESULTS`.
:func:`as_solver` takes an optimistix solver or an optax transformation as it is.
"""

from __future__ import annotations

import numpy as np
import optax
import optimistix as optx

from .base import (
    DECREMENT_TOL,
    RESULTS,
    AbstractFitSolver,
    Linearised,
    Run,
    linearise,
    newton_decrement,
    whitened_gradient,
    whitener,
)
from .optax_solver import Optax
from .optimistix_solver import Optimistix
from .scoring import FisherScoring

__all__ = [
    "DECREMENT_TOL",
    "RESULTS",
    "AbstractFitSolver",
    "FisherScoring",
    "Linearised",
    "Optax",
    "Optimistix",
    "Run",
    "as_solver",
    "levenberg_marquardt",
    "linearise",
    "newton_decrement",
    "optimise",
    "whitened_gradient",
    "whitener",
]


def as_solver(method) -> AbstractFitSolver:
    """``method`` as a fit solver: a solver of this module as it is, an optimistix solver in
    :class:`Optimistix`, an optax transformation in :class:`Optax`."""
    if isinstance(method, AbstractFitSolver):
        return method
    if isinstance(method, (optx.AbstractLeastSquaresSolver, optx.AbstractMinimiser)):
        return Optimistix(method)
    if isinstance(method, optax.GradientTransformation):
        return Optax(method)
    raise TypeError(
        f"method {method!r}: expected FisherScoring(), an optimistix least-squares solver "
        "or minimiser, or an optax gradient transformation"
    )


def levenberg_marquardt(tol: float = 1e-3) -> Optimistix:
    """Levenberg-Marquardt on the residuals: steps below ``tol`` standard errors end it."""
    return Optimistix(optx.LevenbergMarquardt(rtol=0.0, atol=tol))


def optimise(objective, method, U0, *, maxiter: int, progress=None, label: str = "") -> Run:
    """Minimise the batch ``objective`` (a leading axis R on its arrays) from each row of ``U0``
    (R, p) with ``method`` (:func:`as_solver`); ``progress(label, iterations, value)`` after
    every step."""
    solver = as_solver(method)
    U0 = np.asarray(U0, dtype=float)
    run = _run(objective, solver, U0, maxiter, progress, label)
    for _ in range(solver.rewhiten_rounds):
        again = (run.status != RESULTS.nonfinite) & (
            newton_decrement(objective, run.u) > DECREMENT_TOL
        )
        if not again.any():
            break
        more = _run(objective, solver, run.u, maxiter, progress, label)
        run = Run(
            np.where(again[:, None], more.u, run.u),
            run.iterations + np.where(again, more.iterations, 0),
            np.where(again, more.status, run.status),
            [h + m if a else h for h, m, a in zip(run.history, more.history, again)],
        )
    return run


def _run(objective, solver: AbstractFitSolver, U0, max_steps, progress, label) -> Run:
    state = solver.init(objective, U0, max_steps)
    while not solver.terminate(objective, state):
        state = solver.step(objective, state)
        if progress is not None:
            progress(label, *solver.progress(state))
    return solver.postprocess(objective, state)
