"""Sway metrics (Prieto et al. 1996) against analytic signals: a sine, two sines, band-limited white
noise (flat spectrum: F50 and F95 at 50 % and 95 % of the band), and bad input."""

import math

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt, sosfreqz

from stance_jax.analysis.sway_metrics import sway_metrics

FS = 100.0


def test_sine():
    A, f = 0.01, 0.4
    t = np.arange(0, 100, 1 / FS)  # 40 whole periods
    m = sway_metrics(0.003 + A * np.sin(2 * np.pi * f * t), FS)
    np.testing.assert_allclose(m["rms"], A / math.sqrt(2), rtol=1e-4)
    np.testing.assert_allclose(m["mean_distance"], 2 * A / math.pi, rtol=1e-4)
    np.testing.assert_allclose(m["range"], 2 * A, rtol=1e-4)
    np.testing.assert_allclose(m["mean_velocity"], 4 * A * f, rtol=1e-3)
    np.testing.assert_allclose(m["mean_frequency_rms"], f, rtol=1e-3)
    np.testing.assert_allclose(m["mean_frequency"], math.pi * f / (2 * math.sqrt(2)), rtol=1e-3)
    # Welch bins of 0.05 Hz; a Hann window spreads a line over its bin and the two beside it (power
    # 1/4 each): F50 is at the line by symmetry, F95 1.2 bins above it (0.5 + 0.117/0.167 of a bin).
    np.testing.assert_allclose(m["median_frequency"], f, atol=1e-6)
    np.testing.assert_allclose(m["frequency_95"], f + 1.2 * 0.05, atol=2e-3)


def test_two_sines_split_the_power():
    t = np.arange(0, 200, 1 / FS)
    # 80 % of the power at 0.2 Hz, 20 % at 1.5 Hz: F50 at 0.2 Hz, F95 at 1.5 Hz.
    x = math.sqrt(0.8) * np.sin(2 * np.pi * 0.2 * t) + math.sqrt(0.2) * np.sin(2 * np.pi * 1.5 * t)
    m = sway_metrics(1e-3 * x, FS)
    np.testing.assert_allclose(m["rms"], 1e-3 * math.sqrt(0.5), rtol=1e-3)
    np.testing.assert_allclose(m["median_frequency"], 0.2, atol=0.05)
    np.testing.assert_allclose(m["frequency_95"], 1.5, atol=0.05)


def test_band_limited_white_noise():
    rng = np.random.default_rng(3)
    band = 2.0
    sos = butter(12, band, fs=FS, output="sos")
    x = 1e-3 * sosfiltfilt(sos, rng.standard_normal(int(600 * FS)))
    m = sway_metrics(x, FS)
    # White noise through the zero-phase filter: power |H(f)|^4; F50 and F95 from that analytic
    # spectrum.
    f, h = sosfreqz(sos, worN=200000, fs=FS)
    cumulative = np.cumsum(np.abs(h) ** 4)
    for key, fraction in (("median_frequency", 0.5), ("frequency_95", 0.95)):
        exact = np.interp(fraction * cumulative[-1], cumulative, f)
        np.testing.assert_allclose(m[key], exact, atol=0.05)  # one Welch bin
    np.testing.assert_allclose(m["rms"], np.std(x), rtol=1e-9)
    # Gaussian trace: mean |d| = sqrt(2/pi) rms; the two mean frequencies differ by that factor.
    np.testing.assert_allclose(m["mean_distance"], math.sqrt(2 / math.pi) * m["rms"], rtol=0.02)
    np.testing.assert_allclose(
        m["mean_frequency"] / m["mean_frequency_rms"], m["rms"] / m["mean_distance"]
    )


@pytest.mark.parametrize(
    "trace, fs, match",
    [
        (np.zeros((3, 10)), FS, "1-D"),
        (np.array([0.0, np.nan] * 8), FS, "non-finite"),
        (np.zeros(100), -1.0, "sample rate"),
        (np.zeros(4), FS, "at least 8"),
    ],
)
def test_bad_input(trace, fs, match):
    with pytest.raises(ValueError, match=match):
        sway_metrics(trace, fs)
