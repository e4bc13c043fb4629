"""Any optimistix least-squares solver or minimiser as a fit solver."""

from __future__ import annotations

import dataclasses
from typing import Any, final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..objective import AbstractLeastSquaresObjective
from .base import RESULTS, AbstractFitSolver, Run, linearise, whitener


@dataclasses.dataclass(frozen=True)
class _OptimistixState:
    V: Any
    state: Any
    args: tuple
    n_eff: np.ndarray
    done: np.ndarray
    success: np.ndarray
    accepted: np.ndarray
    values: np.ndarray
    history: list
    steps: int
    max_steps: int


@final
class Optimistix(AbstractFitSolver):
    """An optimistix least-squares solver (on a least-squares objective's residuals, scaled to
    their RMS at the start so that ``J'J = I`` there) or minimiser (on its value), whitened at
    the start."""

    solver: optx.AbstractLeastSquaresSolver | optx.AbstractMinimiser
    rewhiten_rounds = 3

    def __check_init__(self):
        if not isinstance(self.solver, (optx.AbstractLeastSquaresSolver, optx.AbstractMinimiser)):
            raise TypeError(
                f"{self.solver!r}: expected an optimistix least-squares solver or minimiser"
            )

    @property
    def name(self) -> str:
        names = {
            optx.LevenbergMarquardt: "levenberg-marquardt",
            optx.GaussNewton: "gauss-newton",
            optx.LBFGS: "lbfgs",
            optx.BFGS: "bfgs",
        }
        return names.get(type(self.solver), type(self.solver).__name__)

    @property
    def least_squares(self) -> bool:
        return isinstance(self.solver, optx.AbstractLeastSquaresSolver)

    def init(self, objective, U0, max_steps):
        if self.least_squares and not isinstance(objective, AbstractLeastSquaresObjective):
            raise TypeError(
                f"{self.name} is a least-squares solver; the {objective.name} objective "
                "is not a sum of squares: use FisherScoring() or an optimistix minimiser "
                "such as optx.LBFGS"
            )
        R = U0.shape[0]
        U0 = jnp.asarray(U0)
        L = jnp.asarray(whitener(np.asarray(linearise(objective, U0).information)))
        scale = jnp.sqrt(_mean_square(objective, U0)) if self.least_squares else jnp.ones(R)
        args = (objective, U0, L, scale)
        V = jnp.zeros_like(U0)
        state = _optx_init(self.solver, self._fn, V, args, self._options)
        n_eff = (
            np.asarray(eqx.filter_vmap(lambda obj: obj.n_eff())(objective))
            if self.least_squares
            else np.ones(R)
        )
        return _OptimistixState(
            V,
            state,
            args,
            n_eff,
            np.zeros(R, bool),
            np.zeros(R, bool),
            np.zeros(R, int),
            np.full(R, np.inf),
            [[] for _ in range(R)],
            0,
            max_steps,
        )

    @property
    def _fn(self):
        return _least_squares_fn if self.least_squares else _value_fn

    @property
    def _options(self) -> dict:
        return {"jac": "fwd"} if self.least_squares else {"autodiff_mode": "fwd"}

    def step(self, objective, s):
        V, state, done, success, loss = _optx_step(
            self.solver, self._fn, s.V, s.args, self._options, s.state, jnp.asarray(s.done)
        )
        accepted = np.asarray(state.num_accepted_steps)
        values = np.asarray(loss)
        if self.least_squares:  # back from the residuals' half sum of squares to the NLL
            n = s.n_eff
            values = 0.5 * n * np.log(2 * values * np.asarray(s.args[3]) ** 2 / n)
        for r in np.flatnonzero((accepted > s.accepted) & (s.accepted > 0)):
            s.history[r].append(float(values[r]))
        return dataclasses.replace(
            s,
            V=V,
            state=state,
            done=np.asarray(done),
            success=np.asarray(success),
            accepted=accepted,
            values=values,
            steps=s.steps + 1,
        )

    def terminate(self, objective, s):
        return bool(s.done.all()) or s.steps > s.max_steps  # the first step evaluates the start

    def postprocess(self, objective, s):
        status = np.where(
            ~s.done,
            RESULTS.max_steps_reached,
            np.where(s.success, RESULTS.successful, RESULTS.nonfinite),
        )
        _, U0, L, _ = s.args
        U = np.asarray(U0 + jnp.einsum("rpq,rq->rp", L, s.V))
        return Run(U, np.maximum(s.accepted - 1, 0), status, s.history)

    def progress(self, s):
        return int(max(s.accepted.max() - 1, 0)), float(np.min(s.values))

    def loosened(self, tol):
        # every optimistix solver declares atol (optx.AbstractIterativeSolver)
        return Optimistix(eqx.tree_at(lambda m: m.atol, self.solver, max(self.solver.atol, tol)))


def _least_squares_fn(v, args):
    objective, u0, L, scale = args
    return objective.least_squares(u0 + L @ v) / scale, None


def _value_fn(v, args):
    objective, u0, L, _ = args
    return objective.value(u0 + L @ v), None


@eqx.filter_jit
def _mean_square(objective, U):
    return eqx.filter_vmap(lambda obj, u: jnp.sum(obj.least_squares(u) ** 2) / obj.n_eff())(
        objective, U
    )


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
