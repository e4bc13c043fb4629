"""Trajectory fits (objective 3a) of one release or perturbation trace, and the model choice.

Release fits grow the fitted horizon (2 s, 4 s, ..., all): an oscillation whose frequency is
15 % off is out of phase after a few cycles, and a short horizon keeps the first stages in the
basin of the true minimum.  With ``Auto()`` the quasi-static model fits first; the full model,
simulated at its estimate, must agree with it to ``residual_fraction`` of the residual SD, or
the full model refits from there (``docs/fitting.md``).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from stance_jax.model import Auto, FullModel, QuasiStaticModel

from . import programs
from .result import FitResult, Outcome, fit_result
from .solvers import Linearised, loosened, optimise
from .trajectory import TrajectoryObjective, fit_settings
from .uncertainty import summarise


@dataclasses.dataclass(frozen=True)
class ReleaseProblem:
    """Everything one trajectory fit needs except the model: the objective's pieces, the starts
    ``U0`` (restarts, q), the horizons and the optimiser."""

    trace: object
    space: object
    base: object
    data: object
    segments: int
    U0: np.ndarray
    horizons: list
    method: object
    maxiter: int
    progress: object
    start: dict
    seed: int
    restarts: int
    options: dict

    def objective(self, model, horizon) -> TrajectoryObjective:
        return TrajectoryObjective(self.space, self.base, self.data.up_to(horizon), model, fit_settings(model),
                                   self.segments)


def fit_release(problem: ReleaseProblem, model) -> FitResult:
    """Fit ``problem`` with ``model`` (``FullModel()``, ``QuasiStaticModel()`` or ``Auto()``)."""
    if isinstance(model, FullModel):
        fit = _stages(problem, model, problem.U0, problem.horizons)
        return _result(problem, fit, {"requested": "full", "used": "full", "check_max_abs_diff_rad": None,
                                      "residual_sd_rad": fit["goodness"]["residual_sd_rad"], "threshold_rad": None,
                                      "reason": "full model requested"})
    fraction = model.residual_fraction if isinstance(model, Auto) else Auto().residual_fraction
    full = FullModel(friction=model.friction)
    fit = _stages(problem, QuasiStaticModel(friction=model.friction), problem.U0, problem.horizons)
    diff = _full_model_difference(problem, full, fit)
    sd = fit["goodness"]["residual_sd_rad"]
    check = {"requested": model.name if not isinstance(model, Auto) else "auto", "used": "quasistatic",
             "check_max_abs_diff_rad": diff, "residual_sd_rad": sd, "threshold_rad": fraction * sd}
    within = diff <= fraction * sd
    reason = (f"full-model check at the quasi-static estimate: max |alpha_full - alpha_quasistatic| = {diff:.3g} "
              f"rad {'<=' if within else '>'} {fraction:g} x residual SD {sd:.3g} rad")
    quasistatic = _result(problem, fit, check | {"reason": reason})
    if not quasistatic.converged:
        reason = f"quasi-static fit did not converge ({quasistatic.message})"
    if not isinstance(model, Auto) or (within and quasistatic.converged):
        if not within and quasistatic.converged:
            reason += "; quasi-static model requested, estimates kept"
            warnings.warn(f"{quasistatic.source}: {reason}", stacklevel=4)
        quasistatic.options["model"]["reason"] = reason
        return quasistatic
    if quasistatic.converged:
        fit = _stages(problem, full, [fit["u"]], [problem.horizons[-1]], label="full-model refit")
        reason += "; refitted with the full model from the quasi-static estimate"
    else:
        fit = _stages(problem, full, problem.U0, problem.horizons)
        reason += "; fitted with the full model from the start values"
    summary = {k: getattr(quasistatic, k) for k in ("estimates", "std_errors", "converged", "message", "iterations",
                                                    "objective_value")}
    return _result(problem, fit, check | {"used": "full", "reason": reason, "quasistatic_fit": summary})


def _result(problem: ReleaseProblem, fit: dict, choice: dict) -> FitResult:
    options = problem.options | {"model": choice, "solver": fit["settings"].describe()}
    return fit_result("trajectory", problem.trace, problem.space, fit["stats"], fit["outcome"], fit["goodness"],
                      fit["curves"], seed=problem.seed, restarts=problem.restarts, start=problem.start,
                      options=options)


def _batch(objective):
    return jax.tree.map(lambda x: x[None], objective)


def _stages(problem: ReleaseProblem, model, U0, horizons, label="start") -> dict:
    """Optimise with ``model`` from each start in ``U0`` over the growing ``horizons``; the best
    run's estimates, uncertainty, goodness and curves."""
    runs = []
    for k, u in enumerate(U0):
        history, iterations, status = [], 0, 0
        for stage, horizon in enumerate(horizons):
            method = problem.method if stage == len(horizons) - 1 else loosened(problem.method, 0.1)
            run = optimise(_batch(problem.objective(model, horizon)), method, np.asarray(u)[None],
                           maxiter=problem.maxiter, progress=problem.progress,
                           label=f"{label} {k + 1}/{len(U0)}, {model.name} model, horizon {horizon:.1f} s")
            u, status = run.u[0], int(run.status[0])
            iterations += int(run.iterations[0])
            history.extend(run.history[0])
            if status == 3:
                break
        runs.append((u, iterations, status, history))
    objective = problem.objective(model, horizons[-1])
    evaluated = [Linearised(*_linearise(objective, jnp.asarray(u))) for u, *_ in runs]
    values = [float(e.value) if bool(e.ok) and s != 3 else math.inf for e, (_, _, s, _) in zip(evaluated, runs)]
    best = int(np.argmin(values))
    u, iterations, status, history = runs[best]
    lin = evaluated[best]
    status = status if bool(lin.ok) else 3
    r, J = np.asarray(lin.residuals), np.asarray(lin.jacobian)
    p = len(problem.space)
    sigma2 = float(np.sum(r**2)) / max(r.shape[0] - len(u), 1)
    prior_grad, prior_hessian = map(np.asarray, _prior_terms(objective, jnp.asarray(u)))
    with np.errstate(invalid="ignore", over="ignore"):  # a failed solve: non-finite r, J, status 3 says so
        F = J.T @ J / sigma2 + prior_hessian
        grad = J.T @ r / sigma2 + prior_grad
    names = list(problem.space.names) + [f"segment{k}_{q}" for k in range(1, problem.segments)
                                         for q in ("alpha", "alpha_dot")]
    t, y = np.asarray(problem.data.t), np.asarray(problem.data.y)
    model_rad = y + _sample_residuals(r, len(t), problem.segments)
    resid = model_rad - y
    goodness = {"rmse_rad": float(np.sqrt(np.mean(resid**2))),
                "r2": float(1 - np.sum(resid**2) / np.sum((y - y.mean()) ** 2)),
                "residual_sd_rad": math.sqrt(sigma2)}
    return {"u": np.asarray(u), "stats": summarise(problem.space, u, F, grad, p, names), "goodness": goodness,
            "outcome": Outcome(values, best, iterations, status, history), "settings": objective.settings,
            "curves": {"time_s": t.tolist(), "measured_rad": y.tolist(), "model_rad": model_rad.tolist()}}


def _full_model_difference(problem: ReleaseProblem, full, fit) -> float:
    """max |alpha_full - alpha_quasistatic| over the trace at the quasi-static estimate (rad)."""
    objective = problem.objective(full, problem.horizons[-1])
    r, ok = _residuals(objective, jnp.asarray(fit["u"]))
    if not bool(ok):
        return math.inf
    alpha_full = np.asarray(problem.data.y) + _sample_residuals(np.asarray(r), problem.data.t.shape[0],
                                                                problem.segments)
    return float(np.max(np.abs(alpha_full - np.asarray(fit["curves"]["model_rad"]))))


@programs.compiled
def _linearise(objective, u):
    return Linearised.fields_of(objective.linearise(u))


@programs.compiled
def _residuals(objective, u):
    return objective.residuals(u)


@programs.compiled
def _prior_terms(objective, u):
    """Gradient and Hessian of the negative log prior at ``u``."""
    return jax.grad(objective.neg_log_prior)(u), jax.hessian(objective.neg_log_prior)(u)


def _sample_residuals(r, n, segments):
    """Residuals of the samples in sample order (dropping multiple shooting's continuity defects)."""
    length = (n - 1) // segments
    body = r[: segments * length + 1]
    return np.pad(body, (0, n - len(body)))
