"""Linear stochastic sway, sampled exactly, and its Kalman-filter likelihood.

``x' = A x + B sigma_w w`` with ``w`` white of unit intensity and ``alpha = x[0]`` observed with
white measurement noise of SD ``sigma_v`` (or any ``c' x``: the error states of
:mod:`fit.measurement`).  Discretisation is exact (the matrix exponential and
the Van Loan integral of the noise); the filter (``jax.lax.scan``) gives the exact Gaussian
likelihood for stable and unstable systems alike; a known input adds its exact drive
(:mod:`fit.known_input`) to each prediction.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, ArrayLike, Float


class LinearSDE(eqx.Module):
    """``x' = A x + B w`` (w white of unit intensity times ``sigma_w``), ``alpha = x[0]``."""

    A: Float[Array, "n n"]
    B: Float[Array, "n 1"]


def discretise(sde: LinearSDE, noise, dt):
    """Exact sampling of ``x' = A x + B sigma w``: ``Ad = expm(A dt)``,
    ``Qd = int_0^dt e^{As} B sigma^2 B' e^{A's} ds`` (Van Loan)."""
    A = sde.A
    n = A.shape[0]
    Q = noise**2 * (sde.B @ sde.B.T)
    E = jsl.expm(jnp.block([[-A, Q], [jnp.zeros((n, n)), A.T]]) * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def sway_prior(data) -> tuple[Float[Array, "2"], Float[Array, "2 2"]]:
    """The filter's broad start on (alpha, alpha'), set by the data's spread, not by the parameters
    (so it serves stable and unstable models alike): mean (y_0, 0), variances 100x the trace's and
    its rate's."""
    spread = jnp.var(data.y)
    rate = jnp.var(jnp.diff(data.y)) / data.dt**2
    return jnp.array([data.y[0], 0.0]), 100.0 * jnp.diag(
        jnp.stack([spread, rate + spread / data.dt**2])
    )


def kalman(Ad, Qd, R, x0, P0, y, c=None):
    """Innovations ``e_k`` and variances ``S_k`` of ``y`` observed as ``c' x + v`` (lax.scan):
    :func:`kalman_with_input` with no input."""
    return kalman_with_input(Ad, Qd, R, x0, P0, y, jnp.zeros((y.shape[0], Ad.shape[0])), c)


def kalman_with_input(
    Ad: Float[Array, "n n"],
    Qd: Float[Array, "n n"],
    R: Float[ArrayLike, ""],
    x0: Float[Array, " n"],
    P0: Float[Array, "n n"],
    y: Float[Array, " N"],
    drive: Float[Array, "N n"],
    c: Float[Array, " n"] | None = None,
) -> tuple[Float[Array, " N"], Float[Array, " N"]]:
    """Innovations ``e_k`` and variances ``S_k`` of ``y_k = c' x_k + v_k`` (``c`` None:
    ``x_k[0]``), ``v_k ~ N(0, R)``, with ``x_{k+1} = Ad x_k + d_k + eta_k``, ``eta_k ~ N(0, Qd)``
    and ``x_0 ~ N(x0, P0)``.  Row ``k`` of ``drive`` is the known input's ``d_k``
    (:func:`fit.known_input.drive`); its last row is not used."""
    c = jnp.eye(Ad.shape[0])[0] if c is None else c

    def step(carry, data):
        x, P = carry
        yk, dk = data
        Pc = P @ c
        S = c @ Pc + R
        e = yk - c @ x
        K = Pc / S
        x = Ad @ (x + K * e) + dk
        P = P - jnp.outer(K, Pc)
        P = Ad @ (0.5 * (P + P.T)) @ Ad.T + Qd
        return (x, P), (e, S)

    _, (e, S) = jax.lax.scan(step, (x0, P0), (y, drive))
    return e, S


def spectrum(sde: LinearSDE, noise, meas, dt, freqs):
    """One-sided PSD (rad^2/Hz) of the sampled output of ``sde``:
    ``2 sigma_w^2 |G(i 2 pi f)|^2 + 2 sigma_v^2 dt``."""
    n = sde.A.shape[0]

    def gain(s):
        return jnp.linalg.solve(s * jnp.eye(n) - sde.A, sde.B[:, 0].astype(complex))[0]

    G = jax.vmap(gain)(2j * jnp.pi * freqs)
    return 2 * noise**2 * jnp.abs(G) ** 2 + 2 * meas**2 * dt
