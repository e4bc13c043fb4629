"""Stochastic fits (objective 3b) of spontaneous sway: all recordings in one vmapped optimisation.

Traces of unequal length are padded with zero-weight samples; each restart optimises every
recording at once, and each recording keeps its best restart.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .groups import FitError, ParameterSpace
from .result import FitResult, Outcome, fit_result
from .solvers import describe, optimise
from .closed_loop import LinearSDE, closed_loop_sde, closed_loop_spectrum
from .derived import stiffness_decomposition
from .goodness import spectrum_floor, sway_comparison
from .stochastic import StochasticData, StochasticObjective, sway_model, welch_spectrum
from .uncertainty import summarise

NUISANCES = ("noise_torque", "measurement_noise")


def fit_spontaneous(traces, times, angles, free, *, base, bounds, priors, starts, method, maxiter,
                    progress, seed, closed_loop=None, sample_rate=None, pad_to=0) -> list[FitResult]:
    """One :class:`FitResult` per trace; ``starts(space, base, guess)`` gives the (restarts, p)
    starts of a trace from its variance-matched nuisance ``guess``.  Traces are padded to the
    longest, or to ``pad_to`` samples if more (a share of a batch: the numbers of the whole batch)."""
    names = list(free) + [n for n in NUISANCES if n not in free]
    bad = [n for n in names if n in ("alpha0", "alpha_dot0")]
    if bad:
        raise FitError(f"{bad} belong to trajectory fits, not to the stochastic objective")
    space = ParameterSpace.from_names(names, bounds, priors)
    datas = [StochasticData(jnp.asarray(y - y.mean()), jnp.asarray(t[1] - t[0]), jnp.ones(len(y)))
             for t, y in zip(times, angles)]
    n_max = max([d.y.shape[0] for d in datas] + [pad_to])
    batch = StochasticData(jnp.stack([jnp.pad(d.y, (0, n_max - d.y.shape[0])) for d in datas]),
                           jnp.stack([d.dt for d in datas]),
                           jnp.stack([jnp.pad(d.weight, (0, n_max - d.y.shape[0])) for d in datas]))
    bases = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(datas),) + x.shape), base)
    spec = None if closed_loop is None else jax.tree.map(
        lambda x: jnp.broadcast_to(x, (len(datas),) + x.shape), closed_loop)
    objective = StochasticObjective(space, bases, batch, closed_loop=spec)
    start_values, U0 = [], []
    for d in datas:
        var, dt = float(jnp.var(d.y)), float(d.dt)
        guess = {"noise_torque": 1.0, "measurement_noise": max(0.05 * math.sqrt(var), 1e-8)}
        first, _ = starts(space, base, guess)
        v0 = jnp.asarray([(first if closed_loop is not None else space.default_start(base))[n] for n in space.names])
        guess["noise_torque"] = _noise_for_variance(var, sde_of(space, base, v0, closed_loop), dt)
        values, U = starts(space, base, guess)
        start_values.append(values)
        U0.append(U)
    U0 = np.stack(U0, axis=1)  # (restarts, recordings, p)
    runs = [optimise(objective, method, U0[k], maxiter=maxiter, progress=progress,
                     label=f"start {k + 1}/{U0.shape[0]}") for k in range(U0.shape[0])]
    finals = [_linearise(objective, jnp.asarray(run.u)) for run in runs]
    values = np.array([[float(v) if bool(o) else np.inf for v, o in zip(f.value, f.ok)] for f in finals])
    best = np.argmin(values, axis=0)
    return [_result(trace, space, base, datas[i], runs[b], finals[b], i, values[:, i].tolist(), int(b),
                    start_values[i], U0.shape[0], method, seed, closed_loop, sample_rate)
            for i, (trace, b) in enumerate(zip(traces, best))]


def sde_of(space, base, v, closed_loop) -> LinearSDE:
    """The fitted linear SDE: the passive 2-mode model, or the closed loop of :mod:`fit.closed_loop`."""
    params = space.apply(base, v)
    return sway_model(params) if closed_loop is None else closed_loop_sde(params, closed_loop, space, v)


@jax.jit
def _linearise(objective, U):
    return jax.vmap(lambda obj, u: obj.linearise(u))(objective, U)


def _result(trace, space, base, data, run, final, i, values, best, start, restarts, method, seed, closed_loop,
            sample_rate) -> FitResult:
    grad, info, ok = (np.asarray(x)[i] for x in (final.grad, final.information, final.ok))
    status = int(run.status[i]) if bool(ok) else 3
    u = run.u[i]
    stats = summarise(space, u, info, grad, len(space), list(space.names))
    v = space.to_values(jnp.asarray(u))
    model = sde_of(space, base, v, closed_loop)
    dt = float(data.dt)
    f, pxx = welch_spectrum(np.asarray(data.y), dt)
    noise, meas = float(v[space.index("noise_torque")]), float(v[space.index("measurement_noise")])
    psd = np.asarray(closed_loop_spectrum(model, noise, meas, dt, jnp.asarray(f)))
    eig = np.linalg.eigvals(np.asarray(model.A))
    n_used = int(data.y.shape[0]) - 2
    k = len(space)
    nll = float(values[best]) + float(-space.log_prior(v))
    log_likelihood = -nll
    ratio = np.log10(pxx / psd)
    goodness = {
        "spectrum_log10_rms_ratio": float(np.sqrt(np.mean(ratio**2))),
        "spectrum_log10_rms_ratio_below_1Hz": float(np.sqrt(np.mean(ratio[f < 1] ** 2))),
        "measured_power_median_Hz": float(f[np.searchsorted(np.cumsum(pxx) / np.sum(pxx), 0.5)]),
        "model_power_median_Hz": float(f[np.searchsorted(np.cumsum(psd) / np.sum(psd), 0.5)]),
        "model_peak_Hz": float(f[np.argmax(psd)]),
        "sway_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "upright_stable": bool(np.all(eig.real < 0)),
        "closed_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "measured_sd_rad": float(np.std(np.asarray(data.y))),
        "spectrum_log10_rms_floor_below_1Hz": spectrum_floor(int(data.y.shape[0]), dt),
        "sway_metrics": _sway_metrics(trace, model, noise, meas, seed),
    }
    curves = {"frequency_Hz": f.tolist(), "measured_psd": pxx.tolist(), "model_psd": psd.tolist()}
    options = {"samples": int(data.y.shape[0]), "sample_interval_s": dt, "burn_in": 2, "method": describe(method),
               "detrend": "mean removed",
               "model": {"used": "stochastic-linear",
                         "reason": "linearised about upright, 2 slowest modes (modal truncation)"}}
    if closed_loop is not None:
        options["model"] = {"used": "stochastic-closed-loop",
                            "reason": "quasi-static ankle model under delayed PD feedback (Pade delay), linearised "
                                      "about upright"}
        options["controller"] = closed_loop.describe(space, v)
        if not goodness["upright_stable"]:
            options["warning"] = "the closed loop is UNSTABLE at the estimate (an eigenvalue with Re >= 0)"
    options["likelihood_sample_rate_Hz"] = 1.0 / dt if sample_rate is not None else None
    outcome = Outcome(values, best, int(run.iterations[i]), status, run.history[i])
    result = fit_result("stochastic", trace, space, stats, outcome, goodness, curves, seed=seed, restarts=restarts,
                        start=start, options=options)
    result.log_likelihood = log_likelihood
    result.aic = 2 * k - 2 * log_likelihood
    result.bic = k * math.log(n_used) - 2 * log_likelihood
    if closed_loop is not None and closed_loop.controller == "pd":
        result.derived = stiffness_decomposition(space, base, closed_loop, u, stats["covariance_internal"],
                                                 stats["identifiability"])
    return result


def _sway_metrics(trace, model: LinearSDE, noise: float, meas: float, seed: int) -> dict:
    """Sway metrics of the recording as fitted (full rate, before subsampling) and of the model at its
    estimate (:func:`fit.goodness.sway_comparison`)."""
    t, y = np.asarray(trace.time_s, dtype=float), np.asarray(trace.angle_rad, dtype=float)
    return sway_comparison(y - y.mean(), 1.0 / float(t[1] - t[0]), model, noise, meas, seed=seed)


def _noise_for_variance(var, model, dt):
    """The noise intensity that gives the start model the trace's variance (a start value)."""
    f = jnp.linspace(0.005, 0.5 / dt, 4000)
    psd = np.asarray(closed_loop_spectrum(model, 1.0, 0.0, dt, f))
    unit = float(np.trapezoid(psd, np.asarray(f)))
    return math.sqrt(var / unit) if unit > 0 and math.isfinite(unit) else 1.0
