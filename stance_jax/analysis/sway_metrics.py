"""Sway metrics of a 1-D angle trace (Prieto et al. 1996), as users of force plates compute them.

For a trace ``x_k`` (rad) sampled at ``fs`` Hz, about its mean ``d_k = x_k - mean(x)``:

* ``rms`` = sqrt(mean d^2), ``mean_distance`` = mean |d| (Prieto's MDIST),
  ``range`` = max x - min x;
* ``mean_velocity`` = sum |x_{k+1} - x_k| / T, ``T = (N - 1) / fs``
  (Prieto's MVELO: path length / time);
* ``mean_frequency`` = MVELO / (4 sqrt(2) MDIST), Prieto's MFREQ for one direction (AP or ML).  For
  a sine of frequency f it is ``pi f / (2 sqrt 2) = 1.1107 f``, since MDIST = 2A/pi; the RMS form
  ``mean_frequency_rms`` = MVELO / (4 sqrt(2) RMS) is exactly f for a sine (RMS = A / sqrt 2,
  MVELO = 4 A f).  Both are reported; ``mean_frequency`` follows the paper's formula as it is
  commonly reproduced (check against the paper before quoting it as Prieto's number);
* ``median_frequency`` (F50) and ``frequency_95`` (F95): the frequencies below which 50 % and 95 %
  of the power lies, from the Welch spectrum (Hann windows of ``segment_s`` seconds, half overlap,
  detrended by the mean), the cumulative bin power (bin k spanning f_k +- df/2) interpolated
  linearly, the DC bin excluded (so within one bin, 1 / ``segment_s`` Hz, of the exact value).

Pure numpy/scipy: the metrics describe a recording or a simulated trace, they are not
differentiated.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import welch

METRICS = (
    "rms",
    "mean_distance",
    "range",
    "mean_velocity",
    "mean_frequency",
    "mean_frequency_rms",
    "median_frequency",
    "frequency_95",
)
"""The keys of :func:`sway_metrics`; angles in rad, velocities in rad/s, frequencies in Hz."""


def _check(trace, fs):
    x = np.asarray(trace, dtype=np.float64)
    if x.ndim != 1 or x.shape[0] < 8:
        raise ValueError(
            f"sway_metrics: trace of shape {x.shape}; expected a 1-D array of at least 8 samples"
        )
    if not np.all(np.isfinite(x)):
        raise ValueError(
            "sway_metrics: the trace has non-finite samples; expected finite angles (rad)"
        )
    if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
        raise ValueError(
            f"sway_metrics: sample rate {fs!r}; expected a positive finite number (Hz)"
        )
    return x


def power_fraction_frequency(freqs: np.ndarray, power: np.ndarray, fraction: float) -> float:
    """The frequency below which ``fraction`` of the power lies (cumulative power, linear
    interpolation)."""
    keep = freqs > 0
    f, p = freqs[keep], power[keep]
    half = 0.5 * (freqs[1] - freqs[0])
    edges = np.concatenate(
        [[f[0] - half], f + half]
    )  # bin k holds the power of [f_k - df/2, f_k + df/2]
    cumulative = np.concatenate([[0.0], np.cumsum(p)])
    return float(np.interp(fraction * cumulative[-1], cumulative, edges))


def sway_metrics(trace, fs: float, segment_s: float = 20.0) -> dict[str, float]:
    """Prieto et al. (1996) metrics of the angle trace ``trace`` (rad) at ``fs`` Hz (module
    docstring)."""
    x = _check(trace, fs)
    if not (math.isfinite(segment_s) and segment_s > 0):
        raise ValueError(f"sway_metrics: segment_s = {segment_s!r}; expected a positive length (s)")
    d = x - x.mean()
    duration = (x.shape[0] - 1) / fs
    rms = float(np.sqrt(np.mean(d**2)))
    mdist = float(np.mean(np.abs(d)))
    mvelo = float(np.sum(np.abs(np.diff(x))) / duration)
    nperseg = int(min(x.shape[0], round(segment_s * fs)))
    freqs, power = welch(
        d, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2, detrend="constant"
    )
    return {
        "rms": rms,
        "mean_distance": mdist,
        "range": float(x.max() - x.min()),
        "mean_velocity": mvelo,
        "mean_frequency": mvelo / (4 * math.sqrt(2) * mdist),
        "mean_frequency_rms": mvelo / (4 * math.sqrt(2) * rms),
        "median_frequency": power_fraction_frequency(freqs, power, 0.5),
        "frequency_95": power_fraction_frequency(freqs, power, 0.95),
    }
