"""The posterior of the hyperparameters by NUTS (numpyro), the subjects' shrunk effects drawn
from their normal conditionals."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .model import log_likelihood, subject_posterior
from .table import TrialTable

MEAN_PRIOR_SD = 3.0
"""Prior SD of a group mean, in units of the quantity's scale (:meth:`TrialTable.standardised`)
about its centre: weakly informative, the observed estimates lie within about one unit."""
SPREAD_PRIOR_SD = 1.0
"""Half-normal prior scale of the between-subject and between-trial SDs, in the same units
(Gelman 2006, Bayesian Analysis 1:515: a weakly informative scale for a few groups)."""
TARGET_ACCEPT = 0.95
"""NUTS' target acceptance (numpyro's default 0.8): smaller steps through the curved ridge
between the spreads of quantities that one trial per subject computes exactly (sway metrics)."""
R_HAT_LIMIT = 1.01
"""Largest split R-hat of a converged posterior (Vehtari et al. 2021, Bayesian Analysis 16:667)."""
MIN_EFFECTIVE_DRAWS = 400
"""Fewest effective draws of every hyperparameter for 95 % intervals (Vehtari et al. 2021)."""


@dataclasses.dataclass(frozen=True)
class Posterior:
    """Draws (chains x draws flattened) on the fitted scale: ``mu[n, q, g]``, ``sigma[n, q, g]``,
    ``omega[n, q]``, ``theta[n, q, s]`` (the subjects' effects), ``shrinkage[n, q, s]`` (the weight
    of the group mean in the subject's estimate); and the sampler's diagnostics."""

    mu: np.ndarray
    sigma: np.ndarray
    omega: np.ndarray
    theta: np.ndarray
    shrinkage: np.ndarray
    r_hat: float
    effective_draws: float
    divergences: int

    @property
    def converged(self) -> bool:
        return (
            self.r_hat <= R_HAT_LIMIT
            and self.effective_draws >= MIN_EFFECTIVE_DRAWS
            and self.divergences == 0
        )

    @property
    def message(self) -> str:
        if self.converged:
            return "converged"
        return (
            f"the sampler did not converge: R-hat {self.r_hat:.4f} (at most {R_HAT_LIMIT}), "
            f"{self.effective_draws:.0f} effective draws (at least {MIN_EFFECTIVE_DRAWS}), "
            f"{self.divergences} divergent transitions (none)"
        )


def _log_half_normal(log_s: Float[Array, "..."]) -> Float[Array, ""]:
    """log density of ``log s`` for ``s ~ HalfNormal(SPREAD_PRIOR_SD)`` (with the Jacobian)."""
    s = jnp.exp(log_s)
    return (-0.5 * (s / SPREAD_PRIOR_SD) ** 2 + log_s).sum()


def potential(table: TrialTable):
    """Minus the log posterior of the standardised hyperparameters ``{mu, log_sigma, log_omega}``
    (shapes ``(q, g)``, ``(q, g)``, ``(q,)``), summed over the quantities."""
    centre, scale = table.standardised()
    z = jnp.asarray((table.z - centre[:, None, None]) / scale[:, None, None])
    variance = jnp.asarray(table.error_variance / scale[:, None, None] ** 2)
    observed, group = jnp.asarray(table.observed), jnp.asarray(table.group)

    def minus_log_posterior(p):
        likelihood = jax.vmap(log_likelihood, in_axes=(0, 0, 0, None, 0, 0, 0))(
            z, variance, observed, group, p["mu"], p["log_sigma"], p["log_omega"]
        ).sum()
        prior = -0.5 * ((p["mu"] / MEAN_PRIOR_SD) ** 2).sum()
        prior += _log_half_normal(p["log_sigma"]) + _log_half_normal(p["log_omega"])
        return -(likelihood + prior)

    return minus_log_posterior, (z, variance, observed, group), (centre, scale)


def sample(
    table: TrialTable, *, draws: int = 2000, warmup: int = 1000, chains: int = 4, seed: int = 0
) -> Posterior:
    """NUTS over the hyperparameters (``chains`` vectorised chains), then one draw of every
    subject's effect from :func:`~fit.hierarchy.model.subject_posterior` per draw."""
    from numpyro.diagnostics import summary
    from numpyro.infer import MCMC, NUTS

    minus_log_posterior, (z, variance, observed, group), (centre, scale) = potential(table)
    q, g = len(table.quantities), len(table.groups)
    offset = 0.1 * jax.random.normal(jax.random.key(seed + 1), (3, chains, 1, 1))  # per chain
    init = {
        "mu": jnp.zeros((chains, q, g)) + offset[0],
        "log_sigma": jnp.full((chains, q, g), math.log(0.5)) + offset[1],
        "log_omega": jnp.full((chains, q), math.log(0.5)) + offset[2, :, :, 0],
    }
    mcmc = MCMC(
        NUTS(potential_fn=minus_log_posterior, target_accept_prob=TARGET_ACCEPT, dense_mass=True),
        num_warmup=warmup,
        num_samples=draws,
        num_chains=chains,
        chain_method="vectorized",
        progress_bar=False,
    )
    mcmc.run(jax.random.key(seed), init_params=init, extra_fields=("diverging",))
    grouped = mcmc.get_samples(group_by_chain=True)
    stats = summary({k: np.asarray(v) for k, v in grouped.items()})
    r_hat = max(float(np.nanmax(s["r_hat"])) for s in stats.values())
    effective = min(float(np.nanmin(s["n_eff"])) for s in stats.values())
    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in grouped.items()}
    sigma2 = jnp.exp(2 * flat["log_sigma"])
    omega2 = jnp.exp(2 * flat["log_omega"])

    def effects(mu, s2, o2, key):  # one draw: every quantity's subjects
        def one_quantity(z_q, v_q, obs_q, mu_q, s2_q, o2_q):
            return jax.vmap(subject_posterior)(z_q, v_q + o2_q, obs_q, group @ mu_q, group @ s2_q)

        mean, var = jax.vmap(one_quantity)(z, variance, observed, mu, s2, o2)
        prior_var = group @ s2.T
        return mean + jnp.sqrt(var) * jax.random.normal(key, mean.shape), var / prior_var.T

    keys = jax.random.split(jax.random.key(seed + 2), flat["mu"].shape[0])
    theta, shrink = jax.jit(jax.vmap(effects))(flat["mu"], sigma2, omega2, keys)
    c, s = centre[None, :], scale[None, :]
    return Posterior(
        mu=np.asarray(flat["mu"]) * s[..., None] + c[..., None],
        sigma=np.sqrt(np.asarray(sigma2)) * s[..., None],
        omega=np.sqrt(np.asarray(omega2)) * s,
        theta=np.asarray(theta) * s[..., None] + c[..., None],
        shrinkage=np.asarray(shrink),
        r_hat=r_hat,
        effective_draws=effective,
        divergences=int(np.asarray(mcmc.get_extra_fields()["diverging"]).sum()),
    )
