"""Optimising a stimulus with optax: the line amplitudes for the criterion, the phases for the peak.

Amplitudes: ``a = exp(theta)`` scaled onto the constraints' boundary
(:func:`~fit.design.criteria.feasible_scale`), so every iterate is a feasible design that uses
the whole allowance; Adam (its rate decaying on a cosine to 1e-3 of its start) on
``log criterion(a)`` from several spectral shapes (flat, rising as ``f`` and ``f^2``, falling
as ``1/f``), each a ``jax.lax.scan`` of ``steps`` updates, the starts vmapped.  The criterion is
convex in the line powers ``a^2`` (the information is linear in them), so the starts should
agree: the spread of their final criteria is the convergence test.  Phases: Adam on the ``L_p``
norm (``p = 16``) of the waveform over a period, from Schroeder's phases (Guillaume et al. 1991,
IEEE Trans Circuits Syst 38:1356), kept only where the peak falls.
"""

import math
from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike, Float

from stance_jax.stimulus import Multisine
from stance_jax.stimulus.multisine import schroeder_phases

from .criteria import criterion, feasible_scale
from .information import LineInformation

START_SLOPES = (0.0, 1.0, 2.0, -1.0)
"""Spectral slopes of the starts: amplitudes as ``f^slope``."""
TOLERANCE = 1e-3
"""Convergence: the largest relative spread of the starts' final criteria."""


def _adam(loss, start: Float[Array, " k"], steps: int, learning_rate) -> Float[Array, " k"]:
    """``steps`` Adam updates of ``start`` on ``loss`` (one ``jax.lax.scan``; ``learning_rate``
    a number or an optax schedule)."""
    optimiser = optax.adam(learning_rate)

    def step(carry, _):
        x, state = carry
        updates, state = optimiser.update(jax.grad(loss)(x), state)
        return (optax.apply_updates(x, updates), state), None

    return jax.lax.scan(step, (start, optimiser.init(start)), None, steps)[0][0]


@final
class AmplitudeSolution(eqx.Module):
    """The best start's amplitudes, every start's final criterion, and whether they agree."""

    amplitudes: Float[Array, " k"]
    criteria: Float[Array, " s"]
    converged: bool = eqx.field(static=True)


def _feasible(
    info: LineInformation,
    theta: Float[Array, " k"],
    limits: tuple[float, float] | Float[Array, "2"],
) -> Float[Array, " k"]:
    """``exp(theta)`` scaled onto the limits' boundary."""
    a = jnp.exp(theta)
    return a * feasible_scale(info, a, limits)


@eqx.filter_jit
def _amplitude_runs(info, prior, limits, starts, kind: str, steps: int, learning_rate: float):
    """Every start's Adam run and its final log criterion (one program for any truth and
    limits: they are arguments, not constants)."""

    def loss(theta):
        a = _feasible(info, theta, limits)
        if prior is None:
            return jnp.log(criterion(info, a, kind))
        return jnp.log(jnp.mean(jax.vmap(lambda i: criterion(i, a, kind))(prior)))

    schedule = optax.cosine_decay_schedule(learning_rate, steps, alpha=1e-3)
    thetas = jax.vmap(lambda theta: _adam(loss, theta, steps, schedule))(starts)
    return thetas, jax.vmap(loss)(thetas)


def optimise_amplitudes(
    info: LineInformation,
    limits: tuple[float, float],
    kind: str = "A",
    *,
    steps: int = 4000,
    learning_rate: float = 0.1,
    prior: LineInformation | None = None,
) -> AmplitudeSolution:
    """The amplitudes on ``info``'s lines that minimise the ``kind`` criterion within the rms
    ``limits`` (sway rad, stimulus); with ``prior`` (a :class:`LineInformation` batched over
    draws of the truth) the criterion is the mean over the draws, the limits at ``info``'s truth."""
    f = info.frequencies_hz
    starts = jnp.stack([slope * jnp.log(f / f[0]) for slope in START_SLOPES])
    thetas, final = _amplitude_runs(
        info, prior, jnp.asarray(limits), starts, kind, steps, learning_rate
    )
    final = np.asarray(final)
    best = int(np.nanargmin(final))
    spread = float(np.nanmax(final) - np.nanmin(final))  # log criterion: relative
    a = _feasible(info, thetas[best], limits)
    converged = bool(np.all(np.isfinite(final)) and spread < TOLERANCE)
    return AmplitudeSolution(a, jnp.exp(jnp.asarray(final)), converged)


def waveform(
    amplitudes: Float[Array, " k"],
    phases: Float[Array, " k"],
    harmonics: Float[Array, " k"],
    points: int,
) -> Float[Array, " points"]:
    """One period of ``sum_k a_k cos(2 pi m_k t / T + phi_k)`` at ``points`` equal steps."""
    x = jnp.arange(points) / points
    return jnp.cos(2 * jnp.pi * x[:, None] * harmonics + phases) @ amplitudes


@eqx.filter_jit
def _phase_run(a, start, harmonics, points: int, steps: int, learning_rate: float, p: int):
    """Adam on the ``L_p`` norm of one period of the multisine relative to its rms, from
    ``start`` (the amplitudes ``a`` an argument: one program for any design)."""

    def loss(phi):
        x = waveform(a, phi, harmonics, points) / jnp.sqrt(jnp.sum(a**2) / 2)
        return jnp.log(jnp.mean(x**p)) / p

    return _adam(loss, start, steps, learning_rate)


def low_crest_phases(
    amplitudes: Float[ArrayLike, " k"],
    harmonics: tuple[int, ...],
    *,
    steps: int = 600,
    learning_rate: float = 0.02,
    p: int = 16,
) -> Float[np.ndarray, " k"]:
    """Phases that lower the multisine's peak for the given amplitudes: Adam on the ``L_p`` norm
    of one period from Schroeder's phases; Schroeder's where that does not lower the peak
    (measured as :meth:`Multisine.peak` does)."""
    a = jnp.asarray(amplitudes)
    start = jnp.asarray(schroeder_phases(np.asarray(a)))
    points = max(1024, 16 * harmonics[-1])
    phi = _phase_run(
        a, start, jnp.asarray(harmonics, dtype=jnp.float64), points, steps, learning_rate, p
    )
    phi = np.mod(np.asarray(phi), 2 * math.pi)

    def peak(phases):
        return Multisine(1.0, harmonics, np.asarray(a), phases).peak()

    return phi if peak(phi) < peak(np.asarray(start)) else np.asarray(start)
