"""Nonparametric closed-loop frequency-response functions of perturbed stance.

A periodic stimulus ``r`` (surface or visual tilt, external torque; a multisine or pseudorandom
sequence repeated over cycles of ``P`` seconds) perturbs the body under feedback control; sway
``y`` and optionally the ankle torque ``u`` are recorded (Peterka 2002; van der Kooij et al.
2005).  Each whole cycle ``c = 1..n`` gives DFTs ``R_c, Y_c, U_c`` at the harmonics ``f_k = k/P``
the stimulus excites, and the cross-spectra are averaged over cycles, ``S_xy = mean_c conj(X_c)
Y_c`` (Pintelon & Schoukens 2012, ch. 2).  The estimates are ratios of these averages:

* ``response = S_ry / S_rr`` (sway per stimulus) and ``torque = S_ru / S_rr``, with the coherence
  ``gamma^2 = |S_ry|^2 / (S_rr S_yy)``;
* ``plant = S_ry / S_ru``, the joint input-output estimate of sway per torque: noise enters
  neither cross-spectrum with the stimulus on average, so it is unbiased inside the loop;
* ``plant_direct = S_uy / S_uu``, the open-loop estimate, biased toward ``-1 / controller``
  where noise fed back through the loop dominates the torque (``docs/frequency_response.md``).

Every ratio ``H = S_zy / S_zx`` (reference z = r, or z = x = u for ``plant_direct``) comes with
a confidence disc ``|H_true - H| <= radius`` in the complex plane:
``radius^2 = F_{2, 2(n-1); confidence} S_zz s^2 / (n |S_zx|^2)``, ``s^2 = sum_c |Y_c - H X_c|^2
/ (n - 1)``.  For ``z = x`` this is ``F (1 - gamma_xy^2) S_yy / ((n - 1) S_xx)``, the region of
Bendat & Piersol (2010, Random Data, 4th ed., ch. 9: F with 2 and n - 2 degrees of freedom, n = 2
n_d for n_d averages), exact for Gaussian output noise; for ``z = r, x = u`` it is its first-order
(instrumental-variable) extension (Pintelon & Schoukens 2012, ch. 2).  The gain band is
``|H| -+ radius`` (floored at 0) and the phase band ``+- arcsin(radius / |H|)`` (180 deg where
the disc holds the origin).

The estimator is numpy and scipy (it describes recordings and is not differentiated);
:func:`model_frf` and :func:`model_frf_band` are jax, for comparison with a fitted model.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, ArrayLike, Complex, Float
from scipy.stats import f as f_distribution
from scipy.stats import norm

EXCITED_FRACTION = 1e-6
"""A harmonic is excited when its stimulus power is at least this fraction of the largest
harmonic's (an amplitude of 0.1 %); DC is never."""


def _phase_deg(response):
    return np.degrees(np.unwrap(np.angle(response)))


class Ratio(eqx.Module):
    """One frequency-response estimate and its confidence disc (module docstring).

    ``phase_deg`` is the angle of ``response`` (positive: the output leads the input), unwrapped
    along frequency from its principal value at the lowest frequency.
    """

    response: Complex[np.ndarray, " k"]
    radius: Float[np.ndarray, " k"]

    @property
    def gain(self) -> Float[np.ndarray, " k"]:
        return np.abs(self.response)

    @property
    def gain_low(self) -> Float[np.ndarray, " k"]:
        return np.maximum(self.gain - self.radius, 0.0)

    @property
    def gain_high(self) -> Float[np.ndarray, " k"]:
        return self.gain + self.radius

    @property
    def phase_deg(self) -> Float[np.ndarray, " k"]:
        return _phase_deg(self.response)

    def _half_width_deg(self):
        return np.degrees(np.arcsin(np.minimum(self.radius / self.gain, 1.0)))

    @property
    def phase_low_deg(self) -> Float[np.ndarray, " k"]:
        return self.phase_deg - self._half_width_deg()

    @property
    def phase_high_deg(self) -> Float[np.ndarray, " k"]:
        return self.phase_deg + self._half_width_deg()


