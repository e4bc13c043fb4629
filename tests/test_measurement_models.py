"""Measurement models of stochastic fits (fit.measurement): the likelihood with the readers'
smooth error against the dense Gaussian density of the same model, the error's intensity recovered
from synthetic traces, and the fits the readers' recordings need (a small passive stiffness under
feedback, a 15 s recording)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.stats

from fit import ControlGain, Nuisance, ParameterSpace, Scale, StochasticObjective, fit_trace
from fit.active import feedback_model
from fit.derived import gravitational_stiffness, passive_elastic_stiffness
from fit.kalman import discretise, sway_prior
from fit.measurement import FORCEPLATE_RATE, SmoothMeasurement, WhiteMeasurement, for_trace
from fit.stochastic import StochasticData
from helpers import linear_trace
from stance_jax.cli import main
from stance_jax.io import write_csv_trace
from stance_jax.io.trace import Trace
from stance_jax.model.control import DelayedPD
from stance_jax.verification.noise_driven import simulate_noise_driven

FREE = [Scale("stiffness"), Scale("damping")]
NUISANCES = [Nuisance("noise_torque"), Nuisance("measurement_noise")]


def _error_autocovariance(sigma, omega, zeta, lag):
    """Stationary autocovariance of ``e'' + 2 zeta omega e' + omega^2 e = q w`` of variance
    ``sigma^2``: ``(1 + omega tau) e^{-omega tau}`` (critical) or
    ``e^{-zeta omega tau} (cos w_d tau + zeta omega / w_d sin w_d tau)`` (underdamped)."""
    tau = np.abs(lag)
    if zeta == 1.0:
        return sigma**2 * (1 + omega * tau) * np.exp(-omega * tau)
    wd = omega * np.sqrt(1 - zeta**2)
    return (
        sigma**2
        * np.exp(-zeta * omega * tau)
        * (np.cos(wd * tau) + zeta * omega / wd * np.sin(wd * tau))
    )


def _sway_covariance(Ad, Qd, x0, P0, n):
    """Mean and covariance of ``x[0]`` at the samples: ``Cov(x_k, x_l) = Ad^(k-l) P_l``."""
    m, P = np.asarray(x0), np.asarray(P0)
    mean, cov = np.empty(n), np.empty((n, n))
    for l in range(n):  # noqa: E741
        mean[l], c = m[0], P
        for k in range(l, n):
            cov[k, l] = cov[l, k] = c[0, 0]
            c = Ad @ c
        m, P = Ad @ m, Ad @ P @ Ad.T + Qd
    return mean, cov


@pytest.mark.parametrize("fmt", ["forceplate", "mocap"])
def test_smooth_measurement_likelihood_is_the_dense_gaussian_density(thesis, fmt):
    """The Kalman NLL of sway plus the reader's smooth error (the error's states appended) equals
    ``-log N(y; m, Sigma_sway + Sigma_error)``, the error's covariance from its closed-form
    autocovariance (to 1e-10)."""
    dt, n = 0.05 if fmt == "mocap" else 0.1, 50
    rng = np.random.default_rng(3)
    trace = Trace(
        np.arange(n) * dt,
        1e-3 * np.cumsum(rng.normal(size=n)),
        "short",
        {"format": fmt, "lowpass_hz": 10.0},
    )
    objective = StochasticObjective.from_trace(trace).bind(ParameterSpace(FREE + NUISANCES))
    objective = dataclasses.replace(objective, burn_in=0)
    measurement = objective.measurement
    assert isinstance(measurement, SmoothMeasurement)
    v = np.array([1.1, 9.0, 1.3, 4e-4])
    u = objective.space.to_internal(dict(zip(objective.space.names, v)))
    sde = objective.sde(jnp.asarray(v))
    Ad, Qd = (np.asarray(x) for x in discretise(sde, v[2], dt))
    mean, cov = _sway_covariance(Ad, Qd, *sway_prior(objective.data), n)
    lags = dt * (np.arange(n)[:, None] - np.arange(n)[None, :])
    omega, zeta = float(measurement.omega), float(measurement.zeta)
    cov += _error_autocovariance(v[3], omega, zeta, lags)
    dense = scipy.stats.multivariate_normal(mean, cov).logpdf(np.asarray(objective.data.y))
    assert float(objective.value(jnp.asarray(u))) == pytest.approx(-dense, rel=1e-10)
    # the white model of the same SD gives another density (mocap's error at 20 Hz is near white)
    white = dataclasses.replace(objective, measurement=WhiteMeasurement())
    assert abs(float(white.value(jnp.asarray(u))) + dense) > (1.0 if fmt == "forceplate" else 0.05)


def test_readers_pick_their_measurement_model():
    t, y = np.arange(10) * 0.01, np.zeros(10)
    plate = for_trace(Trace(t, y, "p", {"format": "forceplate", "lowpass_hz": 10.0}))
    assert float(plate.omega) == FORCEPLATE_RATE and float(plate.zeta) == 1.0
    mocap = for_trace(Trace(t, y, "m", {"format": "mocap", "lowpass_hz": 10.0}))
    assert float(mocap.omega) == pytest.approx(2 * np.pi * 10.0)
    assert isinstance(for_trace(Trace(t, y, "m", {"format": "mocap"})), WhiteMeasurement)
    assert isinstance(for_trace(Trace(t, y, "s")), WhiteMeasurement)


def test_smooth_measurement_spectrum_integrates_to_its_variance():
    """The one-sided PSD of the error integrates to ``sigma_v^2`` (Parseval)."""
    f = np.linspace(0.0, 2000.0, 2_000_001)
    for m in (SmoothMeasurement(FORCEPLATE_RATE, 1.0), SmoothMeasurement(62.8, 1 / np.sqrt(2))):
        psd = np.asarray(m.psd(3e-4, 0.01, jnp.asarray(f)))
        assert scipy.integrate.trapezoid(psd, f) == pytest.approx(9e-8, rel=1e-3)


def _smooth_error(sigma, omega, zeta, dt, n, seed):
    """Exact samples of the stationary error process from its closed-form autocovariance
    (Cholesky of the Toeplitz covariance; independent of the filter's discretisation)."""
    cov = _error_autocovariance(sigma, omega, zeta, dt * np.arange(n))
    L = np.linalg.cholesky(scipy.linalg.toeplitz(cov) + 1e-12 * sigma**2 * np.eye(n))
    return L @ np.random.default_rng(seed).normal(size=n)


def test_forceplate_error_intensity_is_recovered(thesis):
    """Sway of the full 18-state model (stiffness 0.3, damping 5, sway SD ~6e-3 rad) plus the force
    plate's smooth error of SD 3e-4 rad: the passive fit with the reader's measurement model, from
    a start near the truth, recovers the stiffness and the error's SD within 3 standard errors."""
    dt, n, sigma = 0.05, 1200, 3e-4
    key = jax.random.PRNGKey(11)
    sway = np.asarray(simulate_noise_driven(thesis.scaled(0.3, 5.0), 0.5, 0.0, dt, n, key))
    y = sway + _smooth_error(sigma, FORCEPLATE_RATE, 1.0, dt, n, 5)
    trace = Trace(np.arange(n) * dt, y, "force-plate-like", {"format": "forceplate"})
    start = {"stiffness_scale": 0.3, "damping_scale": 5.0}
    r = fit_trace(trace, FREE, objective="stochastic", start=start)
    assert r.converged, r.message
    assert r.options["measurement"]["kind"] == "second-order"
    for name, truth in (("measurement_noise", sigma), ("stiffness_scale", 0.3)):
        assert abs(r.estimates[name] - truth) < 3 * r.std_errors[name], (name, r.estimates)
    assert r.std_errors["measurement_noise"] < 0.3 * sigma


def _closed_loop_trace(base, passive_mgh, kp_mgh, seconds, seed):
    """A closed loop (quasi-static plant, DelayedPD of K_p ``kp_mgh`` m g h, K_d 250 N m s/rad,
    tau 0.15 s, white torque noise 3 N m s^1/2) with passive stiffness ``passive_mgh`` m g h,
    sampled exactly at 20 Hz, plus white measurement noise 1e-4 rad."""
    mgh = float(gravitational_stiffness(base))
    scale = passive_mgh * mgh / float(passive_elastic_stiffness(base))
    free = [Scale("stiffness"), *(ControlGain(g) for g in ("stiffness", "damping", "delay"))]
    model, noise = feedback_model(free, DelayedPD(kp_mgh * mgh, 250.0, 0.15))
    data = StochasticData(jnp.zeros(4), jnp.asarray(0.05), jnp.ones(4))
    objective = StochasticObjective(ParameterSpace(free), base, data, model=model, noise=noise)
    sde = objective.sde(jnp.asarray([scale, kp_mgh * mgh, 250.0, 0.15]))
    n = int(seconds / 0.05)
    y = linear_trace(sde, 3.0, 1e-4, 0.05, n, seed)
    return Trace(np.arange(n) * 0.05, y, f"closed loop, passive {passive_mgh} m g h")


@pytest.mark.slow
def test_small_passive_stiffness_gives_the_total_and_says_the_split_is_the_priors(
    thesis, tmp_path, capsys
):
    """Passive 0.3 m g h, K_p 0.85 m g h, fitted as a new user would (stance fit ... --controller
    pd --free stiffness_scale,control_stiffness,control_damping,control_delay): the log-normal
    prior keeps the passive share interior, the fit converges, the total is within 2 SE of 1.15
    m g h and the report says the split is the prior's."""
    trace = _closed_loop_trace(thesis, 0.3, 0.85, 240.0, 7)
    path = write_csv_trace(trace, tmp_path / "small_passive.csv")
    free = "stiffness_scale,control_stiffness,control_damping,control_delay"
    code = main(
        ["fit", str(path), "--objective", "stochastic", "--controller", "pd"]
        + ["--free", free, "--json"]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out["message"]
    total = out["derived"]["total"]
    assert abs(total["per_mgh"] - 1.15) < 2 * total["std_error_per_mgh"], total
    assert out["derived"]["passive_elastic"]["per_mgh"] > 0.05
    assert "the prior's" in out["derived"]["split"]


@pytest.mark.slow
def test_a_15_s_recording_is_fitted_or_says_which_groups_it_cannot_determine(
    shared_data, tmp_path, capsys
):
    """The first 15 s of a shared force-plate trial, the default stochastic fit: exit 0 with
    finite standard errors or the passive model shown to be the wrong one (fit.model_check), or
    exit 1 naming the groups the data do not bound (no crash)."""
    source = shared_data / "forceplate"
    lines = (source / "control_0_trial_0.tsv").read_text().splitlines()
    (tmp_path / "control_0_trial_0.tsv").write_text("\n".join(lines[:1501]) + "\n")
    (tmp_path / "heights_m.tsv").write_text((source / "heights_m.tsv").read_text())
    path = tmp_path / "control_0_trial_0.tsv"
    code = main(["fit", str(path), "--format", "forceplate", "--objective", "stochastic"])
    captured = capsys.readouterr()
    groups = ("stiffness_scale", "damping_scale", "noise_torque", "measurement_noise")
    if code == 0 and "does not describe this recording" in captured.out:
        named = [g for g in groups if g in captured.out]
        assert named and "delta AIC -" in captured.out, captured.out
    elif code == 0:
        assert "+/- inf" not in captured.out and "NOT CONVERGED" not in captured.out
    else:
        assert code == 1 and "internal error" not in captured.err
        named = [g for g in groups if g in captured.err.split("error:")[-1]]
        assert named and "did not converge" in captured.err, captured.err
