"""Stimulus signals as values: the interface, a PRTS and a recorded signal (the multisine is in
:mod:`~stance_jax.stimulus.multisine`).

Each signal is an ``equinox.Module``: ``signal(t)``, :meth:`~AbstractSignal.rate` and
:meth:`~AbstractSignal.acceleration` are JAX functions of the time ``t`` (s, any shape), so a
signal can be jitted, vmapped over its amplitudes and differentiated.  The descriptions
(:meth:`~AbstractSignal.spectrum`, :meth:`~AbstractSignal.rms`,
:meth:`~AbstractSignal.crest_factor`, :meth:`~AbstractSignal.describe`) are NumPy functions of
a concrete signal.

**Amplitude convention.**  ``spectrum()`` returns the excited frequencies ``f_k`` (Hz) and the
complex amplitudes ``X_k`` with ``x(t) = x_0 + sum_k Re(X_k exp(2 pi i f_k t))`` over one
period: ``|X_k|`` is the amplitude of the k-th sinusoid (twice the two-sided Fourier
coefficient), ``angle(X_k)`` its phase at ``t = 0`` as a cosine.  The mean ``x_0`` is not a
line of the spectrum, and a signal lists only its excited lines (a PRTS's odd harmonics below
``1 / state_s``, a record's bins above a fraction of its largest), so the sum is exact for a
multisine and a truncation otherwise.  ``rms()`` is the root mean square about zero (a mean
counts) over one period, or over the record; ``crest_factor()`` is ``max |x| / rms()``.
"""

import abc
import math
from typing import ClassVar, final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float, Real

from .sequences import polynomial, ternary_m_sequence


def _as_float(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


def _concrete(*values) -> bool:
    """Whether every value is a number to check (not a tracer under jit/vmap/grad)."""
    return not any(isinstance(v, jax.core.Tracer) for v in values)


def _check_duration(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool)) or not (
        math.isfinite(value) and value > 0
    ):
        raise ValueError(f"{name} = {value!r} s; expected a positive finite duration")


def _piecewise_linear_rms(times: np.ndarray, values: np.ndarray) -> float:
    """The exact rms over ``[times[0], times[-1]]`` of the linear interpolant of ``values``."""
    a, b = values[:-1], values[1:]
    mean_square = np.sum(np.diff(times) * (a * a + a * b + b * b) / 3) / (times[-1] - times[0])
    return float(np.sqrt(mean_square))


