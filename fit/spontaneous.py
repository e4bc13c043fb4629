"""What a stochastic fit (objective 3b) of spontaneous sway starts from and reports.

Starts: the measurement noise at 5 % of the trace's SD, the torque noise that gives the start
model the trace's variance, the controller's gains from the objective's controller.  Report:
standard errors from the Fisher information, the measured and model spectra, the sway metrics
of the recording and of the model, the log-likelihood with AIC and BIC, and, under feedback,
the passive, neural and total stiffness (:mod:`fit.derived`); with a known stimulus, the spectra
are of the angle less the model's response to it, and the frequency response of
:mod:`fit.frf_report` is added.
"""

import math

import jax.numpy as jnp
import numpy as np

from .derived import stiffness_decomposition
from .free import ControlGain, Normal
from .frf_report import frf_report
from .goodness import spectrum_floor, sway_comparison
from .kalman import LinearSDE, spectrum
from .objective import Report
from .uncertainty import summarise


def start_values(objective, given) -> dict[str, float]:
    """Start values of a :class:`~fit.stochastic.StochasticObjective`: the space's defaults, the
    noise guesses above, the controller's gains that lie inside their bounds, then ``given``."""
    space = objective.space
    var, dt = float(jnp.var(objective.data.y)), float(objective.data.dt)
    guess = {"noise_torque": 1.0, "measurement_noise": max(0.05 * math.sqrt(var), 1e-8)}
    controller = objective.controller
    gains = {
        q.name: float(getattr(controller, q.gain))
        for q in space.groups
        if isinstance(q, ControlGain)
        and q.transform.check(float(getattr(controller, q.gain))) is None
    }  # a controller's value on a bound (a sensory weight of 0) starts from the default instead

    def merged():
        return _merged(space, objective.base, guess | gains, given)

    first = merged()
    v0 = first if controller is not None else space.default_start(objective.base)
    sde = objective.sde(jnp.asarray([v0[n] for n in space.names]))
    guess["noise_torque"] = _noise_for_variance(var, sde, dt)
    return merged()


def _merged(space, base, extra, given):
    values = space.default_start(base) | extra
    space.check_start(given or {})
    return values | {k: float(v) for k, v in (given or {}).items()}


def _noise_for_variance(var, model: LinearSDE, dt):
    """The noise intensity that gives the start model the trace's variance (a start value)."""
    f = jnp.linspace(0.005, 0.5 / dt, 4000)
    psd = np.asarray(spectrum(model, 1.0, 0.0, dt, f))
    unit = float(np.trapezoid(psd, np.asarray(f)))
    return math.sqrt(var / unit) if unit > 0 and math.isfinite(unit) else 1.0


def welch_spectrum(y, dt, segment_s: float = 20.0):
    """Welch PSD (one-sided, rad^2/Hz) of the measured trace: frequencies and density."""
    from scipy.signal import welch

    nper = int(min(len(y), round(segment_s / float(dt))))
    f, p = welch(np.asarray(y), fs=1.0 / float(dt), nperseg=nper, detrend="constant")
    return f[1:], p[1:]


def _split(space, v, covariance) -> dict:
    """``{split_data_share, split}``: the data's share ``1 - var_post / var_prior`` of the
    information on ``log stiffness_scale`` (the passive share of the total) where it has a prior,
    and where that is below one half, a note that the split is the prior's."""
    if "stiffness_scale" not in space.names:
        return {}
    i = space.index("stiffness_scale")
    prior = space.groups[i].prior
    if not isinstance(prior, Normal) or not space.groups[i].positive:
        return {}
    log_sd = getattr(prior, "log_sd", None)  # a LogNormal's (fit.active); else the delta method
    prior_sd = log_sd if log_sd is not None else prior.sd / float(v[i])
    share = 1.0 - float(np.asarray(covariance)[i, i]) / prior_sd**2
    note = None
    if share < 0.5:
        note = (
            f"the split of the total stiffness into passive and neural is the prior's: the data "
            f"carry {max(share, 0.0):.0%} of the information on the passive share; the total "
            "is the data's"
        )
    return {"split_data_share": share, "split": note}


