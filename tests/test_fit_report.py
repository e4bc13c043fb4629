"""What a stochastic fit reports beside its likelihood: sway metrics of the
model against the recording, the noise floor of the spectral misfit, and the figure.

* the model's RMS over its replicates equals the analytic stationary SD of an Ornstein-Uhlenbeck
  process and of a damped oscillator (plus the measurement noise) within 3 replicate SEs;
* the model's metrics at the truth agree with those of recordings simulated here by Euler-Maruyama;
* an unstable model gets no numbers, a reason instead;
* Welch's equivalent degrees of freedom equal the scatter of simulated Welch estimates, and the
  floor equals the measured mean-square misfit of the TRUE spectrum over many simulated traces;
* a fit carries both, computed from the full-rate recording, and they survive save/load;
* the figure's curves and bars are the result's numbers.
"""

import copy
import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov
from scipy.signal import lfilter, welch
from scipy.special import digamma, polygamma

from fit import ControlGain, FitResult, Nuisance, Scale, fit_trace
from fit.goodness import exact_samples, log10_chi2_rms, spectrum_floor, sway_comparison, welch_dof
from fit.groups import ParameterSpace
from fit.kalman import LinearSDE
from fit.plots import fit_figure
from fit.result import attach_comparison
from fit.spontaneous import welch_spectrum
from helpers import stochastic_objective
from stance_jax.analysis.sway_metrics import METRICS, sway_metrics
from stance_jax.io.trace import Trace


def _oscillator(f0=0.5, zeta=0.3):
    w = 2 * math.pi * f0
    return (
        LinearSDE(jnp.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]), jnp.array([[0.0], [1.0]])),
        w,
        zeta,
    )


def _euler_maruyama(A, B, noise, dt, n, substeps, count, rng):
    """``count`` traces of ``x' = A x + B noise w`` by Euler-Maruyama at ``dt / substeps``, after a
    60 s run-in."""
    h = dt / substeps
    x = np.zeros((count, A.shape[0]))
    out = np.empty((count, n))
    for k in range(-int(60 / dt), n):
        for _ in range(substeps):
            x = x + h * x @ A.T + math.sqrt(h) * noise * rng.standard_normal((count, 1)) @ B.T
        if k >= 0:
            out[:, k] = x[:, 0]
    return out


def _mean_removed_variance(acov, n):
    """E mean_k (x_k - xbar)^2 of n samples of a stationary sequence with autocovariance
    ``acov(lag)``."""
    lags = np.arange(n)
    r = acov(lags)
    return r[0] - (n * r[0] + 2 * np.sum((n - lags[1:]) * r[1:])) / n**2


@pytest.mark.parametrize("kind", ["ornstein-uhlenbeck", "oscillator"])
def test_model_rms_is_the_stationary_sd(kind):
    fs, n, noise = 20.0, 4000, 0.02
    if (
        kind == "ornstein-uhlenbeck"
    ):  # x' = -lam x + 2 noise w: var = 4 noise^2 / (2 lam), acov var exp(-lam |t|)
        lam = 1.0
        sde, var = LinearSDE(jnp.array([[-lam]]), jnp.array([[2.0]])), 4 * noise**2 / (2 * lam)

        def acov(k):
            return var * np.exp(-lam * k / fs)
    else:  # x'' + 2 zeta w x' + w^2 x = noise w: var = noise^2 / (4 zeta w^3)
        sde, w, zeta = _oscillator()
        var = noise**2 / (4 * zeta * w**3)
        wd = w * math.sqrt(1 - zeta**2)

        def acov(k):
            return (
                var
                * np.exp(-zeta * w * k / fs)
                * (np.cos(wd * k / fs) + zeta * w / wd * np.sin(wd * k / fs))
            )

    meas = 0.5 * math.sqrt(var)  # raises the RMS by 12 %: the check sees whether it is included
    expected = math.sqrt(_mean_removed_variance(acov, n) + meas**2 * (1 - 1 / n))
    out = sway_comparison(np.random.default_rng(0).normal(size=n), fs, sde, noise, meas, seed=5)
    se = out["model_sd"]["rms"] / math.sqrt(out["replicates"])
    assert out["replicates"] == 20 and out["reason"] is None
    assert abs(out["model_mean"]["rms"] - expected) < 3 * se, (
        out["model_mean"]["rms"],
        expected,
        se,
    )
    assert se < 0.03 * expected  # the check has teeth
    latent = math.sqrt(_mean_removed_variance(acov, n))
    assert abs(out["latent_mean"]["rms"] - latent) < 3 * out["latent_sd"]["rms"] / math.sqrt(20)


