"""A multisine: a sum of cosines at chosen harmonics, and its design (Schroeder 1970)."""

import math
from typing import Literal, final

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float, Real

from .signals import AbstractSignal, _as_float, _check_duration, _concrete


def schroeder_phases(amplitudes: Float[np.ndarray, "k"]) -> Float[np.ndarray, "k"]:
    """Schroeder's low-crest-factor phases (Schroeder 1970, IEEE Trans Inf Theory 16:85):
    ``phi_k = -2 pi sum_{l<k} (k - l) p_l`` for the lines ``k = 0, 1, ...`` in increasing
    frequency with power fractions ``p_l = a_l^2 / sum a^2``; for ``K`` equal amplitudes
    ``phi_k = -pi k (k + 1) / K``.  The lag is in the line index, not the harmonic number: with
    odd harmonics only the signal is antiperiodic (its second half-period the negated first) and
    the index form sweeps each half-period once (crest factor 1.82 for 59 flat odd lines, 2.26
    with the harmonic number)."""
    p = np.asarray(amplitudes, dtype=np.float64) ** 2
    k = np.arange(len(p))
    lags = np.clip(k[:, None] - k[None, :], 0, None)  # k - l for l < k, else 0
    return -2 * np.pi * lags @ (p / p.sum())


@final
class Multisine(AbstractSignal):
    """``x(t) = sum_k a_k cos(2 pi m_k t / period_s + phi_k)``: lines at the harmonics ``m_k`` of
    ``1 / period_s`` (Pintelon & Schoukens 2012, *System Identification*, ch. 5; the stimuli of
    Pasma et al. 2017, JNER 14:97).  :meth:`design` chooses the lines, amplitudes and phases.

    ``amplitudes`` (``a_k``, non-negative) and ``phases`` (``phi_k``, rad) are arrays, so a batch
    of multisines is a vmap over them; ``harmonics`` (strictly increasing positive integers) and
    ``period_s`` are static.  The rms is exactly ``sqrt(sum a_k^2 / 2)``; the peak is found on a
    grid of 64 points per period of the highest line (at least 16384 per period).
    """

    period_s: float = eqx.field(static=True)
    harmonics: tuple[int, ...] = eqx.field(
        static=True, converter=lambda m: tuple(np.atleast_1d(m).tolist())
    )
    amplitudes: Float[Array, "k"] = eqx.field(converter=_as_float)
    phases: Float[Array, "k"] = eqx.field(converter=_as_float)

    def __check_init__(self):
        _check_duration("Multisine.period_s", self.period_s)
        m = np.asarray(self.harmonics)
        integers = all(isinstance(h, int) and not isinstance(h, bool) for h in self.harmonics)
        if len(m) == 0 or not integers or np.any(m < 1) or np.any(np.diff(m) <= 0):
            raise ValueError(
                f"Multisine.harmonics = {self.harmonics!r}; expected strictly increasing positive "
                "integers (the lines are at harmonics / period_s)"
            )
        for name, value in (("amplitudes", self.amplitudes), ("phases", self.phases)):
            if value.shape[-1:] != (len(m),):
                raise ValueError(
                    f"Multisine.{name} has shape {value.shape}; expected ({len(m)},), one per "
                    "harmonic"
                )
        if _concrete(self.amplitudes, self.phases) and not (
            np.all(np.isfinite(self.phases))
            and np.all(np.isfinite(self.amplitudes))
            and np.all(np.asarray(self.amplitudes) >= 0)
        ):
            raise ValueError(
                f"Multisine amplitudes {np.asarray(self.amplitudes)!r} and phases "
                f"{np.asarray(self.phases)!r}; expected finite values, amplitudes non-negative"
            )

    @classmethod
    def design(
        cls,
        period_s: float,
        f_min: float,
        f_max: float,
        *,
        lines: Literal["odd", "all"] = "odd",
        slope: float = 0.0,
        rms: float = 1.0,
        phases: Literal["schroeder", "random"] = "schroeder",
        seed: int | None = None,
    ) -> "Multisine":
        """The multisine of the harmonics of ``1 / period_s`` in ``[f_min, f_max]`` (Hz), odd ones
        only (``lines="odd"``: even harmonics stay free to show nonlinear distortion) or all, with
        amplitudes ``a_k`` proportional to ``f_k^slope`` scaled to ``rms`` (SI units), and
        ``phases`` by Schroeder's formula (:func:`schroeder_phases`) or uniform on ``[0, 2 pi)``
        from ``numpy.random.default_rng(seed)`` (``seed`` required)."""
        _check_duration("Multisine.design period_s", period_s)
        if not (0 < f_min < f_max and math.isfinite(f_max)):
            raise ValueError(
                f"f_min = {f_min!r} Hz, f_max = {f_max!r} Hz; expected 0 < f_min < f_max < inf"
            )
        if lines not in ("odd", "all"):
            raise ValueError(f"lines = {lines!r}; expected 'odd' or 'all'")
        if not (math.isfinite(rms) and rms > 0 and math.isfinite(slope)):
            raise ValueError(f"rms = {rms!r}, slope = {slope!r}; expected rms > 0, both finite")
        m = np.arange(math.ceil(f_min * period_s - 1e-9), math.floor(f_max * period_s + 1e-9) + 1)
        m = m[(m >= 1) & ((m % 2 == 1) if lines == "odd" else True)]
        if len(m) == 0:
            raise ValueError(
                f"no {'odd ' if lines == 'odd' else ''}harmonic of 1/{period_s!r} s lies in "
                f"[{f_min!r}, {f_max!r}] Hz; expected at least one line"
            )
        a = (m / period_s) ** slope
        a = a * rms * math.sqrt(2) / np.sqrt(np.sum(a**2))
        if phases == "schroeder":
            phi = schroeder_phases(a)
        elif phases == "random":
            if seed is None:
                raise ValueError("phases='random' needs a seed (an integer), for reproducibility")
            phi = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(m))
        else:
            raise ValueError(f"phases = {phases!r}; expected 'schroeder' or 'random'")
        return cls(period_s, m, a, phi)

    def _arguments(self, t) -> tuple[Array, Array]:
        omega = 2 * np.pi * np.asarray(self.harmonics) / self.period_s
        return _as_float(t)[..., None] * omega + self.phases, jnp.asarray(omega)

    def __call__(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        arg, _ = self._arguments(t)
        return jnp.sum(self.amplitudes * jnp.cos(arg), axis=-1)

    def rate(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        arg, omega = self._arguments(t)
        return -jnp.sum(self.amplitudes * omega * jnp.sin(arg), axis=-1)

    def acceleration(self, t: Real[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        arg, omega = self._arguments(t)
        return -jnp.sum(self.amplitudes * omega**2 * jnp.cos(arg), axis=-1)

    def frequencies(self) -> Float[np.ndarray, "k"]:
        """The lines' frequencies, Hz."""
        return np.asarray(self.harmonics) / self.period_s

    def spectrum(self) -> tuple[Float[np.ndarray, "k"], Complex[np.ndarray, "k"]]:
        return self.frequencies(), np.asarray(self.amplitudes) * np.exp(
            1j * np.asarray(self.phases)
        )

    def rms(self) -> float:
        return float(np.sqrt(np.sum(np.asarray(self.amplitudes) ** 2) / 2))

    def peak(self) -> float:
        n = max(16384, 64 * self.harmonics[-1])
        return float(np.max(np.abs(np.asarray(self(np.arange(n) * (self.period_s / n))))))

    def parameters(self) -> dict:
        return {
            "period_s": self.period_s,
            "frequencies_hz": self.frequencies().tolist(),
            "amplitudes": np.asarray(self.amplitudes).tolist(),
            "phases_rad": np.asarray(self.phases).tolist(),
        }
