"""Any optax gradient transformation as a fit solver."""

from __future__ import annotations

import dataclasses
from typing import Any, final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .base import ACTIVE, RESULTS, AbstractFitSolver, Run, evaluate, whitened_gradient


@dataclasses.dataclass(frozen=True)
class _OptaxState:
    u: np.ndarray
    opt_state: Any
    value: np.ndarray
    grad: np.ndarray
    info: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    history: list
    max_steps: int


@final
class Optax(AbstractFitSolver):
    """An optax gradient transformation (e.g. ``optax.sgd(0.5)``, ``optax.adam(0.1)``) on the
    gradient in coordinates whitened by the information at the current point, ``u = u_k + L_k v``
    with ``L_k' F(u_k) L_k = I`` (a natural-gradient step: ``optax.sgd(1.0)`` is an undamped
    Fisher-scoring step, and a learning rate is a step in standard errors).  Converged when the
    Newton decrement is below ``tol``; a step to a non-finite objective ends the problem."""

    optimiser: optax.GradientTransformation
    tol: float = 1e-3
    name = "optax"
    rewhiten_rounds = 0

    def init(self, objective, U0, max_steps):
        value, grad, info, ok = evaluate(objective, U0)
        V = jnp.zeros_like(jnp.asarray(U0))
        return _OptaxState(
            U0.copy(),
            jax.vmap(self.optimiser.init)(V),
            np.where(ok, value, np.inf),
            grad,
            info,
            np.where(ok, ACTIVE, RESULTS.nonfinite),
            np.zeros(U0.shape[0], int),
            [[] for _ in range(U0.shape[0])],
            max_steps,
        )

    def _settled(self, s: _OptaxState) -> np.ndarray:
        active = s.status == ACTIVE
        _, g_v = whitened_gradient(
            np.where(active[:, None, None], s.info, np.eye(s.u.shape[1])),
            np.where(active[:, None], s.grad, 0.0),
        )
        converged = active & (np.linalg.norm(g_v, axis=1) < self.tol)
        status = np.where(converged, RESULTS.successful, s.status)
        return np.where(
            (status == ACTIVE) & (s.iterations >= s.max_steps), RESULTS.max_steps_reached, status
        )

    def step(self, objective, s):
        status = self._settled(s)
        active = status == ACTIVE
        L, g_v = whitened_gradient(
            np.where(active[:, None, None], s.info, np.eye(s.u.shape[1])),
            np.where(active[:, None], s.grad, 0.0),
        )
        V, opt_state = _optax_update(self.optimiser, jnp.asarray(g_v), s.opt_state)
        trial = s.u + np.einsum("rpq,rq->rp", L, np.asarray(V))
        value, grad, info, ok = evaluate(objective, np.where(active[:, None], trial, s.u))
        moved = active & ok & np.isfinite(value)
        status = np.where(active & ~moved, RESULTS.nonfinite, status)
        for r in np.flatnonzero(moved):
            s.history[r].append(float(value[r]))

        def keep(new, old):
            shape = (-1,) + (1,) * (jnp.ndim(new) - 1)
            return jnp.where(jnp.asarray(moved).reshape(shape), new, old)

        return dataclasses.replace(
            s,
            u=np.where(moved[:, None], trial, s.u),
            opt_state=jax.tree.map(keep, opt_state, s.opt_state),
            value=np.where(moved, value, s.value),
            grad=np.where(moved[:, None], grad, s.grad),
            info=np.where(moved[:, None, None], info, s.info),
            status=status,
            iterations=s.iterations + moved,
        )

    def terminate(self, objective, s):
        return not (self._settled(s) == ACTIVE).any()

    def postprocess(self, objective, s):
        return Run(s.u, s.iterations, self._settled(s), s.history)

    def progress(self, s):
        return int(s.iterations.max()), float(np.min(s.value))

    def loosened(self, tol):
        return Optax(self.optimiser, max(self.tol, tol))


@eqx.filter_jit
def _optax_update(optimiser, G, opt_state):
    """The optimiser's steps ``v`` from the whitened gradients ``G`` (one row a problem)."""

    def one(g, s):
        updates, s = optimiser.update(g, s, jnp.zeros_like(g))
        return updates, s

    return jax.vmap(one)(G, opt_state)
