"""The three-level normal model of per-trial estimates: trials within subjects within groups.

For one quantity on its fitted scale (log for positive quantities), trial ``t`` of subject ``s`` in
group ``g`` reports an estimate ``z_t`` with standard error ``e_t`` (the curvature of the trial's
exact likelihood: the Laplace approximation, the one approximation of this model), and

    z_t | theta_s ~ N(theta_s, e_t^2 + omega^2)      (omega: between trials of one subject)
    theta_s       ~ N(mu_g, sigma_g^2)               (sigma_g: between the subjects of group g)

Integrating ``theta_s`` out, a subject's trials are jointly normal with covariance
``D + sigma_g^2 1 1^T``, ``D = diag(e_t^2 + omega^2)``, whose inverse and determinant
Sherman-Morrison gives in closed form (:func:`subject_log_density`); given the hyperparameters
``theta_s`` is normal (:func:`subject_posterior`), so the sampler moves in the hyperparameters only.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float


def subject_log_density(
    z: Float[Array, "trials"],
    variance: Float[Array, "trials"],
    observed: Bool[Array, "trials"],
    mu: Float[ArrayLike, ""],
    sigma2: Float[ArrayLike, ""],
) -> Float[Array, ""]:
    """log N(z; mu 1, diag(variance) + sigma2 1 1^T) over the ``observed`` trials:
    ``-1/2 (sum log d + log(1 + sigma2 W) + sum w r^2 - sigma2 (sum w r)^2 / (1 + sigma2 W)
    + n log 2 pi)`` with ``w = 1/d``, ``W = sum w``, ``r = z - mu``."""
    w = jnp.where(observed, 1.0 / jnp.where(observed, variance, 1.0), 0.0)
    r = jnp.where(observed, z - mu, 0.0)
    big_w = w.sum()
    a = 1.0 + sigma2 * big_w
    quadratic = (w * r**2).sum() - sigma2 * (w * r).sum() ** 2 / a
    log_det = jnp.where(observed, jnp.log(jnp.where(observed, variance, 1.0)), 0.0).sum()
    n = observed.sum()
    return -0.5 * (log_det + jnp.log(a) + quadratic + n * math.log(2 * math.pi))


def subject_posterior(
    z: Float[Array, "trials"],
    variance: Float[Array, "trials"],
    observed: Bool[Array, "trials"],
    mu: Float[ArrayLike, ""],
    sigma2: Float[ArrayLike, ""],
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Mean and variance of ``theta_s`` given the subject's trials and the hyperparameters: the
    precision-weighted average ``(mu / sigma2 + sum w z) / (1 / sigma2 + sum w)`` of the group mean
    and the trials (the shrunk estimate)."""
    w = jnp.where(observed, 1.0 / jnp.where(observed, variance, 1.0), 0.0)
    precision = 1.0 / sigma2 + w.sum()
    mean = (mu / sigma2 + (w * jnp.where(observed, z, 0.0)).sum()) / precision
    return mean, 1.0 / precision


def log_likelihood(
    z: Float[Array, "subjects trials"],
    error_variance: Float[Array, "subjects trials"],
    observed: Bool[Array, "subjects trials"],
    group: Float[Array, "subjects groups"],
    mu: Float[Array, "groups"],
    log_sigma: Float[Array, "groups"],
    log_omega: Float[Array, ""],
) -> Float[Array, ""]:
    """The marginal log-likelihood of one quantity's trial estimates: the sum of
    :func:`subject_log_density` over subjects, each with its group's ``mu`` and ``sigma``
    (``group`` one-hot)."""
    variance = error_variance + jnp.exp(2 * log_omega)
    per_subject = jax.vmap(subject_log_density)(
        z, variance, observed, group @ mu, group @ jnp.exp(2 * log_sigma)
    )
    return jnp.where(observed.any(axis=1), per_subject, 0.0).sum()
