"""What a trajectory fit (objective 3a) of a release or perturbation trace reports, and the
full-model check of a quasi-static estimate.

Standard errors come from the Gauss-Newton information ``J' J / sigma^2`` with the residual
variance ``sigma^2 = SSR / (m - q)`` (plus the curvature of any priors); goodness of fit is the
RMSE, R^2 and residual SD of the samples.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import programs
from .objective import Report
from .uncertainty import summarise


def release_report(objective, u, lin) -> Report:
    """The report of a :class:`~fit.trajectory.TrajectoryObjective` at the estimate ``u``."""
    space = objective.space
    r, J = np.asarray(lin.residuals), np.asarray(lin.jacobian)
    sigma2 = float(np.sum(r**2)) / max(r.shape[0] - len(u), 1)
    prior_grad, prior_hessian = map(np.asarray, _prior_terms(objective, jnp.asarray(u)))
    with np.errstate(
        invalid="ignore", over="ignore"
    ):  # a failed solve: non-finite r, J, the status says so
        F = J.T @ J / sigma2 + prior_hessian
        grad = J.T @ r / sigma2 + prior_grad
    names = list(space.names) + objective.segment_names()
    t, y = np.asarray(objective.data.t), np.asarray(objective.data.y)
    model_rad = y + sample_residuals(r, len(t), objective.segments)
    resid = model_rad - y
    sd = math.sqrt(sigma2)
    goodness = {
        "rmse_rad": float(np.sqrt(np.mean(resid**2))),
        "r2": float(1 - np.sum(resid**2) / np.sum((y - y.mean()) ** 2)),
        "residual_sd_rad": sd,
    }
    initial = (
        "tendon balance at "
        + ("fitted alpha0" if "alpha0" in space.names else "first sample")
        + (", fitted alpha_dot0" if "alpha_dot0" in space.names else ", at rest")
    )
    name = objective.model.name
    options = {
        "segments": objective.segments,
        "horizons_s": list(objective.horizons or (float(t[-1]),)),
        "initial_condition": initial,
        "model": {
            "requested": name,
            "used": name,
            "check_max_abs_diff_rad": None,
            "residual_sd_rad": sd,
            "threshold_rad": None,
            "reason": f"{name} model requested",
        },
        "solver": objective.settings.describe(),
    }
    curves = {"time_s": t.tolist(), "measured_rad": y.tolist(), "model_rad": model_rad.tolist()}
    return Report(summarise(space, u, F, grad, len(space), names), goodness, curves, options, {})


def model_angle(objective, u) -> np.ndarray | None:
    """The model's angle at the samples of ``objective`` at ``u`` (None where the solve fails)."""
    r, ok = _residuals(objective, jnp.asarray(u))
    if not bool(ok):
        return None
    return np.asarray(objective.data.y) + sample_residuals(
        np.asarray(r), objective.data.t.shape[0], objective.segments
    )


@programs.compiled
def _residuals(objective, u):
    return objective.residuals(u)


@programs.compiled
def _prior_terms(objective, u):
    """Gradient and Hessian of the negative log prior at ``u``."""
    return jax.grad(objective.neg_log_prior)(u), jax.hessian(objective.neg_log_prior)(u)


def sample_residuals(r, n, segments):
    """Residuals of the samples in sample order (dropping multiple shooting's continuity
    defects)."""
    length = (n - 1) // segments
    body = r[: segments * length + 1]
    return np.pad(body, (0, n - len(body)))
