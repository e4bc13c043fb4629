"""Internal perturbation torques of chapter 7, reproducible from a JAX PRNG key.

Both inputs are ``equinox.Module`` torques ``u(t) -> N m`` like those of
:mod:`stance_jax.model.inputs`, so they are passed as ``torque=`` to
:func:`stance_jax.simulate.solve` and batched with ``jax.vmap`` over keys (one perturbation per
sweep point).

**Where v enters.**  The thesis adds ``v = 0.01 sin(2 pi f_g t + w)`` (f_g = 0.3 Hz,
w ~ N(0, 0.5)) "into the mass-spring-damper system" without saying where.  Here v is a torque
in N m about the ankle: the external input u of (3.18), which :mod:`stance_jax.model.full` adds
to the generalised force of the shared sway angle alpha.  So it acts on the body directly,
not on a tissue length, and it enters the same channel as the linear model's input B.

**How often w is drawn.**  Drawing w once would make v a deterministic sine with a random
phase; the thesis calls v "random noise", so w is redrawn once per period of the sine
(every 1/f_g = 3.33 s) and held constant in between: the phase is piecewise constant and v
jumps (by at most 2 x 0.01 N m) at the redraw times.  ``redraw_period`` changes this
(``math.inf`` draws w once).  The phases are ``sqrt(variance) * normal(key, (n,))``.

**As a sweep option.**  A sweep draws one torque per point from that point's key; the kind of
perturbation is a value, :class:`ThesisPerturbation` or :class:`NoisePerturbation` (an
:class:`AbstractPerturbation`), whose :meth:`~AbstractPerturbation.torque` makes the torque Module.
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .inputs import AbstractTorque

THESIS_AMPLITUDE = 0.01
"""Amplitude of v, N m (section 7.2)."""
THESIS_FREQUENCY = 0.3
"""f_g, Hz (section 7.2)."""
THESIS_PHASE_VARIANCE = 0.5
"""Variance of the phase w, rad^2 (section 7.2)."""


class PhaseNoiseTorque(AbstractTorque):
    """``v(t) = amplitude sin(2 pi frequency t + w_k)`` with ``w_k = phases[floor(t / period)]``.

    The last phase is held after ``len(phases) * period``.
    """

    amplitude: Float[Array, ""]
    frequency: Float[Array, ""]
    period: Float[Array, ""]
    phases: Float[Array, "n"]

    def __call__(self, t) -> Float[Array, ""]:
        t = jnp.asarray(t, dtype=jnp.float64)
        k = jnp.clip(jnp.floor(t / self.period), 0, self.phases.shape[-1] - 1).astype(jnp.int32)
        return self.amplitude * jnp.sin(2 * jnp.pi * self.frequency * t + self.phases[k])


def thesis_perturbation(
    key: PRNGKeyArray,
    duration: float,
    *,
    amplitude: float = THESIS_AMPLITUDE,
    frequency: float = THESIS_FREQUENCY,
    variance: float = THESIS_PHASE_VARIANCE,
    redraw_period: float | None = None,
) -> PhaseNoiseTorque:
    """The chapter 7 perturbation v over ``[0, duration]`` s (see the module docstring).

    ``redraw_period`` defaults to one period of the sine, ``1 / frequency``; ``math.inf``
    draws a single phase.  ``duration`` and ``redraw_period`` fix the number of phases, so
    they must be Python numbers (vmap over ``key`` only).
    """
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} s; expected a positive finite number")
    if not (math.isfinite(frequency) and frequency > 0):
        raise ValueError(f"frequency = {frequency!r} Hz; expected a positive finite number")
    if not (math.isfinite(variance) and variance >= 0):
        raise ValueError(f"variance = {variance!r} rad^2; expected a non-negative number")
    period = 1.0 / frequency if redraw_period is None else float(redraw_period)
    if not period > 0:
        raise ValueError(f"redraw_period = {redraw_period!r} s; expected a positive number")
    n = 1 if math.isinf(period) else max(1, math.ceil(duration / period))
    phases = math.sqrt(variance) * jax.random.normal(key, (n,), dtype=jnp.float64)
    as_f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    return PhaseNoiseTorque(
        as_f64(amplitude),
        as_f64(frequency),
        as_f64(period if math.isfinite(period) else 2 * duration + 1.0),
        phases,
    )


class BandLimitedNoiseTorque(AbstractTorque):
    """A Gaussian noise torque sampled at ``times`` and linearly interpolated (N m)."""

    times: Float[Array, "n"]
    values: Float[Array, "n"]

    def __call__(self, t) -> Float[Array, ""]:
        return jnp.interp(t, self.times, self.values)


def band_limited_noise(
    key: PRNGKeyArray,
    duration: float,
    *,
    std: float = THESIS_AMPLITUDE,
    cutoff_hz: float = 1.0,
    sample_rate: float = 20.0,
) -> BandLimitedNoiseTorque:
    """Zero-mean Gaussian noise with a flat spectrum on ``(0, cutoff_hz]`` and none above.

    White Gaussian samples at ``sample_rate`` over ``[0, duration]`` are transformed with
    ``rfft``, every bin above ``cutoff_hz`` (and the mean) is zeroed, and the inverse is scaled
    so that the expected variance is ``std**2`` (Parseval: K kept bins of n samples leave a
    variance of 2K/n).  Being a linear map of Gaussians the result is Gaussian; the same key
    always gives the same torque.  Between samples the torque is interpolated linearly, so
    ``sample_rate`` should be several times ``cutoff_hz`` (checked: at least 2x).
    """
    for name, value in (
        ("duration", duration),
        ("cutoff_hz", cutoff_hz),
        ("sample_rate", sample_rate),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r}; expected a positive finite number")
    if not (math.isfinite(std) and std >= 0):
        raise ValueError(f"std = {std!r} N m; expected a non-negative number")
    if sample_rate < 2 * cutoff_hz:
        raise ValueError(
            f"sample_rate = {sample_rate!r} Hz must be at least twice cutoff_hz = {cutoff_hz!r} Hz"
        )
    n = int(round(duration * sample_rate)) + 1
    frequencies = np.fft.rfftfreq(n, 1.0 / sample_rate)
    keep = (frequencies > 0) & (frequencies <= cutoff_hz)
    kept = int(np.sum(keep))
    if kept == 0:
        raise ValueError(
            f"cutoff_hz = {cutoff_hz!r} Hz is below the frequency resolution "
            f"1/duration = {1 / duration:.3g} Hz; nothing would be left"
        )
    white = jax.random.normal(key, (n,), dtype=jnp.float64)
    spectrum = jnp.where(keep, jnp.fft.rfft(white), 0.0)
    values = std * math.sqrt(n / (2 * kept)) * jnp.fft.irfft(spectrum, n)
    return BandLimitedNoiseTorque(jnp.arange(n, dtype=jnp.float64) / sample_rate, values)


class AbstractPerturbation(eqx.Module):
    """A random input torque, drawn afresh for every sweep point from its PRNG key."""

    name: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def torque(self, key: PRNGKeyArray, duration: float) -> eqx.Module:
        """The torque ``u(t)`` (N m, about both ankles) over ``[0, duration]`` s drawn from
        ``key``."""

    def describe(self) -> dict:
        """The options as JSON (a sweep's metadata; a subclass with options adds them)."""
        return {"perturbation": self.name}


class ThesisPerturbation(AbstractPerturbation):
    """The chapter 7 perturbation v of :func:`thesis_perturbation`, with the thesis' amplitude,
    frequency and phase variance."""

    name: ClassVar[str] = "thesis"

    def torque(self, key: PRNGKeyArray, duration: float) -> PhaseNoiseTorque:
        return thesis_perturbation(key, duration)


class NoisePerturbation(AbstractPerturbation):
    """Band-limited Gaussian noise of ``std`` N m on ``(0, cutoff_hz]``
    (:func:`band_limited_noise`), sampled at ten times the cutoff and at least 20 Hz."""

    std: float = eqx.field(static=True, default=THESIS_AMPLITUDE)
    cutoff_hz: float = eqx.field(static=True, default=1.0)
    name: ClassVar[str] = "noise"

    def __check_init__(self):
        if not (isinstance(self.std, (int, float)) and math.isfinite(self.std) and self.std >= 0):
            raise ValueError(f"std = {self.std!r} N m; expected a non-negative number")
        if not (
            isinstance(self.cutoff_hz, (int, float))
            and math.isfinite(self.cutoff_hz)
            and self.cutoff_hz > 0
        ):
            raise ValueError(
                f"cutoff_hz = {self.cutoff_hz!r} Hz; expected a positive finite number"
            )

    def torque(self, key: PRNGKeyArray, duration: float) -> BandLimitedNoiseTorque:
        return band_limited_noise(
            key,
            duration,
            std=self.std,
            cutoff_hz=self.cutoff_hz,
            sample_rate=max(20.0, 10 * self.cutoff_hz),
        )

    def describe(self) -> dict:
        return {
            "perturbation": self.name,
            "noise_std_Nm": float(self.std),
            "noise_cutoff_hz": float(self.cutoff_hz),
        }


# ------------------------------------------------------- torque noise of the posture-control models


def _noise_grid(duration: float, sample_rate: float) -> tuple[int, float]:
    for name, value in (("duration", duration), ("sample_rate", sample_rate)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r}; expected a positive finite number")
    return int(math.ceil(duration * sample_rate)) + 1, 1.0 / sample_rate


def _check_intensity(intensity) -> None:
    if not (isinstance(intensity, (int, float)) and math.isfinite(intensity) and intensity >= 0):
        raise ValueError(
            f"intensity = {intensity!r} N m s^0.5; expected a non-negative finite number"
        )


def _check_corner(corner_hz) -> None:
    if not (isinstance(corner_hz, (int, float)) and math.isfinite(corner_hz) and corner_hz > 0):
        raise ValueError(f"corner_hz = {corner_hz!r} Hz; expected a positive finite number")


class SampledNoiseTorque(AbstractTorque):
    """A noise torque sampled every ``dt`` s from ``t = 0`` (``values``, N m), linearly interpolated
    and held after the last sample; ``kind`` says how it was drawn (``"white"`` or
    ``"lowpass"``)."""

    dt: Float[Array, ""]
    values: Float[Array, "n"]
    kind: str = eqx.field(static=True, default="white")

    def __call__(self, t) -> Float[Array, ""]:
        times = self.dt * jnp.arange(self.values.shape[-1], dtype=jnp.float64)
        return jnp.interp(t, times, self.values)


def white_torque_noise(
    key: PRNGKeyArray, duration: float, *, intensity: float, sample_rate: float = 200.0
) -> SampledNoiseTorque:
    """White torque noise of intensity ``intensity`` = sigma_w (N m s^0.5),
    ``E w(t) w(s) = sigma_w^2 delta(t - s)``: the convention of ``fit/stochastic.py`` (two-sided PSD
    sigma_w^2, one-sided 2 sigma_w^2).

    Drawn as independent ``N(0, sigma_w^2 / dt)`` samples every ``dt = 1 / sample_rate`` s, so that
    the integral over ``[0, T]`` has variance ``sigma_w^2 T`` and the spectrum is flat well below
    ``sample_rate`` (the linear interpolation rolls it off as ``sinc^4(f dt)``).
    """
    _check_intensity(intensity)
    n, dt = _noise_grid(duration, sample_rate)
    values = intensity / math.sqrt(dt) * jax.random.normal(key, (n,), dtype=jnp.float64)
    return SampledNoiseTorque(jnp.asarray(dt, dtype=jnp.float64), values, "white")


def lowpass_torque_noise(
    key: PRNGKeyArray,
    duration: float,
    *,
    intensity: float,
    corner_hz: float,
    sample_rate: float | None = None,
) -> SampledNoiseTorque:
    """First-order low-pass torque noise (Maurer & Peterka 2005): white noise of intensity sigma_w
    (N m s^0.5, as :func:`white_torque_noise`) through ``H(s) = a / (s + a)``,
    ``a = 2 pi corner_hz``.

    That is the Ornstein-Uhlenbeck process ``dn = -a n dt + a sigma_w dW`` =
    ``-a n dt + sqrt(2 a var) dW`` with stationary variance
    ``var = a sigma_w^2 / 2 = pi corner_hz sigma_w^2``, autocorrelation ``var exp(-a |t|)`` and
    two-sided PSD ``sigma_w^2 a^2 / (omega^2 + a^2)``: for ``omega << a`` it is the white noise of
    intensity sigma_w (the white-noise limit, ``corner_hz -> inf``).  It is sampled exactly on a
    grid of ``dt = 1 / sample_rate`` (default ``max(200, 20 corner_hz)`` Hz): ``n_0 ~ N(0, var)``
    (stationary from the start), ``n_{k+1} = e^{-a dt} n_k + sqrt(var (1 - e^{-2 a dt})) xi_k``, and
    interpolated linearly in between.
    """
    _check_intensity(intensity)
    _check_corner(corner_hz)
    n, dt = _noise_grid(
        duration, max(200.0, 20.0 * corner_hz) if sample_rate is None else sample_rate
    )
    a = 2 * math.pi * corner_hz
    std, decay = intensity * math.sqrt(a / 2), math.exp(-a * dt)
    xi = jax.random.normal(key, (n,), dtype=jnp.float64)

    def step(previous, x):
        current = decay * previous + std * math.sqrt(1 - decay**2) * x
        return current, current

    first = std * xi[0]
    _, rest = jax.lax.scan(step, first, xi[1:])
    return SampledNoiseTorque(
        jnp.asarray(dt, dtype=jnp.float64), jnp.concatenate([first[None], rest]), "lowpass"
    )


class WhiteNoisePerturbation(AbstractPerturbation):
    """White torque noise of ``intensity`` sigma_w N m s^0.5 (:func:`white_torque_noise`)."""

    intensity: float = eqx.field(static=True, default=1.0)
    sample_rate: float = eqx.field(static=True, default=200.0)
    name: ClassVar[str] = "white"

    def __check_init__(self):
        _check_intensity(self.intensity)
        _noise_grid(1.0, self.sample_rate)

    def torque(self, key: PRNGKeyArray, duration: float) -> SampledNoiseTorque:
        return white_torque_noise(
            key, duration, intensity=self.intensity, sample_rate=self.sample_rate
        )

    def describe(self) -> dict:
        return {
            "perturbation": self.name,
            "noise_torque_Nm_s05": float(self.intensity),
            "noise_sample_rate_hz": float(self.sample_rate),
        }


class LowPassNoisePerturbation(AbstractPerturbation):
    """First-order low-pass torque noise of ``intensity`` sigma_w N m s^0.5 and corner ``corner_hz``
    (:func:`lowpass_torque_noise`)."""

    intensity: float = eqx.field(static=True, default=1.0)
    corner_hz: float = eqx.field(static=True, default=1.0)
    name: ClassVar[str] = "lowpass"

    def __check_init__(self):
        _check_intensity(self.intensity)
        _check_corner(self.corner_hz)

    def torque(self, key: PRNGKeyArray, duration: float) -> SampledNoiseTorque:
        return lowpass_torque_noise(
            key, duration, intensity=self.intensity, corner_hz=self.corner_hz
        )

    def describe(self) -> dict:
        return {
            "perturbation": self.name,
            "noise_torque_Nm_s05": float(self.intensity),
            "noise_corner_hz": float(self.corner_hz),
        }