class ClosedLoopFRF(eqx.Module):
    """What :func:`frf_estimate` returns.

    ``sway`` is sway per stimulus and ``coherence`` its stimulus-sway coherence;
    ``response, gain, phase_deg, gain_low, gain_high, phase_low_deg, phase_high_deg`` are
    ``sway``'s.  With a torque: ``torque`` (torque per stimulus, ``torque_coherence``),
    ``plant`` (joint input-output ``S_ry / S_ru``) and ``plant_direct`` (``S_uy / S_uu``,
    ``direct_coherence`` the torque-sway coherence); otherwise these are None.
    """

    frequency_hz: Float[np.ndarray, " k"]
    sway: Ratio
    coherence: Float[np.ndarray, " k"]
    n_cycles: int = eqx.field(static=True)
    confidence: float = eqx.field(static=True)
    torque: Ratio | None = None
    torque_coherence: Float[np.ndarray, " k"] | None = None
    plant: Ratio | None = None
    plant_direct: Ratio | None = None
    direct_coherence: Float[np.ndarray, " k"] | None = None

    response = property(lambda self: self.sway.response)
    gain = property(lambda self: self.sway.gain)
    phase_deg = property(lambda self: self.sway.phase_deg)
    gain_low = property(lambda self: self.sway.gain_low)
    gain_high = property(lambda self: self.sway.gain_high)
    phase_low_deg = property(lambda self: self.sway.phase_low_deg)
    phase_high_deg = property(lambda self: self.sway.phase_high_deg)


def _signal(name, x, length=None):
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"frf_estimate: {name} has shape {x.shape}; expected a 1-D array")
    if length is not None and x.shape[0] != length:
        raise ValueError(
            f"frf_estimate: {name} has {x.shape[0]} samples and stimulus {length}; "
            "expected arrays of the same length"
        )
    if not np.all(np.isfinite(x)):
        raise ValueError(f"frf_estimate: {name} has non-finite samples; expected finite values")
    return x


def _sample_rate(time_or_rate, length):
    if np.ndim(time_or_rate) == 0:
        fs = float(time_or_rate)
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(
                f"frf_estimate: time_or_rate = {time_or_rate!r}; expected a positive sample "
                "rate (Hz) or the sample times (s)"
            )
        return fs
    t = _signal("time_or_rate", time_or_rate, length)
    step = np.diff(t)
    dt = (t[-1] - t[0]) / (length - 1)
    if not (dt > 0 and np.all(np.abs(step - dt) <= 1e-3 * dt)):
        raise ValueError(
            "frf_estimate: time_or_rate (sample times) are not increasing uniformly; "
            "expected a constant sample interval (resample the recording)"
        )
    return 1.0 / dt


def _harmonic_index(value, unit, name, what):
    """``value`` as a whole number of ``unit`` (to 1e-3 unit), or a ValueError naming it."""
    ratio = np.asarray(value, dtype=np.float64) / unit
    whole = np.rint(ratio)
    if not np.all(np.abs(ratio - whole) <= 1e-3):
        raise ValueError(
            f"frf_estimate: {name} = {value!r} is {np.round(ratio, 4).tolist()} {what}; "
            "expected whole numbers"
        )
    return whole.astype(np.int64)