def test_model_metrics_at_the_truth_agree_with_simulated_recordings():
    """Recordings from an independent simulator (Euler-Maruyama at 1 ms) of the SDE the model
    samples exactly."""
    sde, _, _ = _oscillator(0.4, 0.25)
    fs, n, noise, meas, count = 100.0, 6000, 0.01, 5e-5, 20
    rng = np.random.default_rng(11)
    recordings = _euler_maruyama(
        np.asarray(sde.A), np.asarray(sde.B), noise, 1 / fs, n, 10, count, rng
    )
    recordings += meas * rng.standard_normal(recordings.shape)
    table = np.array([[sway_metrics(r, fs)[k] for k in METRICS] for r in recordings])
    out = sway_comparison(recordings[0], fs, sde, noise, meas, seed=2)
    model, spread = (np.array([out[key][k] for k in METRICS]) for key in ("model_mean", "model_sd"))
    assert np.all(np.abs(table[0] - model) < 3 * spread), dict(zip(METRICS, table[0] / model))
    se = np.sqrt(spread**2 / 20 + table.std(axis=0, ddof=1) ** 2 / count)
    assert np.all(np.abs(table.mean(axis=0) - model) < 3 * se), dict(
        zip(METRICS, table.mean(axis=0) / model)
    )
    assert np.all(se < 0.1 * model)


def test_unstable_model_reports_a_reason_not_numbers():
    sde = LinearSDE(jnp.array([[0.0, 1.0], [3.0, -1.0]]), jnp.array([[0.0], [1.0]]))  # a saddle
    assert exact_samples(sde, 1.0, 0.01, 100, 3, np.random.default_rng(0)) is None
    out = sway_comparison(np.random.default_rng(0).normal(size=500), 100.0, sde, 1.0, 1e-4)
    assert out["model_mean"] is None and out["model_sd"] is None and "unstable" in out["reason"]
    assert out["recording"] == sway_metrics(np.random.default_rng(0).normal(size=500), 100.0)


def test_welch_dof_is_the_scatter_of_welch_estimates():
    """Var(P_hat / S) = 2 / nu for white noise at interior bins; Hann windows at half overlap:
    nu = 2K / (1 + 2 (1 - 1/K) / 36) (overlap correlation 1/6, Harris 1978)."""
    rng = np.random.default_rng(3)
    for n, nper in ((300, 100), (900, 100), (6000, 2000)):
        K = (n - nper) // (nper // 2) + 1
        nu = welch_dof(n, nper)
        assert nu == pytest.approx(2 * K / (1 + 2 * (1 - 1 / K) * (1 / 6) ** 2), rel=1e-12)
        _, p = welch(rng.standard_normal((4000 if n < 1000 else 800, n)), nperseg=nper, axis=-1)
        ratio = p[:, 3:-3] / 2.0  # one-sided density of unit white noise at fs = 1: 2
        assert np.var(ratio) == pytest.approx(2 / nu, rel=0.04)


def _ar1_traces(dt, n, count, corner_hz, rng):
    a = math.exp(-2 * math.pi * corner_hz * dt)
    x0 = rng.standard_normal(count) / math.sqrt(1 - a * a)
    x, _ = lfilter([1.0], [1.0, -a], rng.standard_normal((count, n)), axis=1, zi=(a * x0)[:, None])
    return x, (
        lambda f: 2 * dt / np.abs(1 - a * np.exp(-2j * np.pi * f * dt)) ** 2
    )  # the exact sampled PSD


