"""Torque noise of the posture-control models against the analytic
Ornstein-Uhlenbeck and white-noise values, in the intensity convention of ``fit/stochastic.py``."""

import math

import equinox as eqx
import jax
import numpy as np
import pytest

from stance_jax.model.perturbation import (
    LowPassNoisePerturbation,
    SampledNoiseTorque,
    WhiteNoisePerturbation,
    lowpass_torque_noise,
    white_torque_noise,
)

SIGMA_W, CORNER, DURATION, SEEDS = 2.0, 1.0, 60.0, 160


def _batch(make, seeds=SEEDS):
    keys = jax.random.split(jax.random.key(11), seeds)
    return jax.vmap(make)(keys)


def _one_sided_psd(values, dt):
    """Periodogram (one-sided, N^2 m^2 / Hz) averaged over the rows."""
    n = values.shape[-1]
    spectrum = np.abs(np.fft.rfft(values - values.mean(axis=-1, keepdims=True), axis=-1)) ** 2
    return np.fft.rfftfreq(n, dt), 2 * dt / n * spectrum.mean(axis=0)


def _band_means(f, psd, analytic, bands):
    return [
        (psd[(f >= lo) & (f < hi)].mean(), analytic(f[(f >= lo) & (f < hi)]).mean())
        for lo, hi in bands
    ]


def test_lowpass_noise_has_the_ou_variance_autocorrelation_and_spectrum():
    noise = _batch(lambda k: lowpass_torque_noise(k, DURATION, intensity=SIGMA_W, corner_hz=CORNER))
    values, dt = np.asarray(noise.values), float(noise.dt[0])
    assert dt == pytest.approx(1 / 200) and values.shape == (SEEDS, 12001)
    a = 2 * math.pi * CORNER
    variance = SIGMA_W**2 * a / 2  # = pi f_c sigma_w^2 = 12.566 N^2 m^2
    assert values.var() == pytest.approx(variance, rel=0.04)
    assert values[:, 0].var() == pytest.approx(variance, rel=0.3)  # stationary from t = 0
    for lag_s in (0.05, 0.2, 0.5):
        lag = int(round(lag_s / dt))
        rho = np.mean(values[:, lag:] * values[:, :-lag]) / values.var()
        assert rho == pytest.approx(math.exp(-a * lag_s), abs=0.02)
    f, psd = _one_sided_psd(values, dt)
    analytic = lambda f: 2 * SIGMA_W**2 * a**2 / ((2 * np.pi * f) ** 2 + a**2)  # noqa: E731
    for measured, expected in _band_means(
        f, psd, analytic, [(0.05, 0.3), (0.8, 1.2), (2.5, 3.5), (8, 12)]
    ):
        assert measured == pytest.approx(expected, rel=0.06)


def test_white_noise_has_intensity_sigma_w():
    noise = _batch(lambda k: white_torque_noise(k, DURATION, intensity=SIGMA_W))
    values, dt = np.asarray(noise.values), float(noise.dt[0])
    assert values.var() == pytest.approx(SIGMA_W**2 / dt, rel=0.01)
    f, psd = _one_sided_psd(values, dt)
    for measured, expected in _band_means(
        f, psd, lambda f: 0 * f + 2 * SIGMA_W**2, [(0.05, 1), (1, 5), (5, 20)]
    ):
        assert measured == pytest.approx(expected, rel=0.05)
    # The integral of the interpolated torque (trapezoid of the samples, exact for the interpolant)
    # over [0, T] has variance sigma_w^2 T: white noise of intensity sigma_w.
    integral = dt * (values.sum(axis=-1) - 0.5 * (values[:, 0] + values[:, -1]))
    assert integral.var() == pytest.approx(SIGMA_W**2 * DURATION, rel=0.25)


def test_lowpass_noise_tends_to_the_white_noise_of_the_same_intensity():
    """Var int_0^T n = sigma_w^2 (T - (1 - e^{-aT}) / a) for the OU process, -> sigma_w^2 T
    (white)."""
    T = 5.0
    integral = {}
    for corner in (0.05, 2.0, 20.0):
        noise = _batch(
            lambda k: lowpass_torque_noise(k, T, intensity=SIGMA_W, corner_hz=corner), seeds=4000
        )
        v, dt = np.asarray(noise.values), float(noise.dt[0])
        integral[corner] = (dt * (v.sum(axis=-1) - 0.5 * (v[:, 0] + v[:, -1]))).var()
        a = 2 * math.pi * corner
        assert integral[corner] == pytest.approx(
            SIGMA_W**2 * (T - (1 - math.exp(-a * T)) / a), rel=0.07
        )
    assert integral[20.0] == pytest.approx(SIGMA_W**2 * T, rel=0.07)
    assert (
        integral[0.05] < 0.6 * SIGMA_W**2 * T
    )  # far from white at a low corner: the test can tell
    # The one-sided PSD far below the corner is the white noise's 2 sigma_w^2 (stochastic.py's
    # convention).
    noise = _batch(
        lambda k: lowpass_torque_noise(k, DURATION, intensity=SIGMA_W, corner_hz=50.0), seeds=40
    )
    f, psd = _one_sided_psd(np.asarray(noise.values), float(noise.dt[0]))
    assert psd[(f > 0.1) & (f < 3)].mean() == pytest.approx(2 * SIGMA_W**2, rel=0.03)


def test_noise_torques_are_values_interpolated_and_reproducible():
    key = jax.random.key(3)
    noise = lowpass_torque_noise(key, 2.0, intensity=1.5, corner_hz=0.5)
    again = LowPassNoisePerturbation(intensity=1.5, corner_hz=0.5).torque(key, 2.0)
    np.testing.assert_array_equal(np.asarray(noise.values), np.asarray(again.values))
    assert isinstance(noise, SampledNoiseTorque) and noise.values.shape == (401,)
    midway = 0.5 * (noise.values[10] + noise.values[11])
    assert float(noise(10.5 * 0.005)) == pytest.approx(float(midway), abs=1e-14)
    assert float(eqx.filter_jit(lambda m, t: m(t))(noise, 2.5)) == float(
        noise.values[-1]
    )  # held after the end
    white = WhiteNoisePerturbation(intensity=0.7).torque(key, 2.0)
    np.testing.assert_array_equal(
        np.asarray(white.values), np.asarray(white_torque_noise(key, 2.0, intensity=0.7).values)
    )
    assert LowPassNoisePerturbation(intensity=1.5, corner_hz=0.5).describe() == {
        "perturbation": "lowpass",
        "noise_torque_Nm_s05": 1.5,
        "noise_corner_hz": 0.5,
    }
    assert WhiteNoisePerturbation(intensity=0.7).describe()["noise_torque_Nm_s05"] == 0.7


@pytest.mark.parametrize(
    "make, match",
    [
        (
            lambda: lowpass_torque_noise(jax.random.key(0), 1.0, intensity=-1.0, corner_hz=1.0),
            "intensity",
        ),
        (
            lambda: lowpass_torque_noise(jax.random.key(0), 1.0, intensity=1.0, corner_hz=0.0),
            "corner_hz",
        ),
        (lambda: white_torque_noise(jax.random.key(0), math.nan, intensity=1.0), "duration"),
        (lambda: LowPassNoisePerturbation(intensity=1.0, corner_hz=-2.0), "corner_hz"),
        (lambda: WhiteNoisePerturbation(intensity=math.inf), "intensity"),
    ],
)
def test_bad_noise_options_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()