def frf_estimate(
    time_or_rate: float | Float[ArrayLike, " _N"],
    stimulus: Float[ArrayLike, " _N"],
    sway: Float[ArrayLike, " _N"],
    *,
    period_s: float,
    frequencies_hz: Float[ArrayLike, " k"] | None = None,
    torque: Float[ArrayLike, " _N"] | None = None,
    confidence: float = 0.95,
    skip_cycles: int = 0,
) -> ClosedLoopFRF:
    """Frequency responses of sway (and torque) to a periodic stimulus (module docstring).

    ``time_or_rate`` is the sample rate (Hz) or the uniformly spaced sample times (s);
    ``period_s`` must be a whole number of sample intervals.  The cycles start at the first
    sample; ``skip_cycles`` drop the first (transient) ones and a trailing partial cycle is left
    out.  ``frequencies_hz`` (harmonics of ``1 / period_s``) default to those the stimulus
    excites (``EXCITED_FRACTION``).  Any unit for the signals; gains are in their ratio.
    """
    r = _signal("stimulus", stimulus)
    length = r.shape[0]
    y = _signal("sway", sway, length)
    u = None if torque is None else _signal("torque", torque, length)
    fs = _sample_rate(time_or_rate, length)
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"frf_estimate: confidence = {confidence!r}; expected 0 < confidence < 1")
    if not (isinstance(skip_cycles, (int, np.integer)) and skip_cycles >= 0):
        raise ValueError(f"frf_estimate: skip_cycles = {skip_cycles!r}; expected an integer >= 0")
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"frf_estimate: period_s = {period_s!r}; expected a positive period (s)")
    samples = int(_harmonic_index(period_s, 1.0 / fs, "period_s", f"sample intervals at {fs} Hz"))
    n = length // samples - skip_cycles
    if samples < 2 or n < 2:
        raise ValueError(
            f"frf_estimate: period_s = {period_s} s with skip_cycles = {skip_cycles} leaves "
            f"{max(n, 0)} whole cycles of {length} samples at {fs} Hz; expected at least 2"
        )

    def cycles(x):
        x = x[skip_cycles * samples : (skip_cycles + n) * samples].reshape(n, samples)
        return np.fft.rfft(x, axis=1)

    R, Y = cycles(r), cycles(y)
    power = np.mean(np.abs(R) ** 2, axis=0)
    power[0] = 0.0
    excited = power >= EXCITED_FRACTION * power.max() if power.max() > 0 else power > 0
    if frequencies_hz is None:
        k = np.flatnonzero(excited)
        if k.size == 0:
            raise ValueError("frf_estimate: stimulus has no power at any harmonic of 1/period_s")
    else:
        k = np.atleast_1d(
            _harmonic_index(frequencies_hz, 1.0 / period_s, "frequencies_hz", "harmonics")
        )
        if k.ndim != 1 or np.any(k < 1) or np.any(k >= power.shape[0]):
            raise ValueError(
                f"frf_estimate: frequencies_hz = {frequencies_hz!r}; expected a 1-D array of "
                f"harmonics of 1/period_s between {1 / period_s} Hz and {fs / 2} Hz"
            )
        if not np.all(excited[k]):
            raise ValueError(
                "frf_estimate: stimulus has no power at frequencies_hz = "
                f"{(k[~excited[k]] / period_s).tolist()} Hz"
            )
    R, Y = R[:, k], Y[:, k]
    F = f_distribution.ppf(confidence, 2, 2 * (n - 1))

    def spectrum(a, b):
        return np.mean(np.conj(a) * b, axis=0)

    def ratio(ref, out, inp):
        """``S_ref,out / S_ref,inp`` and its disc (module docstring)."""
        h = spectrum(ref, out) / spectrum(ref, inp)
        s2 = np.sum(np.abs(out - h * inp) ** 2, axis=0) / (n - 1)
        radius = np.sqrt(F * spectrum(ref, ref).real * s2 / (n * np.abs(spectrum(ref, inp)) ** 2))
        return Ratio(h, radius)

    def coherence(a, b):
        return np.abs(spectrum(a, b)) ** 2 / (spectrum(a, a).real * spectrum(b, b).real)

    extra = {}
    if u is not None:
        U = cycles(u)[:, k]
        extra = dict(
            torque=ratio(R, U, R),
            torque_coherence=coherence(R, U),
            plant=ratio(R, Y, U),
            plant_direct=ratio(U, Y, U),
            direct_coherence=coherence(U, Y),
        )
    return ClosedLoopFRF(
        frequency_hz=k / period_s,
        sway=ratio(R, Y, R),
        coherence=coherence(R, Y),
        n_cycles=n,
        confidence=float(confidence),
        **extra,
    )


# ------------------------------------------------------------------------------ models


