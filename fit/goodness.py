"""Goodness of a stochastic fit beyond its likelihood: sway metrics and the spectrum's noise floor.

Sway metrics, model vs recording.  The Prieto et al. (1996) metrics of
:func:`stance_jax.analysis.sway_metrics.sway_metrics` are computed for the recording as fitted (its
own sample rate, before the likelihood's subsampling) and for ``replicates`` traces of the fitted
linear SDE of the same length and sampling.  The model traces are exact samples,
``x_{k+1} = Ad x_k + L z_k`` with ``Ad = expm(A dt)``, ``L L' = Qd`` (Van Loan,
:func:`fit.kalman.discretise`) and ``z_k`` standard normal, started from the stationary
distribution ``N(0, P)``, ``P = Ad P Ad' + Qd`` (the discrete Lyapunov equation), and observed
as ``alpha + v`` with the fitted measurement error (:mod:`fit.measurement`: white, or the
readers' smooth error).  The metrics of the latent ``alpha`` alone are reported too: white
measurement noise at the full rate overstates the mean velocity (``docs/fitting.md``).  An
unstable model has no stationary distribution and its traces grow without bound: its metrics
are reported as None with the reason.

Noise floor of the spectral misfit.  A Welch estimate of a Gaussian process with spectrum
``S`` is, per frequency bin away from 0 and Nyquist, close to ``S chi^2_nu / nu`` with the
equivalent degrees of freedom of Welch (1967) (Percival & Walden 1993, eq. 292b)
``nu = 2 K / (1 + 2 sum_{m=1}^{K-1} (1 - m/K) rho_m)``, ``K`` segments and
``rho_m = (sum_n w_n w_{n+mD})^2 / (sum_n w_n^2)^2`` the squared overlap correlation of the
window at shift ``m D`` (1/36 for Hann windows at half overlap; ``nu / 2`` at Nyquist).  So even
the true model has a nonzero rms log10 misfit; its expected square is
``E (log10 X)^2 = (psi'(nu/2) + (psi(nu/2) - ln(nu/2))^2) / ln(10)^2`` for ``X ~ chi^2_nu / nu``
(digamma ``psi``), and the floor is the root of its mean over the bins of the misfit.

Pure numpy/scipy (the results describe a fit; they are not differentiated).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_lyapunov
from scipy.signal import get_window
from scipy.special import digamma, polygamma

from stance_jax.analysis.sway_metrics import METRICS, sway_metrics

from .kalman import LinearSDE, discretise

REPLICATES = 20
"""Model traces per fit whose sway metrics are averaged."""
SEGMENT_S = 20.0
"""Welch segment length of the spectra (s): :func:`fit.spontaneous.welch_spectrum`, Hann, half
overlap."""
MEASUREMENT_NOTE = (
    "model_*: simulated with the fitted measurement error (SD measurement_noise, the fit's "
    "measurement model, at the recording's rate); latent_*: the sway angle alone, without it"
)


def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    """A square root ``L L' = M`` of a symmetric positive semidefinite matrix (eigenvalues clipped
    at 0)."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def exact_samples(
    sde: LinearSDE,
    noise: float,
    dt: float,
    n: int,
    replicates: int,
    rng: np.random.Generator,
    chunk: int = 4096,
) -> np.ndarray | None:
    """``(replicates, n)`` exact samples of ``alpha = x[0]`` of a stable ``sde`` at interval ``dt``,
    started from the stationary distribution (module docstring); None where the model is
    unstable."""
    Ad, Qd = (np.asarray(x, dtype=np.float64) for x in discretise(sde, noise, dt))
    if np.max(np.abs(np.linalg.eigvals(Ad))) >= 1.0:
        return None
    P = solve_discrete_lyapunov(Ad, Qd)
    L, m = _sqrt_psd(Qd), Ad.shape[0]
    x = rng.standard_normal((replicates, m)) @ _sqrt_psd(P).T
    out = np.empty((replicates, n))
    for start in range(0, n, chunk):
        z = rng.standard_normal((min(chunk, n - start), replicates, m)) @ L.T
        for k in range(z.shape[0]):
            out[:, start + k] = x[:, 0]
            x = x @ Ad.T + z[k]
    return out


def _mean_sd(rows: list[dict]) -> tuple[dict, dict]:
    table = np.array([[r[k] for k in METRICS] for r in rows])
    return (
        dict(zip(METRICS, table.mean(axis=0).tolist())),
        dict(zip(METRICS, table.std(axis=0, ddof=1).tolist())),
    )


