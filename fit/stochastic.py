"""Objective 3b: a noise torque drives the linearised dynamics; maximum likelihood by Kalman filter.

Model.  About the upright equilibrium the linearisation (3.18)-(3.19) ``z' = A z + B w`` is
driven by a white torque ``w`` about the left ankle with intensity ``sigma_w``
(``E w(t) w(s) = sigma_w^2 delta(t - s)``, ``sigma_w`` in N m s^1/2) and observed as
``y_k = alpha(t_k) + v_k`` with white measurement noise of standard deviation ``sigma_v`` (rad).

Reduction.  The 16 tendon states relax at 550-4700 rad/s, 2-3 orders of magnitude above the
sway pair (~6.5 rad/s) and above the Nyquist rate of any sway recording.  We keep the two
slowest modes exactly (modal truncation): their right and left invariant subspaces come from
a few steps of inverse subspace iteration (``A^-1`` amplifies the slow pair by
|lambda_fast / lambda_slow| > 80 per step), which is differentiable plain linear algebra, and
the 2-state model is written in the physical coordinates (alpha, alpha_dot).  Its eigenvalues
are exactly the sway pair of the full model, stable or not; what is dropped is the fast modes'
quasi-static share of the output, below 1e-3 of the static gain.  This keeps the matrix
exponential and the Van Loan noise integral well conditioned (|lambda dt| ~ 0.07 at 100 Hz,
where the full A has |lambda dt| ~ 47) and the filter 2-dimensional.

Likelihood.  The Kalman filter under ``jax.lax.scan`` gives the exact Gaussian likelihood for
stable *and* unstable A (an unstable upright equilibrium, stiffness below the gravitational
stiffness, is a legitimate point of the parameter space, not an error).  The filter starts
from a broad, parameter-independent prior on (alpha, alpha_dot) built from the data's spread;
the first ``burn_in`` innovations, which mostly measure that prior, are left out.  The Whittle
likelihood of the periodogram would be cheaper but needs a stationary process, i.e. a stable
model, and is not used.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from stance_jax.analysis.linear import state_space
from stance_jax.model.params import Params

from .closed_loop import ClosedLoopSpec, LinearSDE, closed_loop_innovations, discretise, kalman, sway_prior
from .groups import ParameterSpace
from .trajectory import Linearisation


class StochasticData(eqx.Module):
    """A sway trace for the likelihood: angles ``y`` (n,) about their mean, sample interval ``dt``
    (a batch of traces carries a leading axis on each)."""

    y: Float[Array, "*batch n"]
    dt: Float[Array, "*batch"]
    weight: Float[Array, "*batch n"]


def sway_model(params, iterations: int = 6) -> LinearSDE:
    """Modal truncation of the linearisation to the two slowest modes (module docstring)."""
    ss = state_space(params, jnp.zeros(18))
    A, B = ss.A, ss.B
    n = A.shape[0]
    lu = jsl.lu_factor(A)
    start = jnp.eye(n)[:, [0, 9]]

    def iterate(trans):
        def step(V, _):
            V = jsl.lu_solve(lu, V, trans=trans)
            return jnp.linalg.qr(V)[0], None
        return jax.lax.scan(step, start, None, length=iterations)[0]

    V, W = iterate(0), iterate(1)             # right and left slow invariant subspaces
    Ar = jnp.linalg.solve(W.T @ V, W.T @ A @ V)
    Br = jnp.linalg.solve(W.T @ V, W.T @ B)
    T = V[jnp.array([0, 9]), :]               # (alpha, alpha_dot) = T x_r
    A2 = T @ Ar @ jnp.linalg.inv(T)
    return LinearSDE(A=A2, B=T @ Br)  # the 2-state sway model, x = (alpha, alpha_dot)


def innovations(model: LinearSDE, noise, meas, data: StochasticData):
    """Kalman-filter innovations ``e_k`` and their variances ``S_k`` of ``data.y`` (lax.scan).

    The filter starts from a broad prior on (alpha, alpha_dot) set by the data's spread,
    not by the parameters, so it serves stable and unstable models alike.
    """
    Ad, Qd = discretise(model, noise, data.dt)
    return kalman(Ad, Qd, meas**2, *sway_prior(data), data.y)


class StochasticObjective(eqx.Module):
    """Objective 3b for the free groups ``space`` (``noise_torque`` and ``measurement_noise``
    among them): the Kalman-filter NLL ``sum_k w_k (log(2 pi S_k) + e_k^2 / S_k) / 2`` of the
    innovations, minus the log prior; samples with zero ``weight`` (padding) and the first
    ``burn_in`` are left out.  ``linearise`` gives the value, its gradient and the expected
    (Fisher) information from forward-mode derivatives of the innovations (one pass with p
    tangents, no second derivatives): ``F = sum_k w_k [de' de / S + (dS' dS) / (2 S^2)]``.
    """

    space: ParameterSpace = eqx.field(static=True)
    base: Params
    data: StochasticData
    burn_in: int = eqx.field(static=True, default=2)
    closed_loop: ClosedLoopSpec | None = None
    """None: the passive 2-mode model above; else the closed loop of :mod:`fit.closed_loop`."""
    name = "stochastic"

    def sway_model(self, v: Float[Array, " p"]) -> LinearSDE:
        return sway_model(self.space.apply(self.base, v))

    def innovations(self, u: Float[Array, " p"]):
        v = self.space.to_values(u)
        if self.closed_loop is not None:
            return closed_loop_innovations(self.space.apply(self.base, v), self.closed_loop, self.space, v, self.data)
        noise, meas = v[self.space.index("noise_torque")], v[self.space.index("measurement_noise")]
        return innovations(self.sway_model(v), noise, meas, self.data)

    def weights(self) -> Float[Array, " n"]:
        return self.data.weight * (jnp.arange(self.data.y.shape[0]) >= self.burn_in)

    def neg_log_prior(self, u: Float[Array, " p"]) -> Float[Array, ""]:
        return -self.space.log_prior(self.space.to_values(u))

    def value(self, u: Float[Array, " p"]) -> Float[Array, ""]:
        e, S = self.innovations(u)
        value = 0.5 * jnp.sum(self.weights() * (jnp.log(2 * jnp.pi * S) + e**2 / S)) + self.neg_log_prior(u)
        return jnp.where(jnp.isfinite(value), value, jnp.inf)

    def information(self, u: Float[Array, " p"]) -> Float[Array, "p p"]:
        return self.linearise(u).information

    @eqx.filter_jit
    def linearise(self, u: Float[Array, " p"]) -> Linearisation:
        (de, dS), (e, S) = jax.jacfwd(lambda x: (lambda es: (es, es))(self.innovations(x)), has_aux=True)(u)
        w = self.weights()
        value = 0.5 * jnp.sum(w * (jnp.log(2 * jnp.pi * S) + e**2 / S)) + self.neg_log_prior(u)
        grad = jnp.sum((w * e / S)[:, None] * de + (w * 0.5 * (1 / S - e**2 / S**2))[:, None] * dS, axis=0)
        grad = grad + jax.grad(self.neg_log_prior)(u)
        info = (de * (w / S)[:, None]).T @ de + (dS * (w * 0.5 / S**2)[:, None]).T @ dS
        info = info + jax.hessian(self.neg_log_prior)(u)
        ok = jnp.isfinite(value) & jnp.all(jnp.isfinite(grad)) & jnp.all(jnp.isfinite(info))
        return Linearisation(jnp.where(ok, value, jnp.inf), grad, info, ok)


def welch_spectrum(y, dt, segment_s: float = 20.0):
    """Welch PSD (one-sided, rad^2/Hz) of the measured trace: frequencies and density."""
    from scipy.signal import welch

    nper = int(min(len(y), round(segment_s / float(dt))))
    f, p = welch(np.asarray(y), fs=1.0 / float(dt), nperseg=nper, detrend="constant")
    return f[1:], p[1:]
