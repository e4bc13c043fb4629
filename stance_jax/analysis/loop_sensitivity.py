"""The stability of a delayed closed loop as numbers, and their gradients: the dominant sway
mode, the metrics (max real part, natural frequency, damping ratio) and their elasticities with
respect to the controller's gains, by ``jax.jacfwd``."""

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Complex, Float

from ..model.control import DelayedPD
from . import linear as lin
from .closed_loop import LinearPlant, assemble, controller_gains

METRICS = ("max_real_part", "natural_frequency_hz", "damping_ratio")
"""The stability metrics of :func:`stability_metrics`, in order."""
GAINS = ("control_stiffness", "control_damping", "control_delay")


def dominant_mode(sys: lin.LinearSystem) -> Complex[Array, ""]:
    """The oscillatory eigenvalue (imag > 0) with the largest real part: the closed loop's sway
    mode."""
    lam = jnp.linalg.eigvals(sys.A)
    return lam[jnp.argmax(jnp.where(lam.imag > 1e-9, lam.real, -jnp.inf))]


def stability_metrics(plant: LinearPlant, controller: DelayedPD) -> Float[Array, "3"]:
    """``[max real part (1/s), natural frequency of the dominant mode (Hz), its damping ratio]``."""
    sys = assemble(plant, controller)
    lam = dominant_mode(sys)
    return jnp.stack(
        [lin.max_real_part(sys), jnp.abs(lam) / (2 * jnp.pi), -lam.real / jnp.abs(lam)]
    )


def elasticities(plant: LinearPlant, controller: DelayedPD) -> Float[Array, "3 3"]:
    """``E[i, j] = d ln m_i / d ln p_j`` for the metrics :data:`METRICS` and gains
    ``(K_p, K_d, tau)`` (``(p_j / m_i) dm_i/dp_j``, signed), by ``jax.jacfwd``."""
    p0 = jnp.stack(controller_gains(controller)[:3])

    def metrics(logp):
        p = jnp.exp(logp)
        c = dataclasses.replace(controller, stiffness=p[0], damping=p[1], delay=p[2])
        return stability_metrics(plant, c)

    return jax.jacfwd(metrics)(jnp.log(p0)) / metrics(jnp.log(p0))[:, None]