class AbstractSignal(eqx.Module):
    """A signal ``x(t)`` in SI units (rad for a tilt, N m for a torque)."""

    period_s: eqx.AbstractVar[float | None]

    @abc.abstractmethod
    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        """``x(t)``."""

    @abc.abstractmethod
    def rate(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        """``dx/dt``."""

    @abc.abstractmethod
    def acceleration(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        """``d^2x/dt^2``."""

    @abc.abstractmethod
    def spectrum(self) -> tuple[Float[np.ndarray, "k"], Complex[np.ndarray, "k"]]:
        """``(f_k, X_k)``: the excited frequencies (Hz) and their complex amplitudes (module
        docstring)."""

    @abc.abstractmethod
    def rms(self) -> float:
        """The root mean square over one period (or the record)."""

    @abc.abstractmethod
    def peak(self) -> float:
        """``max |x(t)|``."""

    @abc.abstractmethod
    def parameters(self) -> dict:
        """The parameters that define the signal, as JSON values."""

    def excited_frequencies(self) -> Float[np.ndarray, "k"]:
        """The frequencies (Hz) that carry the signal's power."""
        return self.spectrum()[0]

    def crest_factor(self) -> float:
        """``peak() / rms()``: about 1.41 for a sine, 1 for a square wave; NaN for zero."""
        rms = self.rms()
        return self.peak() / rms if rms > 0 else math.nan

    def describe(self) -> dict:
        """Type, parameters, period, rms and crest factor, as JSON values."""
        return {
            "type": type(self).__name__,
            "parameters": self.parameters(),
            "period_s": self.period_s,
            "rms": self.rms(),
            "crest_factor": self.crest_factor(),
        }


@final
class PRTS(AbstractSignal):
    """Peterka's pseudorandom ternary sequence (Peterka 2002, J Neurophysiol 88:1097; Davies 1970).

    The ``N = 3^stages - 1`` states ``u_k`` in ``{-1, 0, +1}`` of a ternary m-sequence
    (:func:`~stance_jax.stimulus.sequences.ternary_m_sequence`) each last ``state_s``, so one
    cycle takes ``N state_s`` (242 x 0.25 s = 60.5 s by default); the signal repeats every cycle.

    With ``velocity=True`` (Peterka's) ``u_k`` is the velocity: the signal is its integral, a
    piecewise-linear waveform ``x(t) = x_k + r u_k (t - k state_s)`` that starts at 0 and returns
    to 0 after each cycle (the +1 and -1 states are equally many), with the constant rate ``r u_k``
    in each state; ``r`` scales its peak-to-peak range to ``peak_to_peak``.  Its mean over a cycle
    is not zero (half the position reached at mid-cycle).  With ``velocity=False`` the states are
    the position: ``x(t) = (peak_to_peak / 2) u_k``, piecewise constant.

    ``rate`` is the slope of the current state; ``acceleration`` is zero almost everywhere (the
    Dirac impulses at the state changes are left out), and for ``velocity=False`` the rate too.
    Only odd harmonics of ``1 / (N state_s)`` carry power (``u_{k+N/2} = -u_k``); ``spectrum``
    lists those below ``1 / state_s``, the first zero of the states' sinc envelope, computed
    exactly from the states' DFT (``docs/stimuli.md``).
    """

    peak_to_peak: Float[Array, ""] = eqx.field(converter=_as_float)
    state_s: float = eqx.field(static=True, default=0.25)
    stages: int = eqx.field(static=True, default=5)
    velocity: bool = eqx.field(static=True, default=True)

    @property
    def period_s(self) -> float:
        """One cycle, ``(3^stages - 1) state_s``."""
        return len(self.states()) * self.state_s

    def __check_init__(self):
        polynomial(self.stages)  # raises for unsupported stages
        _check_duration("PRTS.state_s", self.state_s)
        if not isinstance(self.velocity, bool):
            raise ValueError(f"PRTS.velocity = {self.velocity!r}; expected True or False")
        if self.peak_to_peak.shape != ():
            raise ValueError(
                f"PRTS.peak_to_peak has shape {self.peak_to_peak.shape}; expected a scalar"
            )
        if _concrete(self.peak_to_peak) and not (
            np.isfinite(self.peak_to_peak) and self.peak_to_peak > 0
        ):
            raise ValueError(
                f"PRTS.peak_to_peak = {float(self.peak_to_peak)!r}; expected a positive finite "
                "amplitude (rad for a tilt, N m for a torque)"
            )

    def states(self) -> np.ndarray:
        """The ``N`` states ``u_k`` in ``{-1, 0, +1}``."""
        return ternary_m_sequence(self.stages)

    def _nodes(self) -> tuple[np.ndarray, float]:
        """The unscaled positions at the state boundaries (``N + 1``, from 0 back to 0), and
        their range."""
        nodes = np.concatenate([[0], np.cumsum(self.states())]).astype(np.float64)
        return nodes, float(np.ptp(nodes))

    def _split(self, t) -> tuple[Array, Array]:
        """The state index of ``t`` and the time since that state began."""
        tau = jnp.mod(_as_float(t), self.period_s)
        k = jnp.clip(jnp.floor(tau / self.state_s).astype(jnp.int32), 0, len(self.states()) - 1)
        return k, tau - k * self.state_s

    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        k, since = self._split(t)
        u = jnp.asarray(self.states(), dtype=jnp.float64)
        if not self.velocity:
            return self.peak_to_peak / 2 * u[k]
        nodes, span = self._nodes()
        unscaled = jnp.asarray(nodes)[k] + u[k] * since / self.state_s
        return self.peak_to_peak / span * unscaled

    def rate(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        k, _ = self._split(t)
        u = jnp.asarray(self.states(), dtype=jnp.float64)
        if not self.velocity:
            return jnp.zeros_like(u[k])
        return self.peak_to_peak / (self._nodes()[1] * self.state_s) * u[k]

    def acceleration(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jnp.zeros_like(self._split(t)[1])

    def spectrum(self) -> tuple[Float[np.ndarray, "k"], Complex[np.ndarray, "k"]]:
        u = self.states()
        n = len(u)
        m = np.arange(1, n, 2)
        # The states' Fourier coefficients times the transform of one state's rectangle:
        # c_m = (1/N) DFT_m(u) exp(-i pi m/N) sinc(m/N) for a piecewise-constant u.
        c = np.fft.fft(u)[m] / n * np.exp(-1j * np.pi * m / n) * np.sinc(m / n)
        ptp = float(self.peak_to_peak)
        if self.velocity:
            omega = 2 * np.pi * m / self.period_s
            c = c * (ptp / (self._nodes()[1] * self.state_s)) / (1j * omega)
        else:
            c = c * ptp / 2
        return m / self.period_s, 2 * c

    def rms(self) -> float:
        ptp = float(self.peak_to_peak)
        if not self.velocity:
            return ptp / 2 * float(np.sqrt(np.mean(self.states() ** 2.0)))
        nodes, span = self._nodes()
        return ptp / span * _piecewise_linear_rms(np.arange(len(nodes)) * 1.0, nodes)

    def peak(self) -> float:
        if not self.velocity:
            return float(self.peak_to_peak) / 2
        nodes, span = self._nodes()
        return float(self.peak_to_peak) / span * float(np.max(np.abs(nodes)))

    def parameters(self) -> dict:
        return {
            "peak_to_peak": float(self.peak_to_peak),
            "state_s": self.state_s,
            "stages": self.stages,
            "velocity": self.velocity,
            "polynomial": polynomial(self.stages),
        }


@final
class RecordedSignal(AbstractSignal):
    """A sampled signal: ``values`` at strictly increasing ``times`` (s), linearly interpolated
    and held at the ends.  ``rate`` is the slope of the current segment (0 outside the record);
    ``acceleration`` is zero almost everywhere.  Not periodic (``period_s`` is None).

    ``spectrum`` takes the record, resampled onto ``n`` equally spaced times ``t_0 + j dt``,
    ``dt = (t_{n-1} - t_0) / (n - 1)`` (the samples themselves when equally spaced), as one period
    of ``n dt``: ``X_m = 2 DFT_m / n`` at ``f_m = m / (n dt)`` for ``0 < m < n / 2`` (the mean and
    the Nyquist bin excluded), phases referred to ``t_0``.  A bin counts as excited when
    ``|X_m|`` is at least ``excited_fraction`` (default 1 %) of the largest.
    """

    times: Float[Array, "n"] = eqx.field(converter=_as_float)
    values: Float[Array, "n"] = eqx.field(converter=_as_float)
    excited_fraction: float = eqx.field(static=True, default=0.01)
    period_s: ClassVar[None] = None

    def __check_init__(self):
        if self.times.ndim != 1 or self.times.shape != self.values.shape or len(self.times) < 2:
            raise ValueError(
                f"RecordedSignal times {self.times.shape}, values {self.values.shape}; expected "
                "two 1-D arrays of the same length, at least 2"
            )
        if not (0 < self.excited_fraction <= 1):
            raise ValueError(
                f"RecordedSignal.excited_fraction = {self.excited_fraction!r}; expected (0, 1]"
            )
        if _concrete(self.times, self.values):
            times, values = np.asarray(self.times), np.asarray(self.values)
            if not (np.all(np.isfinite(times)) and np.all(np.isfinite(values))):
                raise ValueError("RecordedSignal times and values must be finite numbers")
            if np.any(np.diff(times) <= 0):
                k = int(np.argmin(np.diff(times)))
                raise ValueError(
                    f"RecordedSignal.times[{k}:{k + 2}] = {times[k : k + 2]!r} s; expected "
                    "strictly increasing times"
                )

    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jnp.interp(_as_float(t), self.times, self.values)

    def rate(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        t = _as_float(t)
        slopes = jnp.diff(self.values) / jnp.diff(self.times)
        k = jnp.searchsorted(self.times, t, side="right") - 1
        inside = (k >= 0) & (k < len(slopes))
        return jnp.where(inside, slopes[jnp.clip(k, 0, len(slopes) - 1)], 0.0)

    def acceleration(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jnp.zeros_like(_as_float(t))

    def spectrum(self) -> tuple[Float[np.ndarray, "k"], Complex[np.ndarray, "k"]]:
        times, values = np.asarray(self.times), np.asarray(self.values)
        n = len(times)
        dt = (times[-1] - times[0]) / (n - 1)
        x = np.interp(times[0] + np.arange(n) * dt, times, values)
        m = np.arange(1, (n + 1) // 2)
        amplitudes = 2 * np.fft.fft(x)[m] / n
        size = np.abs(amplitudes)
        excited = (size > 0) & (size >= self.excited_fraction * np.max(size, initial=0.0))
        return m[excited] / (n * dt), amplitudes[excited]

    def rms(self) -> float:
        return _piecewise_linear_rms(np.asarray(self.times), np.asarray(self.values))

    def peak(self) -> float:
        return float(np.max(np.abs(np.asarray(self.values))))

    def parameters(self) -> dict:
        times = np.asarray(self.times)
        return {
            "samples": len(times),
            "start_s": float(times[0]),
            "end_s": float(times[-1]),
            "excited_fraction": self.excited_fraction,
        }