def report(objective, u, lin, value: float, seed: int) -> Report:
    """The report of a :class:`~fit.stochastic.StochasticObjective` at the estimate ``u``."""
    space = objective.space
    stats = summarise(
        space, u, np.asarray(lin.information), np.asarray(lin.grad), len(space), list(space.names)
    )
    v = space.to_values(jnp.asarray(u))
    sde = objective.sde(v)
    data = objective.data
    dt = float(data.dt)
    y = np.asarray(data.y)
    f, pxx = welch_spectrum(np.asarray(objective.sway(v, sde)), dt)
    noise, meas = float(v[space.index("noise_torque")]), float(v[space.index("measurement_noise")])
    measurement = objective.measurement
    psd = np.asarray(spectrum(sde, noise, 0.0, dt, jnp.asarray(f)) + measurement.psd(meas, dt, f))
    eig = np.linalg.eigvals(np.asarray(sde.A))
    ratio = np.log10(pxx / psd)
    recording = objective.recording
    goodness = {
        "spectrum_log10_rms_ratio": float(np.sqrt(np.mean(ratio**2))),
        "spectrum_log10_rms_ratio_below_1Hz": float(np.sqrt(np.mean(ratio[f < 1] ** 2))),
        "measured_power_median_Hz": float(f[np.searchsorted(np.cumsum(pxx) / np.sum(pxx), 0.5)]),
        "model_power_median_Hz": float(f[np.searchsorted(np.cumsum(psd) / np.sum(psd), 0.5)]),
        "model_peak_Hz": float(f[np.argmax(psd)]),
        "sway_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "upright_stable": bool(np.all(eig.real < 0)),
        "closed_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "measured_sd_rad": float(np.std(y)),
        "spectrum_log10_rms_floor_below_1Hz": spectrum_floor(len(y), dt),
        "sway_metrics": sway_comparison(
            np.asarray(recording.y),
            1.0 / float(recording.dt),
            sde,
            noise,
            meas,
            seed=seed,
            measurement=measurement,
        ),
    }
    curves = {"frequency_Hz": f.tolist(), "measured_psd": pxx.tolist(), "model_psd": psd.tolist()}
    options = {
        "samples": len(y),
        "sample_interval_s": dt,
        "burn_in": objective.burn_in,
        "detrend": "mean removed",
        "measurement": measurement.describe(),
        "model": {
            "used": "stochastic-linear",
            "reason": "linearised about upright, 2 slowest modes (modal truncation)",
        },
    }
    if objective.controller is not None:
        options["model"] = {
            "used": "stochastic-closed-loop",
            "reason": "quasi-static ankle model under delayed PD feedback (Pade delay), "
            "linearised about upright",
        }
        options["controller"] = objective.controller_at(v).describe() | {
            "noise": objective.noise.describe(objective.corner_at(v))
        }
        if not goodness["upright_stable"]:
            options["warning"] = (
                "the closed loop is UNSTABLE at the estimate (an eigenvalue with Re >= 0)"
            )
    options["likelihood_sample_rate_Hz"] = 1.0 / dt if objective.subsampled else None
    log_likelihood = -(value + float(space.log_prior(v, objective.base)))  # less its prior term
    k, n_used = len(space), len(y) - objective.burn_in
    extras = {
        "log_likelihood": log_likelihood,
        "aic": 2 * k - 2 * log_likelihood,
        "bic": k * math.log(n_used) - 2 * log_likelihood,
    }
    if objective.feedback:
        extras["derived"] = stiffness_decomposition(
            objective, u, stats["covariance_internal"], stats["identifiability"]
        ) | _split(space, v, stats["covariance_internal"])
    if objective.stimulus is not None:  # the spectrum above is of the angle less the response
        options["spectrum_of"] = "the angle less the model's response to the stimulus"
        options["stimulus"], extras["frf"] = frf_report(objective, u, stats["covariance_internal"])
    return Report(stats, goodness, curves, options, extras)
