"""Test oracle of the stochastic fits: noise-driven sway sampled exactly from the full
linearisation.

The fits' likelihood (``fit.stochastic``) uses a 2-mode truncation of the linearisation
(3.18)-(3.19); this oracle keeps all 18 states, so a fit of its traces tests the truncation too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from stance_jax.analysis.linear import state_space


def simulate_noise_driven(params, noise, meas, dt, n, key, *, substeps: int = 12):
    """A synthetic noise-driven trace from the *full* 18-state linearisation (test oracle).

    Exact sampling of the full model: ``Ad = expm(A dt)`` and the noise covariance by 2^substeps
    doublings ``Q(2h) = Q(h) + e^{Ah} Q(h) e^{A'h}`` from a second-order start at
    ``h = dt / 2^substeps``; no modal truncation.  Starts from rest at the upright equilibrium
    and discards a burn-in of 20 s (so use a stable parameter set).
    """
    ss = state_space(params, jnp.zeros(18))
    A, Bq = ss.A, ss.B * noise
    h = dt / 2**substeps
    Qc = Bq @ Bq.T
    Q = (
        h * Qc
        + 0.5 * h**2 * (A @ Qc + Qc @ A.T)
        + h**3 / 6 * (A @ A @ Qc + 2 * A @ Qc @ A.T + Qc @ A.T @ A.T)
    )
    E = jsl.expm(A * h)
    for _ in range(substeps):
        Q = Q + E @ Q @ E.T
        E = E @ E
    Q = 0.5 * (Q + Q.T)
    lam, vec = jnp.linalg.eigh(Q)
    L = vec * jnp.sqrt(jnp.clip(lam, 0.0))
    burn = int(round(20.0 / dt))
    kw, kv = jax.random.split(key)
    shocks = jax.random.normal(kw, (n + burn, 18)) @ L.T

    def step(z, s):
        z = E @ z + s
        return z, z[0]

    _, alpha = jax.lax.scan(step, jnp.zeros(18), shocks)
    return alpha[burn:] + meas * jax.random.normal(kv, (n,))
