"""Measurement models of stochastic fits: how the readers' angle differs from the sway.

``y_k = alpha(t_k) + epsilon(t_k)``, the error ``epsilon`` of SD ``sigma_v`` (``measurement_noise``,
rad) either white (:class:`WhiteMeasurement`: ``epsilon_k`` independent at the samples) or
smooth (:class:`SmoothMeasurement`: the stationary second-order process
``epsilon'' + 2 zeta omega epsilon' + omega^2 epsilon = q w``, ``q^2 = 4 zeta omega^3 sigma_v^2``
so that ``Var epsilon = sigma_v^2``, ``Var epsilon' = omega^2 sigma_v^2``), a pair of states
appended to the Kalman state and sampled exactly (:func:`fit.kalman.discretise`).

Which model: from the reader (``trace.metadata["format"]``, :func:`for_trace`).

* Force plates (:func:`stance_jax.io.forceplate.read_forceplate`): the angle is the zero-point
  double integral of the 10 Hz low-passed shear force, pinned to the CoP at the force's zero
  crossings (every ~0.2-0.35 s).  White noise added to the shear force or to the CoP of a shared
  recording and passed through the reader gives an angle error whose autocorrelation at 0.2,
  0.4 and 0.6 s lags is that of the critically damped process, ``(1 + omega tau) e^{-omega tau}``,
  with ``omega`` 6.0-8.5 rad/s (7 calibrations on 4 trials, median 6.8): :data:`FORCEPLATE`.
* Motion capture (:func:`stance_jax.io.mocap.read_mocap`, ``read_c3d``): white marker noise
  through the reader's zero-phase low-pass of ``lowpass_hz``: the second-order Butterworth process
  of that corner (``zeta = 1 / sqrt 2``; the reader's 4th-order filter, applied forwards and
  backwards, falls faster above the corner).  At the 5 Hz of active fits its samples are white
  to < 1e-3.
* Anything else (simulated traces): white.
"""

import math
from typing import final

import equinox as eqx
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import ArrayLike, Float

from .goodness import exact_samples
from .kalman import LinearSDE, discretise

FORCEPLATE_RATE = 6.8
"""``omega`` (rad/s) of the force-plate angle's error process (module docstring)."""


@final
class WhiteMeasurement(eqx.Module):
    """White measurement error of SD ``sigma_v`` at every sample."""

    def augment(self, Ad, Qd, x0, P0, meas, dt):
        """The filter's ``(Ad, Qd, x0, P0, c, R)``: the sway's own, observed as ``x[0] + v``."""
        return Ad, Qd, x0, P0, jnp.eye(Ad.shape[0])[0], meas**2

    def psd(self, meas, dt, freqs):
        """One-sided PSD (rad^2/Hz) of the error at sample interval ``dt``: ``2 sigma_v^2 dt``."""
        return 2 * meas**2 * dt * jnp.ones_like(freqs)

    def samples(self, meas, dt, n, replicates, rng) -> np.ndarray:
        return meas * rng.standard_normal((replicates, n))

    def describe(self) -> dict:
        return {"kind": "white"}


@final
class SmoothMeasurement(eqx.Module):
    """The second-order error process of rate ``omega`` (rad/s) and damping ``zeta`` (module
    docstring)."""

    omega: Float[ArrayLike, ""]
    zeta: Float[ArrayLike, ""]

    def sde(self) -> LinearSDE:
        """The error process per unit ``sigma_v``: state ``(epsilon, epsilon')``."""
        w, z = self.omega, self.zeta
        A = jnp.array([[0.0, 1.0], [-(w**2), -2 * z * w]])
        return LinearSDE(A, jnp.stack([jnp.zeros(()), jnp.sqrt(4 * z * w**3)])[:, None])

    def augment(self, Ad, Qd, x0, P0, meas, dt):
        """The filter's ``(Ad, Qd, x0, P0, c, R)`` of the sway and error states together (the
        error independent, from its stationary distribution), observed as ``x[0] + epsilon``."""
        Ae, Qe = discretise(self.sde(), meas, dt)
        n = Ad.shape[0]
        Pe = meas**2 * jnp.diag(jnp.array([1.0, self.omega**2]))
        c = jnp.zeros(n + 2).at[0].set(1.0).at[n].set(1.0)
        return (
            jsl.block_diag(Ad, Ae),
            jsl.block_diag(Qd, Qe),
            jnp.concatenate([x0, jnp.zeros(2)]),
            jsl.block_diag(P0, Pe),
            c,
            jnp.zeros(()),
        )

    def psd(self, meas, dt, freqs):
        """One-sided PSD (rad^2/Hz): ``2 q^2 / |omega^2 - W^2 + 2 i zeta omega W|^2``."""
        W = 2 * jnp.pi * freqs
        w, z = self.omega, self.zeta
        return 2 * meas**2 * 4 * z * w**3 / jnp.abs(w**2 - W**2 + 2j * z * w * W) ** 2

    def samples(self, meas, dt, n, replicates, rng) -> np.ndarray:
        return exact_samples(self.sde(), meas, dt, n, replicates, rng)

    def describe(self) -> dict:
        return {"kind": "second-order", "omega_rad_s": float(self.omega), "zeta": float(self.zeta)}


def for_trace(trace) -> WhiteMeasurement | SmoothMeasurement:
    """The measurement model of the reader that made ``trace`` (module docstring)."""
    metadata = getattr(trace, "metadata", None) or {}
    kind = metadata.get("format")
    if kind == "forceplate":
        return SmoothMeasurement(FORCEPLATE_RATE, 1.0)
    corner = metadata.get("lowpass_hz")
    if kind in ("mocap", "c3d") and corner is not None:
        return SmoothMeasurement(2 * math.pi * float(corner), 1 / math.sqrt(2))
    return WhiteMeasurement()