def model_frf(
    A: Float[ArrayLike, "n n"],
    B: Float[ArrayLike, "n m"],
    C: Float[ArrayLike, "p n"],
    D: Float[ArrayLike, "p m"] | None = None,
    *,
    frequencies_hz: Float[ArrayLike, " k"],
) -> Complex[Array, "k p m"]:
    """``G(j omega) = C (j omega I - A)^-1 B + D``, ``omega = 2 pi f``, one solve per frequency."""
    A, B, C = (jnp.asarray(x, dtype=jnp.float64) for x in (A, B, C))
    D = jnp.zeros((C.shape[0], B.shape[1])) if D is None else jnp.asarray(D, dtype=jnp.float64)
    eye = jnp.eye(A.shape[0], dtype=jnp.complex128)
    B = B.astype(jnp.complex128)

    def one(f):
        return C @ jnp.linalg.solve(2j * jnp.pi * f * eye - A, B) + D

    return jax.vmap(one)(jnp.asarray(frequencies_hz, dtype=jnp.float64))


class ModelBand(eqx.Module):
    """A model's frequency response and its delta-method band (:func:`model_frf_band`)."""

    frequency_hz: Float[Array, " k"]
    response: Complex[Array, " k"]
    gain_low: Float[Array, " k"]
    gain_high: Float[Array, " k"]
    phase_deg: Float[Array, " k"]
    phase_low_deg: Float[Array, " k"]
    phase_high_deg: Float[Array, " k"]

    @property
    def gain(self) -> Float[Array, " k"]:
        return jnp.abs(self.response)


def model_frf_band(
    make_state_space: Callable,
    params,
    covariance: Float[ArrayLike, "q q"],
    frequencies_hz: Float[ArrayLike, " k"],
    confidence: float = 0.95,
    *,
    output: int = 0,
    input: int = 0,
) -> ModelBand:
    """Band of one entry of :func:`model_frf` from a parameter covariance (delta method).

    ``make_state_space(params) -> (A, B, C, D)`` (D may be None) is differentiated with
    ``jax.jacfwd``; ``params`` is any pytree whose flattened leaves ``covariance`` describes.
    With ``J`` the Jacobian of ``(ln|G|, arg G)``, ``var = diag(J Sigma J^T)``; the gain band is
    ``|G| exp(-+ z sd_ln)`` and the phase band ``+- z sd_arg``, ``z`` the normal quantile: a
    first-order (linearised) propagation, as good as the model is linear in its parameters
    over the covariance's spread.
    """
    flat, unravel = ravel_pytree(params)
    covariance = jnp.asarray(covariance, dtype=jnp.float64)
    if covariance.shape != (flat.shape[0], flat.shape[0]):
        raise ValueError(
            f"model_frf_band: covariance of shape {covariance.shape}; expected "
            f"({flat.shape[0]}, {flat.shape[0]}), one row per flattened parameter"
        )
    freqs = jnp.asarray(frequencies_hz, dtype=jnp.float64)

    def entry(p):
        return model_frf(*make_state_space(unravel(p)), frequencies_hz=freqs)[:, output, input]

    def log_gain_phase(p):
        g = entry(p)
        return jnp.stack([jnp.log(jnp.abs(g)), jnp.angle(g)])

    jac = jax.jacfwd(log_gain_phase)(flat)
    sd = jnp.sqrt(jnp.einsum("ikq,qr,ikr->ik", jac, covariance, jac))
    z = norm.ppf(0.5 + 0.5 * confidence)
    g = entry(flat)
    phase = jnp.degrees(jnp.unwrap(jnp.angle(g)))
    return ModelBand(
        frequency_hz=freqs,
        response=g,
        gain_low=jnp.abs(g) * jnp.exp(-z * sd[0]),
        gain_high=jnp.abs(g) * jnp.exp(z * sd[0]),
        phase_deg=phase,
        phase_low_deg=phase - jnp.degrees(z * sd[1]),
        phase_high_deg=phase + jnp.degrees(z * sd[1]),
    )
