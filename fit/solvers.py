"""Fit methods as solver objects, and the one loop that drives them.

A fit's ``method`` is a solver *value*, as in optimistix:

* an ``optimistix.AbstractLeastSquaresSolver`` (``optx.LevenbergMarquardt``, the default of
  trajectory fits, or ``optx.GaussNewton``) minimises the objective's ``residuals``;
* an ``optimistix.AbstractMinimiser`` (``optx.LBFGS``, ``optx.BFGS``) minimises its ``value``;
* :class:`FisherScoring` (the default of stochastic fits) steps with the objective's expected
  ``information``; the stochastic likelihood is not a sum of squares (its innovation variances
  depend on the parameters), and no optimistix solver takes an expected information.

All run in coordinates whitened by the information at the start, ``u = u0 + L v`` with
``L' F(u0) L = I``: one unit of ``v`` is one standard error, so a solver's ``atol`` is a step
in standard errors.  Every solver runs on a batch of independent problems (restarts or
recordings) under ``vmap``, one compiled ``step`` per iteration, so ``progress`` can report;
a problem that is done stays frozen.  An optimistix solver that stops more than :data:`DECREMENT_TOL`
standard errors from the optimum is restarted there, whitened anew.  Nothing is random: the same start gives
the same result.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import programs

STATUS = ("converged", "converged (objective stationary)",
          "iteration cap reached", "non-finite objective or gradient")
REWHITEN_ROUNDS = 3
"""Restarts of an optimistix solver from its end point (``maxiter`` steps each), whitened anew there, while the
Newton decrement exceeds :data:`DECREMENT_TOL` (a quasi-Newton solver whitened at a distant start can stop
short of the optimum on the closed loop's near-singular information; docs/fitting.md)."""
DECREMENT_TOL = 0.05
"""The convergence test of :func:`fit.result.fit_result`: the optimum within 0.05 standard errors."""


class FisherScoring(eqx.Module):
    """Levenberg-Marquardt steps ``dv = -g_v / (1 + mu)`` in coordinates whitened by the
    objective's information at the current point (Fisher scoring).

    A step is kept where the objective falls; ``mu`` shrinks tenfold after a success and grows
    tenfold after a failure.  Converged when the Newton decrement ``sqrt(g' F^-1 g)`` (the
    distance to the optimum in standard errors) is below ``tol``; stationary when ``mu`` grows
    past 1e6 without progress.
    """

    tol: float = 1e-3


def levenberg_marquardt(tol: float = 1e-3) -> optx.LevenbergMarquardt:
    """The default method of trajectory fits: steps below ``tol`` standard errors end it."""
    return optx.LevenbergMarquardt(rtol=0.0, atol=tol)


def describe(method) -> str:
    """The method's name in reports (``"levenberg-marquardt"``, ``"lbfgs"``, ``"fisher-scoring"``)."""
    names = {FisherScoring: "fisher-scoring", optx.LevenbergMarquardt: "levenberg-marquardt",
             optx.GaussNewton: "gauss-newton", optx.LBFGS: "lbfgs", optx.BFGS: "bfgs"}
    return names.get(type(method), type(method).__name__)


def loosened(method, tol: float):
    """``method`` with its tolerance no tighter than ``tol`` (the early horizons of release fits)."""
    if isinstance(method, FisherScoring):
        return FisherScoring(max(method.tol, tol))
    if hasattr(method, "atol"):
        return eqx.tree_at(lambda m: m.atol, method, max(method.atol, tol))
    return method


class Run(NamedTuple):
    """One batch of optimisations: end points ``u`` (R, p), accepted steps, :data:`STATUS` codes
    and the objective after every accepted step (one list per problem)."""

    u: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    history: list


def whitener(F, floor: float = 1e-10):
    """``L`` with ``L' F L = I`` (eigenvalues of ``F`` taken in absolute value and floored)."""
    lam, Q = np.linalg.eigh(0.5 * (F + np.swapaxes(F, -1, -2)))
    top = np.max(np.abs(lam), axis=-1, keepdims=True)
    lam = np.maximum(np.abs(lam), floor * top + 1e-300)
    return Q / np.sqrt(lam)[..., None, :]


def whitened_gradient(F, g):
    """``(L, L' g)`` for a batch of informations ``F`` (R, p, p) and gradients ``g`` (R, p): the gradient in
    standard errors, whose norm is the Newton decrement ``sqrt(g' F^-1 g)``."""
    L = whitener(F)
    return L, np.einsum("rpq,rp->rq", L, g)


def optimise(objective, method, U0, *, maxiter: int, progress=None, label: str = "") -> Run:
    """Minimise ``objective`` from each row of ``U0`` (R, p) with ``method`` (module docstring).

    ``objective`` is a batch of objectives (their arrays carry a leading axis R, one problem per
    row of ``U0``) with ``linearise(u)``, ``value(u)`` and, for least-squares solvers,
    ``least_squares(u)`` and ``n_eff()``.
    """
    U0 = np.asarray(U0, dtype=float)
    if isinstance(method, FisherScoring):
        return _fisher_scoring(objective, method, U0, maxiter, progress, label)
    least_squares = isinstance(method, optx.AbstractLeastSquaresSolver)
    if least_squares and not hasattr(objective, "least_squares"):
        raise TypeError(f"{describe(method)} is a least-squares solver; the {objective.name} objective is not "
                        "a sum of squares: use FisherScoring() or an optimistix minimiser such as optx.LBFGS")
    if not (least_squares or isinstance(method, optx.AbstractMinimiser)):
        raise TypeError(f"method {method!r}: expected an optimistix least-squares solver or minimiser, or "
                        "FisherScoring()")
    run = _optimistix(objective, method, U0, maxiter, progress, label, least_squares)
    for _ in range(REWHITEN_ROUNDS):
        again = (run.status != 3) & (newton_decrement(objective, run.u) > DECREMENT_TOL)
        if not again.any():
            break
        more = _optimistix(objective, method, run.u, maxiter, progress, label, least_squares)
        run = Run(np.where(again[:, None], more.u, run.u), run.iterations + np.where(again, more.iterations, 0),
                  np.where(again, more.status, run.status),
                  [h + m if a else h for h, m, a in zip(run.history, more.history, again)])
    return run


def newton_decrement(objective, U) -> np.ndarray:
    """``sqrt(g' F^-1 g)`` at each row of ``U`` (the distance to the optimum in standard errors; inf where
    the objective is not finite)."""
    lin = linearise(objective, jnp.asarray(U))
    _, g_v = whitened_gradient(np.asarray(lin.information), np.asarray(lin.grad))
    return np.where(np.asarray(lin.ok), np.linalg.norm(g_v, axis=1), np.inf)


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
        """The fields of ``objective.linearise``'s result as a plain tuple (what an exported program returns)."""
        return tuple(getattr(lin, field) for field in Linearised._fields)


def linearise(objective, U) -> Linearised:
    """The linearisation of each problem of the batch ``objective`` at the rows of ``U`` (one program)."""
    return Linearised(*_linearised(objective, U))


@programs.compiled
def _linearised(objective, U):
    lin = eqx.filter_vmap(lambda obj, u: obj.linearise(u))(objective, U)
    return Linearised.fields_of(lin)


def _information(objective, U):
    return linearise(objective, U).information


def _optimistix(objective, solver, U0, maxiter, progress, label, least_squares):
    R = U0.shape[0]
    L = jnp.asarray(whitener(np.asarray(_information(objective, jnp.asarray(U0)))))
    scale = jnp.ones(R)
    if least_squares:  # residuals in units of their RMS at the start: then J'J = F = I there, as v is whitened
        scale = jnp.sqrt(_mean_square(objective, jnp.asarray(U0)))
    args = (objective, jnp.asarray(U0), L, scale)
    fn, options = (_least_squares_fn, {"jac": "fwd"}) if least_squares else (_value_fn, {"autodiff_mode": "fwd"})
    to_value = _value_from_loss(objective, np.asarray(scale)) if least_squares else (lambda loss: loss)
    V = jnp.zeros_like(args[1])
    state = _optx_init(solver, fn, V, args, options)
    done, accepted, steps = np.zeros(R, bool), np.zeros(R, int), 0
    history = [[] for _ in range(R)]
    while not done.all() and steps <= maxiter:  # the first step only evaluates the start
        V, state, done_now, success, loss = _optx_step(solver, fn, V, args, options, state, jnp.asarray(done))
        steps += 1
        done, now = np.asarray(done_now), np.asarray(state.num_accepted_steps)
        values = to_value(np.asarray(loss))
        for r in np.flatnonzero((now > accepted) & (accepted > 0)):
            history[r].append(float(values[r]))
        accepted = now
        if progress is not None:
            progress(label, int(max(accepted.max() - 1, 0)), float(np.min(values)))
    status = np.where(~done, 2, np.where(np.asarray(success), 0, 3))
    U = np.asarray(args[1] + jnp.einsum("rpq,rq->rp", L, V))
    return Run(U, np.maximum(accepted - 1, 0), status, history)


def _least_squares_fn(v, args):
    objective, u0, L, scale = args
    return objective.least_squares(u0 + L @ v) / scale, None


def _value_fn(v, args):
    objective, u0, L, _ = args
    return objective.value(u0 + L @ v), None


@eqx.filter_jit
def _mean_square(objective, U):
    return eqx.filter_vmap(lambda obj, u: jnp.sum(obj.least_squares(u) ** 2) / obj.n_eff())(objective, U)


def _value_from_loss(objective, scale):
    n = np.asarray(eqx.filter_vmap(lambda obj: obj.n_eff())(objective))
    return lambda loss: 0.5 * n * np.log(2 * loss * scale**2 / n)


@eqx.filter_jit
def _optx_init(solver, fn, V, args, options):
    def one(v, a):
        f_struct, aux_struct = jax.eval_shape(lambda: fn(v, a))
        return solver.init(fn, v, a, options, f_struct, aux_struct, frozenset())
    return eqx.filter_vmap(one)(V, args)


@eqx.filter_jit
def _optx_step(solver, fn, V, args, options, state, done):
    def one(v, a, s, d):
        v_new, s_new, _ = solver.step(fn, v, a, options, s, frozenset())
        stop, result = solver.terminate(fn, v_new, a, options, s_new, frozenset())
        new, static = eqx.partition((v_new, s_new), eqx.is_array)
        old = eqx.filter((v, s), eqx.is_array)
        v_new, s_new = eqx.combine(jax.tree.map(lambda n, o: jnp.where(d, o, n), new, old), static)
        return v_new, s_new, d | stop, result == optx.RESULTS.successful, s_new.f_info.as_min()
    return eqx.filter_vmap(one)(V, args, state, done)


def _fisher_scoring(objective, method, U0, maxiter, progress, label):
    def evaluate(U):
        lin = linearise(objective, jnp.asarray(U))
        return tuple(np.asarray(x) for x in (lin.value, lin.grad, lin.information, lin.ok))

    u = U0.copy()
    R = u.shape[0]
    value, grad, info, ok = evaluate(u)
    value = np.where(ok, value, np.inf)
    status = np.where(ok, -1, 3)
    iterations = np.zeros(R, dtype=int)
    mu = np.full(R, 1e-3)
    history = [[] for _ in range(R)]
    for _ in range(maxiter * 4):
        active = status < 0
        L, g_v = whitened_gradient(np.where(active[:, None, None], info, np.eye(u.shape[1])),
                                   np.where(active[:, None], grad, 0.0))
        decrement = np.linalg.norm(g_v, axis=1)
        status = np.where(active & (decrement < method.tol), 0, status)
        status = np.where((status < 0) & (iterations >= maxiter), 2, status)
        status = np.where((status < 0) & (mu > 1e6), np.where(decrement < 10 * method.tol, 1, 2), status)
        active = status < 0
        if not active.any():
            break
        trial = u - np.einsum("rpq,rq->rp", L, g_v / (1.0 + mu)[:, None])
        trial = np.where(active[:, None], trial, u)
        t_value, t_grad, t_info, t_ok = evaluate(trial)
        better = active & t_ok & np.isfinite(t_value) & (t_value <= value)
        u = np.where(better[:, None], trial, u)
        value = np.where(better, t_value, value)
        grad = np.where(better[:, None], t_grad, grad)
        info = np.where(better[:, None, None], t_info, info)
        mu = np.where(better, np.maximum(mu / 10, 1e-6), np.where(active, mu * 10, mu))
        iterations = iterations + better
        for r in np.flatnonzero(better):
            history[r].append(float(value[r]))
        if progress is not None:
            progress(label, int(iterations.max()), float(np.min(value)))
    return Run(u, iterations, np.where(status < 0, 2, status), history)