def sway_comparison(
    angle_rad,
    fs: float,
    sde: LinearSDE,
    noise: float,
    meas: float,
    *,
    replicates: int = REPLICATES,
    seed: int = 0,
    measurement=None,
) -> dict:
    """The sway metrics of the recording ``angle_rad`` (rad, at ``fs`` Hz) and the mean and SD over
    ``replicates`` model traces of the same length and sampling (module docstring; ``measurement``
    a model of :mod:`fit.measurement`, None: white), JSON-ready:
    ``{recording, model_mean, model_sd, latent_mean, latent_sd, replicates, reason, ...}``."""
    y = np.asarray(angle_rad, dtype=np.float64)
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"sway_comparison: sample rate {fs!r}; expected a positive number (Hz)")
    if replicates < 2:
        raise ValueError(
            f"sway_comparison: replicates = {replicates!r}; expected at least 2 (for an SD)"
        )
    out = {
        "recording": sway_metrics(y, fs),
        "model_mean": None,
        "model_sd": None,
        "latent_mean": None,
        "latent_sd": None,
        "replicates": int(replicates),
        "seed": int(seed),
        "sample_rate_Hz": float(fs),
        "samples": int(y.shape[0]),
        "start": "stationary distribution (discrete Lyapunov equation)",
        "measurement_noise": MEASUREMENT_NOTE,
        "reason": None,
    }
    if not (
        math.isfinite(noise) and math.isfinite(meas) and np.all(np.isfinite(np.asarray(sde.A)))
    ):
        out["reason"] = (
            f"the estimate is not finite (noise {noise!r}, measurement noise {meas!r} or A): "
            "no model to simulate"
        )
        return out
    rng = np.random.default_rng(seed)
    latent = exact_samples(sde, noise, 1.0 / fs, y.shape[0], replicates, rng)
    if latent is None:
        out["reason"] = (
            "the fitted model is unstable at the estimate (an eigenvalue with Re >= 0): it has no "
            "stationary sway, so its metrics cannot be simulated"
        )
        return out
    error = (
        meas * rng.standard_normal(latent.shape)
        if measurement is None
        else measurement.samples(meas, 1.0 / fs, y.shape[0], replicates, rng)
    )
    observed = latent + error
    if not np.all(np.ptp(observed, axis=1) > 0):
        out["reason"] = "the fitted model's sway and measurement error are zero at the estimate"
        return out
    out["model_mean"], out["model_sd"] = _mean_sd([sway_metrics(r, fs) for r in observed])
    if not np.all(np.ptp(latent, axis=1) > 0):
        out["reason"] = (
            f"the torque noise ({noise:.3g}) leaves no latent sway at the estimate: all of the "
            "recording is measurement error"
        )
        return out
    out["latent_mean"], out["latent_sd"] = _mean_sd([sway_metrics(r, fs) for r in latent])
    return out


def welch_segments(n: int, dt: float, segment_s: float = SEGMENT_S) -> tuple[int, int]:
    """``(nperseg, K)``: segment length and count of :func:`fit.spontaneous.welch_spectrum` for
    ``n`` samples."""
    nper = int(min(n, round(segment_s / float(dt))))
    return nper, (n - nper) // (nper - nper // 2) + 1


def welch_dof(n: int, nperseg: int) -> float:
    """Equivalent degrees of freedom ``nu`` of a Hann, half-overlap Welch estimate from ``n``
    samples in segments of ``nperseg`` (module docstring; exact overlap correlations of the periodic
    Hann window)."""
    step = nperseg - nperseg // 2
    K = (n - nperseg) // step + 1
    w = get_window("hann", nperseg)
    rho = [
        (np.sum(w[: nperseg - m * step] * w[m * step :]) / np.sum(w * w)) ** 2
        for m in range(1, K)
        if m * step < nperseg
    ]
    return 2 * K / (1 + 2 * sum((1 - m / K) * r for m, r in enumerate(rho, start=1)))


def log10_chi2_rms(nu: float) -> float:
    """``sqrt(E (log10 X)^2)`` for ``X ~ chi^2_nu / nu``: the rms log10 ratio of a Welch bin to the
    true spectrum."""
    h = 0.5 * nu
    return math.sqrt(float(polygamma(1, h)) + (float(digamma(h)) - math.log(h)) ** 2) / math.log(10)


def spectrum_floor(n: int, dt: float, f_max: float = 1.0, segment_s: float = SEGMENT_S) -> float:
    """The expected rms log10 misfit (root of the mean square) between the Welch spectrum of ``n``
    samples at interval ``dt`` and the TRUE spectrum over the bins ``0 < f < f_max`` (module
    docstring)."""
    nper, _ = welch_segments(n, dt, segment_s)
    f = np.fft.rfftfreq(nper, dt)[1:]
    f = f[f < f_max]
    if f.size == 0:
        raise ValueError(
            f"spectrum_floor: no Welch bin below {f_max} Hz (segments of {nper * dt:.3g} s)"
        )
    nu = welch_dof(n, nper)
    nyquist = (nper % 2 == 0) & np.isclose(f, 0.5 / dt)
    mean_square = np.mean(
        [log10_chi2_rms(nu / 2 if at_nyquist else nu) ** 2 for at_nyquist in nyquist]
    )
    return float(np.sqrt(mean_square))