def test_floor_is_the_misfit_of_the_true_spectrum():
    """60 s at 5 Hz: the mean square of the rms log10 misfit below 1 Hz of the TRUE
    spectrum is the floor squared; longer traces (180 s): the same at the bins above the first,
    which each segment's mean removal biases low (docs)."""
    rng = np.random.default_rng(7)
    dt, n = 0.2, 300
    x, S = _ar1_traces(dt, n, 3000, 0.3, rng)
    misfit = []
    for r in x:
        f, p = welch_spectrum(r - r.mean(), dt)
        misfit.append(np.mean(np.log10(p / S(f))[f < 1] ** 2))
    K = 5  # (300 - 100) // 50 + 1 segments of 20 s
    nu = 2 * K / (1 + 2 * (1 - 1 / K) / 36)
    floor = math.sqrt(polygamma(1, nu / 2) + (digamma(nu / 2) - math.log(nu / 2)) ** 2) / math.log(
        10
    )
    assert spectrum_floor(n, dt) == pytest.approx(floor, rel=1e-12)
    assert np.mean(misfit) == pytest.approx(floor**2, rel=0.03)
    assert (
        floor == pytest.approx(0.2145, abs=1e-4) and floor > 0.15
    )  # a misfit target of 0.15 is below the floor
    x, S = _ar1_traces(dt, 900, 1000, 0.3, rng)
    inner = []
    for r in x:
        f, p = welch_spectrum(r - r.mean(), dt)
        keep = (f < 1) & (f > 0.06)
        inner.append(np.mean(np.log10(p / S(f))[keep] ** 2))
    assert np.mean(inner) == pytest.approx(log10_chi2_rms(welch_dof(900, 100)) ** 2, rel=0.03)


# -------------------------------------------------------------------------- in a fit and its figure


@pytest.fixture(scope="module")
def passive_fit(thesis):
    """A passive fit (likelihood at 10 Hz) of 60 s of a stable passive-model trace
    sampled at 20 Hz."""
    from fit.stochastic import sway_model

    m = sway_model(thesis.scaled(0.3, 5.0))
    rng = np.random.default_rng(4)
    y = _euler_maruyama(np.asarray(m.A), np.asarray(m.B), 2.0, 0.05, 1200, 20, 1, rng)[0]
    y = y + 2e-4 * rng.standard_normal(y.shape) + 0.01
    trace = Trace(np.arange(1200) * 0.05 + 3.0, y, "passive synthetic")
    return trace, fit_trace(
        trace, [Scale("stiffness"), Scale("damping")], "stochastic", sample_rate=10.0
    )


def test_fit_reports_metrics_of_the_full_rate_recording(passive_fit, tmp_path, thesis):
    trace, result = passive_fit
    assert result.converged, result.message
    g = result.goodness
    assert result.options["samples"] == 600  # the likelihood's samples: every 2nd
    assert g["sway_metrics"]["recording"] == pytest.approx(
        sway_metrics(trace.angle_rad, 20.0), rel=1e-12
    )
    assert g["sway_metrics"]["samples"] == 1200 and g["sway_metrics"][
        "sample_rate_Hz"
    ] == pytest.approx(20.0)
    K = 5  # 60 s at 10 Hz in 20 s segments
    nu = 2 * K / (1 + 2 * (1 - 1 / K) / 36)
    floor = math.sqrt(polygamma(1, nu / 2) + (digamma(nu / 2) - math.log(nu / 2)) ** 2) / math.log(
        10
    )
    assert g["spectrum_log10_rms_floor_below_1Hz"] == pytest.approx(floor, rel=1e-12)
    # the model's RMS: the stationary SD of the fitted SDE (continuous Lyapunov equation) and the
    # measurement noise
    noise = [Nuisance("noise_torque"), Nuisance("measurement_noise")]
    space = ParameterSpace([Scale("stiffness"), Scale("damping"), *noise])
    assert list(space.names) == result.free
    v = jnp.asarray([result.estimates[k] for k in space.names])
    sde = stochastic_objective(space.groups, thesis).sde(v)
    B = np.asarray(sde.B) * result.estimates["noise_torque"]
    P = solve_continuous_lyapunov(np.asarray(sde.A), -B @ B.T)
    expected = math.sqrt(P[0, 0] + result.estimates["measurement_noise"] ** 2)
    m = g["sway_metrics"]
    assert (
        abs(m["model_mean"]["rms"] - expected)
        < 3 * m["model_sd"]["rms"] / math.sqrt(20) + 0.02 * expected
    )
    result.save(tmp_path / "fit.json")
    assert FitResult.load(tmp_path / "fit.json").goodness == g


