"""Scalar metrics of one simulated trajectory and of its linearisation (pure ``jnp``, vmappable).

Trajectory metrics use the uniformly sampled :class:`~stance_jax.simulate.Solution` and the
left shank (the shank the input torque acts on, as in the thesis' figures); sway is measured
from the static equilibrium angle ``alpha_eq`` (zero for the thesis parameters):

* ``rms_sway_rad`` sqrt(mean((alpha - alpha_eq)^2)); ``peak_sway_rad`` max |alpha - alpha_eq|;
* ``mean_sway_velocity_rad_per_s`` mean |alpha'|;
* ``dominant_frequency_hz``: the peak of the Hann-windowed amplitude spectrum of
  alpha - mean(alpha), refined by a parabola through the log-magnitudes of the peak bin and
  its neighbours (resolution well below the bin width 1/T for a clean peak);
* ``decay_rate_per_s`` sigma of an envelope ``exp(-sigma t)``: the least-squares slope of
  log|alpha - alpha_eq| against t at the local maxima of |alpha - alpha_eq| (two per sway
  cycle), negated.  Positive: the sway decays; about zero: it does not settle; negative: it
  grows.  For a free response it estimates -Re(lambda) of the sway mode; NaN with fewer than
  three maxima;
* ``peak_internal_torque_Nm``, ``peak_gravity_torque_Nm``: max |.| per shank;
  ``peak_unit_torque_Nm`` (4,): max |.| of each unit's torque, AB, CD, EF, GH.

Linear metrics use the sway eigenvalue lambda of A (:func:`stance_jax.analysis.linear.sway_mode`):
``sway_frequency_hz`` |lambda| / 2 pi, ``sway_damping_ratio`` -Re(lambda) / |lambda|,
``linear_decay_rate_per_s`` -Re(lambda), ``max_real_eigenvalue_per_s`` and ``stable``: every
eigenvalue has Re < -``STABILITY_MARGIN`` (an undamped, conservative model is *not* stable).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ..simulate import Solution
from . import linear
from .linear import STABILITY_MARGIN

TRAJECTORY_METRICS = {
    "rms_sway_rad": "RMS of alpha - alpha_eq over the trajectory (rad)",
    "peak_sway_rad": "max |alpha - alpha_eq| (rad)",
    "mean_sway_velocity_rad_per_s": "mean |d alpha / dt| (rad/s)",
    "dominant_frequency_hz": "peak of the Hann-windowed spectrum of alpha (Hz)",
    "decay_rate_per_s": "sigma of a fitted envelope exp(-sigma t) through the sway maxima (1/s)",
    "peak_internal_torque_Nm": "max |internal torque| on the left shank (N m)",
    "peak_gravity_torque_Nm": "max |gravitational torque| per shank (N m)",
}
UNIT_METRICS = {"peak_unit_torque_Nm": "max |unit torque| on the left shank, per unit (N m)"}
LINEAR_METRICS = {
    "sway_frequency_hz": "|lambda| / 2 pi of the sway eigenvalue (Hz)",
    "sway_damping_ratio": "-Re(lambda) / |lambda| of the sway eigenvalue",
    "linear_decay_rate_per_s": "-Re(lambda) of the sway eigenvalue (1/s)",
    "max_real_eigenvalue_per_s": "largest real part of the eigenvalues of A (1/s)",
    "static_stiffness_Nm_per_rad": "1 / DC gain from left-ankle torque to alpha (N m/rad)",
}


def dominant_frequency(t: Float[Array, "n"], x: Float[Array, "n"]) -> Float[Array, ""]:
    """Frequency (Hz) of the largest non-zero bin of the Hann-windowed spectrum, log-parabola
    refined."""
    n = x.shape[-1]
    window = 0.5 - 0.5 * jnp.cos(2 * jnp.pi * jnp.arange(n) / (n - 1))
    magnitude = jnp.abs(jnp.fft.rfft((x - jnp.mean(x)) * window))
    k = jnp.clip(jnp.argmax(magnitude.at[0].set(0.0)), 1, magnitude.shape[-1] - 2)
    lo, mid, hi = (jnp.log(magnitude[k + i] + 1e-300) for i in (-1, 0, 1))
    curvature = lo - 2 * mid + hi
    shift = jnp.where(curvature < 0, 0.5 * (lo - hi) / curvature, 0.0)
    return (k + shift) / (n * (t[1] - t[0]))


def envelope_decay_rate(t: Float[Array, "n"], x: Float[Array, "n"]) -> Float[Array, ""]:
    """-slope of log|x| at the local maxima of |x| (least squares); NaN with < 3 maxima."""
    a = jnp.abs(x)
    inner = a[1:-1]
    peak = (inner > a[:-2]) & (inner >= a[2:]) & (inner > 0)
    w = peak.astype(t.dtype)
    count = jnp.sum(w)
    tp, yp = t[1:-1], jnp.log(jnp.where(peak, inner, 1.0))
    t_mean = jnp.sum(w * tp) / jnp.maximum(count, 1.0)
    y_mean = jnp.sum(w * yp) / jnp.maximum(count, 1.0)
    sxx = jnp.sum(w * (tp - t_mean) ** 2)
    sxy = jnp.sum(w * (tp - t_mean) * (yp - y_mean))
    return jnp.where(count >= 3, -sxy / jnp.where(sxx > 0, sxx, 1.0), jnp.nan)


def trajectory_metrics(solution: Solution, alpha_eq: Float[Array, ""] = 0.0) -> dict[str, Array]:
    """The metrics of :data:`TRAJECTORY_METRICS` and :data:`UNIT_METRICS`, NaN where the solve
    failed.

    After a fall (``solution.fell``) they describe the trajectory up to the fall: averages and
    extremes over the samples before it, the spectrum of those samples zero-padded to the full
    length, the envelope through the maxima before it.
    """
    standing = solution.standing
    weight = standing.astype(solution.t.dtype)
    count = jnp.sum(weight)

    def mean(x):
        return jnp.sum(jnp.where(standing, x, 0.0)) / count

    def peak(x):
        return jnp.max(
            jnp.where(standing[..., None] if x.ndim > 1 else standing, jnp.abs(x), 0.0), axis=0
        )

    t = solution.t
    sway = jnp.where(standing, solution.alpha - alpha_eq, 0.0)
    values = {
        "rms_sway_rad": jnp.sqrt(mean(sway**2)),
        "peak_sway_rad": peak(sway),
        "mean_sway_velocity_rad_per_s": mean(jnp.abs(solution.state[:, 9])),
        "dominant_frequency_hz": dominant_frequency(
            t, jnp.where(standing, solution.alpha, mean(solution.alpha))
        ),
        "decay_rate_per_s": envelope_decay_rate(t, sway),
        "peak_internal_torque_Nm": peak(solution.internal_torque[:, 0]),
        "peak_gravity_torque_Nm": peak(solution.gravity_torque),
        "peak_unit_torque_Nm": peak(solution.unit_torque[:, 0, :]),
    }
    ok = solution.ok
    return {name: jnp.where(ok, value, jnp.nan) for name, value in values.items()}


def linear_metrics(ss: linear.StateSpace) -> dict[str, Array]:
    """The metrics of :data:`LINEAR_METRICS` plus ``stable`` (bool), from the eigenvalues of
    ``ss.A``."""
    lam = linear.sway_mode(ss)
    max_real = linear.max_real_part(ss)
    return {
        "sway_frequency_hz": jnp.abs(lam) / (2 * jnp.pi),
        "sway_damping_ratio": -lam.real / jnp.abs(lam),
        "linear_decay_rate_per_s": -lam.real,
        "max_real_eigenvalue_per_s": max_real,
        "static_stiffness_Nm_per_rad": linear.static_stiffness(ss),
        "stable": is_stable(max_real),
    }


def is_stable(max_real_eigenvalue: Float[Array, "*batch"]) -> Bool[Array, "*batch"]:
    """Asymptotic stability with the margin :data:`STABILITY_MARGIN` (False for NaN)."""
    return max_real_eigenvalue < -STABILITY_MARGIN
