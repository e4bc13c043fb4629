"""Fisher scoring: Levenberg-Marquardt steps whitened by the expected information."""

from __future__ import annotations

import dataclasses
from typing import final

import numpy as np

from .base import ACTIVE, RESULTS, AbstractFitSolver, Run, evaluate, whitened_gradient


@dataclasses.dataclass(frozen=True)
class _ScoringState:
    u: np.ndarray
    value: np.ndarray
    grad: np.ndarray
    info: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    mu: np.ndarray
    history: list
    steps: int
    max_steps: int


@final
class FisherScoring(AbstractFitSolver):
    """Levenberg-Marquardt steps ``dv = -g_v / (1 + mu)`` in coordinates whitened by the
    objective's information at the current point (Fisher scoring).

    A step is kept where the objective falls; ``mu`` shrinks tenfold after a success and grows
    tenfold after a failure.  Converged when the Newton decrement ``sqrt(g' F^-1 g)`` (the
    distance to the optimum in standard errors) is below ``tol``; stationary when ``mu`` grows
    past 1e6 without progress.
    """

    tol: float = 1e-3
    name = "fisher-scoring"
    rewhiten_rounds = 0

    def init(self, objective, U0, max_steps):
        value, grad, info, ok = evaluate(objective, U0)
        R = U0.shape[0]
        return _ScoringState(
            U0.copy(),
            np.where(ok, value, np.inf),
            grad,
            info,
            np.where(ok, ACTIVE, RESULTS.nonfinite),
            np.zeros(R, dtype=int),
            np.full(R, 1e-3),
            [[] for _ in range(R)],
            0,
            max_steps,
        )

    def _settled(self, s: _ScoringState):
        """The statuses at the current points, and the whitened steps of the active problems."""
        active = s.status == ACTIVE
        L, g_v = whitened_gradient(
            np.where(active[:, None, None], s.info, np.eye(s.u.shape[1])),
            np.where(active[:, None], s.grad, 0.0),
        )
        decrement = np.linalg.norm(g_v, axis=1)
        status = np.where(active & (decrement < self.tol), RESULTS.successful, s.status)
        capped = (status == ACTIVE) & (s.iterations >= s.max_steps)
        status = np.where(capped, RESULTS.max_steps_reached, status)
        stalled = (status == ACTIVE) & (s.mu > 1e6)
        status = np.where(
            stalled,
            np.where(decrement < 10 * self.tol, RESULTS.stationary, RESULTS.max_steps_reached),
            status,
        )
        return status, L, g_v

    def step(self, objective, s):
        status, L, g_v = self._settled(s)
        active = status == ACTIVE
        trial = s.u - np.einsum("rpq,rq->rp", L, g_v / (1.0 + s.mu)[:, None])
        trial = np.where(active[:, None], trial, s.u)
        t_value, t_grad, t_info, t_ok = evaluate(objective, trial)
        better = active & t_ok & np.isfinite(t_value) & (t_value <= s.value)
        value = np.where(better, t_value, s.value)
        for r in np.flatnonzero(better):
            s.history[r].append(float(value[r]))
        mu = np.where(better, np.maximum(s.mu / 10, 1e-6), np.where(active, s.mu * 10, s.mu))
        return dataclasses.replace(
            s,
            u=np.where(better[:, None], trial, s.u),
            value=value,
            grad=np.where(better[:, None], t_grad, s.grad),
            info=np.where(better[:, None, None], t_info, s.info),
            status=status,
            iterations=s.iterations + better,
            mu=mu,
            steps=s.steps + 1,
        )

    def terminate(self, objective, s):
        return s.steps >= 4 * s.max_steps or not (self._settled(s)[0] == ACTIVE).any()

    def postprocess(self, objective, s):
        status = s.status if s.steps >= 4 * s.max_steps else self._settled(s)[0]
        return Run(
            s.u,
            s.iterations,
            np.where(status == ACTIVE, RESULTS.max_steps_reached, status),
            s.history,
        )

    def progress(self, s):
        return int(s.iterations.max()), float(np.min(s.value))

    def loosened(self, tol):
        return FisherScoring(max(self.tol, tol))