def test_figure_of_a_comparison_draws_the_results_numbers(passive_fit):
    _, passive = passive_fit
    active = attach_comparison(
        copy.deepcopy(passive), passive
    )  # the same samples: a valid comparison
    active.curves["model_psd"] = [2 * p for p in passive.curves["model_psd"]]
    active.goodness["sway_metrics"]["model_mean"] = {
        k: 1.5 * x for k, x in passive.goodness["sway_metrics"]["model_mean"].items()
    }
    fig = fit_figure(active, passive=passive)
    spectrum, ratio, bars, history = fig.axes
    lines = {line.get_label(): line for line in spectrum.get_lines()}
    c = active.curves
    assert set(lines) == {"measured (Welch)", "active model", "passive model"}
    for label, y in (
        ("measured (Welch)", c["measured_psd"]),
        ("active model", c["model_psd"]),
        ("passive model", passive.curves["model_psd"]),
    ):
        np.testing.assert_array_equal(lines[label].get_xdata(), c["frequency_Hz"])
        np.testing.assert_array_equal(lines[label].get_ydata(), y)
    np.testing.assert_allclose(
        ratio.get_lines()[1].get_ydata(),
        np.log10(np.asarray(c["measured_psd"]) / np.asarray(passive.curves["model_psd"])),
    )
    rec = passive.goodness["sway_metrics"]["recording"]
    heights = np.array([p.get_height() for p in bars.patches]).reshape(2, len(METRICS))
    for row, m in zip(heights, (active.goodness["sway_metrics"], passive.goodness["sway_metrics"])):
        np.testing.assert_allclose(row, [m["model_mean"][k] / rec[k] for k in METRICS], rtol=1e-12)
    assert [t.get_text() for t in bars.get_xticklabels()] == [k.replace("_", "\n") for k in METRICS]
    np.testing.assert_allclose(
        history.get_lines()[0].get_ydata(), np.asarray(active.history) - min(active.history) + 1e-3
    )
    alone = fit_figure(passive)  # no comparison: one model, the same panels
    assert [line.get_label() for line in alone.axes[0].get_lines()] == ["measured (Welch)", "model"]
    assert len(alone.axes[2].patches) == len(METRICS)


def test_figure_reads_the_passive_model_from_the_result(passive_fit):
    """What ``attach_comparison`` is to carry: the passive PSD in ``curves``, its metrics in
    ``comparison``."""
    _, passive = passive_fit
    active = attach_comparison(copy.deepcopy(passive), passive)
    active.curves["passive_model_psd"] = [3 * p for p in passive.curves["model_psd"]]
    active.comparison["passive"]["sway_metrics"] = passive.goodness["sway_metrics"]
    spectrum, _, bars, _ = fit_figure(active).axes
    line = next(x for x in spectrum.get_lines() if x.get_label() == "passive model")
    np.testing.assert_array_equal(line.get_ydata(), active.curves["passive_model_psd"])
    assert len(bars.patches) == 2 * len(METRICS)


@pytest.mark.slow
def test_cli_active_compare_fit_writes_the_figure_and_metrics(tmp_path, thesis):
    """``stance fit --controller pd --compare --out``: a closed-loop trace (exact samples,
    60 s at 20 Hz); the model at the estimate reproduces the recording's sway metrics within the
    replicates' spread."""
    from helpers import ACTIVE_TRUTH, pd_controller
    from stance_jax.cli import main
    from stance_jax.io import write_csv_trace

    free = [
        Scale("stiffness"),
        ControlGain("stiffness"),
        ControlGain("damping"),
        ControlGain("delay"),
        Nuisance("noise_torque"),
        Nuisance("measurement_noise"),
    ]
    names = [q.name for q in free]
    truth = [ACTIVE_TRUTH[n] for n in names]
    v = jnp.asarray(truth)
    sde = stochastic_objective(free, thesis, pd_controller()).sde(v)
    y = exact_samples(sde, 3.0, 0.05, 1200, 1, np.random.default_rng(9))[0]
    y = y + 1e-4 * np.random.default_rng(10).standard_normal(y.shape)
    path = write_csv_trace(
        Trace(np.arange(1200) * 0.05, y, "closed-loop synthetic"), tmp_path / "x.csv"
    )
    out = tmp_path / "out"
    # measurement noise bounded around its truth (1e-4): unbounded, it ran off towards 0 on one
    # processor (AMD EPYC, 18 December 2026) though not on another, from the same samples
    code = main(
        [
            "fit",
            str(path),
            "--objective",
            "stochastic",
            "--controller",
            "pd",
            "--free",
            ",".join(names[:4]),
            "--bounds",
            "measurement_noise=1e-6:1e-2",
            "--prior",  # the passive share near its truth: without, the log-normal default prior
            "stiffness_scale=0.15:0.03",  # leaves the 60 s fit at its iteration cap
            "--compare",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = FitResult.load(out / "fit.json").goodness["sway_metrics"]
    assert m["samples"] == 1200 and m["sample_rate_Hz"] == pytest.approx(20.0)
    for k in METRICS:
        assert abs(m["model_mean"][k] - m["recording"][k]) < 3 * m["model_sd"][k], k
