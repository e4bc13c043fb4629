"""The optimisation loop: optax L-BFGS (zoom line search) under ``jit``, in chunks.

:func:`minimize` runs ``chunk`` iterations at a time inside one compiled ``lax.while_loop``
(vmappable across recordings), updating a progress bar between chunks.  It stops when the
gradient in the preconditioned coordinates falls below ``gtol`` (with the Fisher-information
preconditioning of :mod:`fit.api` that means a step far below one standard error), when the
objective stops changing, at ``maxiter``, or at a non-finite value.  Nothing is random here:
the same start gives the same result.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import numpy as np
import jax
import jax.numpy as jnp
import optax
import optax.tree_utils as otu
from jaxtyping import Array, Float, Int


class RunState(NamedTuple):
    """State of a run: point, optimiser state, last value, gradient norm, counters, history."""

    v: Float[Array, "p"]
    opt_state: optax.OptState
    value: Float[Array, ""]
    grad_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    stalled: Int[Array, ""]
    history: Float[Array, "maxiter"]


class OptimizeResult(NamedTuple):
    v: Float[Array, "p"]
    value: Float[Array, ""]
    grad_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    status: Int[Array, ""]
    history: Float[Array, "maxiter"]


STATUS = ("converged", "converged (objective stationary)",
          "iteration cap reached", "non-finite objective or gradient")


def optimizer(memory: int = 10) -> optax.GradientTransformationExtraArgs:
    return optax.lbfgs(memory_size=memory,
                       linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=30))


def _done(trace: RunState, maxiter, gtol):
    finite = jnp.isfinite(trace.value) & jnp.isfinite(trace.grad_norm)
    return (trace.grad_norm < gtol) | (trace.stalled >= 3) | (trace.iterations >= maxiter) | ~finite


def status_code(trace: RunState, gtol, maxiter):
    finite = jnp.isfinite(trace.value) & jnp.isfinite(trace.grad_norm)
    return jnp.where(~finite, 3, jnp.where(trace.grad_norm < gtol, 0,
                     jnp.where(trace.stalled >= 3, 1, 2)))


def init(fun, v0, maxiter: int) -> RunState:
    value, grad = jax.value_and_grad(fun)(v0)
    opt_state = optimizer().init(v0)
    return RunState(v0, opt_state, value, otu.tree_norm(grad), jnp.asarray(0), jnp.asarray(0),
                 jnp.full((maxiter,), jnp.nan))


def advance(fun, trace: RunState, steps, maxiter, gtol, ftol) -> RunState:
    """Up to ``steps`` more L-BFGS iterations (stops early when done)."""
    opt = optimizer()
    value_and_grad = optax.value_and_grad_from_state(fun)
    stop = trace.iterations + steps

    def body(tr: RunState) -> RunState:
        value, grad = value_and_grad(tr.v, state=tr.opt_state)
        updates, opt_state = opt.update(grad, tr.opt_state, tr.v, value=value, grad=grad, value_fn=fun)
        v = optax.apply_updates(tr.v, updates)
        new_value = otu.tree_get(opt_state, "value")
        new_grad = otu.tree_get(opt_state, "grad")
        small = jnp.abs(new_value - value) <= ftol * (1.0 + jnp.abs(value))
        return RunState(v, opt_state, new_value, otu.tree_norm(new_grad), tr.iterations + 1,
                     jnp.where(small, tr.stalled + 1, 0), tr.history.at[tr.iterations].set(new_value))

    def cond(tr: RunState):
        return (tr.iterations < stop) & ~_done(tr, maxiter, gtol)

    return jax.lax.while_loop(cond, body, trace)


@eqx.filter_jit
def _init(fun, v0, data, maxiter, batched):
    one = lambda v, d: init(lambda x: fun(x, d), v, maxiter)  # noqa: E731
    return jax.vmap(one)(v0, data) if batched else one(v0, data)


@eqx.filter_jit
def _advance(fun, trace, data, chunk, maxiter, gtol, ftol, batched):
    one = lambda t, d: advance(lambda x: fun(x, d), t, chunk, maxiter, gtol, ftol)  # noqa: E731
    return jax.vmap(one)(trace, data) if batched else one(trace, data)


def minimize(fun, v0, data, *, maxiter: int = 200, gtol: float = 1e-4, ftol: float = 1e-13,
             chunk: int = 5, progress=None, batched: bool = False) -> OptimizeResult:
    """Minimise ``fun(v, data)`` from ``v0``; with ``batched`` both carry a leading batch axis.

    ``fun`` must be a hashable, long-lived callable (it keys the compilation cache).
    ``progress`` is an optional callable ``(iterations_done, best_value)`` called between chunks.
    """
    trace = _init(fun, v0, data, maxiter, batched)
    while not bool(jnp.all(_done(trace, maxiter, gtol))):
        trace = _advance(fun, trace, data, chunk, maxiter, gtol, ftol, batched)
        if progress is not None:
            progress(int(jnp.max(trace.iterations)), float(jnp.nanmin(trace.value)))
    return OptimizeResult(trace.v, trace.value, trace.grad_norm, trace.iterations,
                          status_code(trace, gtol, maxiter), trace.history)


def least_squares_nll(residual_fn, prior_fn=None):
    """``nll(u, data) = n/2 log(SSR/n) - log prior`` whose gradient uses forward-mode Jacobians.

    ``residual_fn(u, data) -> (r (m,), ok)``; ``n`` counts the residuals with non-zero weight
    (samples up to ``data.t_end`` plus any extra residuals beyond the ``len(data.t)`` samples).
    Reverse-mode differentiation (what optax's line search asks for) is answered by
    ``J^T dnll/dr`` with ``J = jacfwd(r)``: p tangents through the solver instead of an
    adjoint pass.  A failed solve gives ``inf``.
    """
    def prior(u):
        return prior_fn(u) if prior_fn is not None else jnp.zeros(())

    def count(r, data):
        return jnp.sum(data.weight * (data.t <= data.t_end)) + (r.shape[0] - data.t.shape[0])

    def value_grad(u, data):
        jac, (r, ok) = jax.jacfwd(lambda x: (lambda ro: (ro[0], ro))(residual_fn(x, data)), has_aux=True)(u)
        n_eff, ssr = count(r, data), jnp.sum(r**2)
        value = 0.5 * n_eff * jnp.log(ssr / n_eff) - prior(u)
        grad = n_eff / ssr * (jac.T @ r) - jax.grad(prior)(u)
        return jnp.where(ok, value, jnp.inf), jnp.where(ok, grad, jnp.nan)

    @jax.custom_vjp
    def nll(u, data):
        r, ok = residual_fn(u, data)
        n_eff = count(r, data)
        return jnp.where(ok, 0.5 * n_eff * jnp.log(jnp.sum(r**2) / n_eff) - prior(u), jnp.inf)

    def fwd(u, data):
        value, grad = value_grad(u, data)
        return value, (grad, data)

    def bwd(saved, g):
        grad, data = saved
        return g * grad, jax.tree.map(jnp.zeros_like, data)

    nll.defvjp(fwd, bwd)
    return nll


def whitener(F, floor: float = 1e-10):
    """``L`` with ``L' F L = I`` (eigenvalues of ``F`` taken in absolute value and floored)."""
    lam, Q = np.linalg.eigh(0.5 * (F + np.swapaxes(F, -1, -2)))
    top = np.max(np.abs(lam), axis=-1, keepdims=True)
    lam = np.maximum(np.abs(lam), floor * top + 1e-300)
    return Q / np.sqrt(lam)[..., None, :]


def fisher_scoring(value_info, u0, *, maxiter: int = 50, tol: float = 1e-3, progress=None, label=""):
    """Levenberg-Marquardt / Fisher scoring for a batch of independent problems.

    ``value_info(u (R, p)) -> (value (R,), grad (R, p), info (R, p, p), ok (R,))`` with ``info``
    the Gauss-Newton or Fisher information (one compiled, vmapped call per iteration).  In
    coordinates whitened by ``info`` the step is ``dv = -g_v / (1 + mu)``; it is kept where the
    objective falls, and ``mu`` shrinks tenfold after a success and grows tenfold after a
    failure.  A problem is converged when its Newton decrement ``|g_v| = sqrt(g' F^-1 g)`` (the
    distance to the optimum in standard errors) is below ``tol``; it is stationary when ``mu``
    grows past 1e6 without progress.  Returns ``(u, iterations, status, history)`` per problem,
    status as :data:`STATUS`.
    """
    u = np.array(u0, dtype=float)
    R = u.shape[0]
    value, grad, info, ok = (np.asarray(x) for x in value_info(u))
    value = np.where(ok, value, np.inf)
    status = np.where(ok, -1, 3)
    iterations = np.zeros(R, dtype=int)
    mu = np.full(R, 1e-3)
    history = [[] for _ in range(R)]
    for _ in range(maxiter * 4):
        active = status < 0
        L = whitener(np.where(active[:, None, None], info, np.eye(u.shape[1])))
        g_v = np.einsum("rpq,rp->rq", L, np.where(active[:, None], grad, 0.0))
        decrement = np.linalg.norm(g_v, axis=1)
        status = np.where(active & (decrement < tol), 0, status)
        status = np.where((status < 0) & (iterations >= maxiter), 2, status)
        status = np.where((status < 0) & (mu > 1e6), np.where(decrement < 10 * tol, 1, 2), status)
        active = status < 0
        if not active.any():
            break
        trial = u - np.einsum("rpq,rq->rp", L, g_v / (1.0 + mu)[:, None])
        trial = np.where(active[:, None], trial, u)
        t_value, t_grad, t_info, t_ok = (np.asarray(x) for x in value_info(trial))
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
    status = np.where(status < 0, 2, status)
    return u, iterations, status, history
