"""Standard errors, correlations and identifiability from the Fisher information.

``F`` is the Gauss-Newton information ``J' J / sigma^2`` (release fits) or the Hessian of the
negative log-likelihood (Laplace, stochastic fits), in the unconstrained coordinates ``u``
(log values for positive groups), plus the curvature of any priors.  The covariance of ``u``
is ``F^-1``; values get their standard errors by the delta method, ``se(v) = |dv/du| se(u)``
(for a log-scaled group that is ``v se(log v)``).  The eigen-decomposition of ``F`` says which
combinations of groups the data determine: a direction with eigenvalue lambda is known to
``1/sqrt(lambda)`` in log units.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

UNDETERMINED = 1e-10
"""Eigenvalues below this fraction of the largest count as undetermined directions."""


def summarise(space, u, F, grad, p: int, names) -> dict:
    """Estimates, standard errors, correlation, identifiability and the Newton decrement."""
    u = np.asarray(u, dtype=float)
    F = 0.5 * (np.asarray(F) + np.asarray(F).T)
    lam, Q = np.linalg.eigh(F)
    top = max(np.max(np.abs(lam)), 1e-300)
    determined = lam > UNDETERMINED * top
    inv_lam = np.where(determined, 1.0 / np.where(determined, lam, 1.0), np.inf)
    cov = (Q * np.where(determined, inv_lam, 0.0)) @ Q.T
    se_u = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    # directions not determined make every group they touch undetermined
    touched = (
        np.any((np.abs(Q[:, ~determined]) > 1e-3), axis=1)
        if np.any(~determined)
        else np.zeros(len(u), bool)
    )
    se_u = np.where(touched, np.inf, se_u)
    v = np.asarray(space.to_values(jnp.asarray(u[:p])))
    dv = np.asarray(jax.jacfwd(space.to_values)(jnp.asarray(u[:p]))).diagonal()
    deriv = np.concatenate([dv, np.ones(len(u) - p)])
    values = np.concatenate([v, u[p:]])
    with np.errstate(invalid="ignore", divide="ignore"):  # inf dv/du * 0: NaN, not a warning
        se_v = np.where(np.isinf(se_u), np.inf, np.abs(deriv) * np.where(np.isinf(se_u), 0.0, se_u))
        corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    corr = np.where(np.outer(touched, touched) | ~np.isfinite(corr), np.nan, corr)
    g = np.asarray(grad, dtype=float)
    step = Q.T @ g
    decrement = float(np.sqrt(np.sum(step**2 * np.where(determined, inv_lam, 0.0))))
    order = np.argsort(lam)
    ident = [
        {
            "eigenvalue": float(lam[i]),
            "sd_log_units": float(1 / np.sqrt(lam[i])) if determined[i] else None,
            "direction": {names[j]: float(Q[j, i]) for j in range(len(u))},
            "determined": bool(determined[i]),
        }
        for i in order
    ]
    return {
        "estimates": {n: float(x) for n, x in zip(names, values)},
        "std_errors": {n: float(x) for n, x in zip(names, se_v)},
        "correlation": [[None if not np.isfinite(c) else float(c) for c in row] for row in corr],
        "covariance_internal": [[float(c) for c in row] for row in cov],
        "identifiability": ident,
        "newton_decrement": decrement,
        "internal": u.tolist(),
    }
