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
from .stochastic import StochasticData, StochasticObjective, model_spectrum, sway_model, welch_spectrum
from .uncertainty import summarise

NUISANCES = ("noise_torque", "measurement_noise")


def fit_spontaneous(traces, times, angles, free, *, base, bounds, priors, starts, method, maxiter,
                    progress, seed) -> list[FitResult]:
    """One :class:`FitResult` per trace; ``starts(space, base, guess)`` gives the (restarts, p)
    starts of a trace from its variance-matched nuisance ``guess``."""
    names = list(free) + [n for n in NUISANCES if n not in free]
    bad = [n for n in names if n in ("alpha0", "alpha_dot0")]
    if bad:
        raise FitError(f"{bad} belong to trajectory fits, not to the stochastic objective")
    space = ParameterSpace.from_names(names, bounds, priors)
    datas = [StochasticData(jnp.asarray(y - y.mean()), jnp.asarray(t[1] - t[0]), jnp.ones(len(y)))
             for t, y in zip(times, angles)]
    n_max = max(d.y.shape[0] for d in datas)
    batch = StochasticData(jnp.stack([jnp.pad(d.y, (0, n_max - d.y.shape[0])) for d in datas]),
                           jnp.stack([d.dt for d in datas]),
                           jnp.stack([jnp.pad(d.weight, (0, n_max - d.y.shape[0])) for d in datas]))
    bases = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(datas),) + x.shape), base)
    objective = StochasticObjective(space, bases, batch)
    start_values, U0 = [], []
    for d in datas:
        var, dt = float(jnp.var(d.y)), float(d.dt)
        default = space.apply(base, jnp.asarray([space.default_start(base)[n] for n in space.names]))
        guess = {"noise_torque": _noise_for_variance(var, default, dt),
                 "measurement_noise": max(0.05 * math.sqrt(var), 1e-8)}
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
                    start_values[i], U0.shape[0], method, seed)
            for i, (trace, b) in enumerate(zip(traces, best))]


@jax.jit
def _linearise(objective, U):
    return jax.vmap(lambda obj, u: obj.linearise(u))(objective, U)


def _result(trace, space, base, data, run, final, i, values, best, start, restarts, method, seed) -> FitResult:
    grad, info, ok = (np.asarray(x)[i] for x in (final.grad, final.information, final.ok))
    status = int(run.status[i]) if bool(ok) else 3
    u = run.u[i]
    stats = summarise(space, u, info, grad, len(space), list(space.names))
    v = space.to_values(jnp.asarray(u))
    model = sway_model(space.apply(base, v))
    dt = float(data.dt)
    f, pxx = welch_spectrum(np.asarray(data.y), dt)
    psd = np.asarray(model_spectrum(model, v[space.index("noise_torque")], v[space.index("measurement_noise")], dt,
                                    jnp.asarray(f)))
    eig = np.linalg.eigvals(np.asarray(model.A))
    ratio = np.log10(pxx / psd)
    goodness = {
        "spectrum_log10_rms_ratio": float(np.sqrt(np.mean(ratio**2))),
        "spectrum_log10_rms_ratio_below_1Hz": float(np.sqrt(np.mean(ratio[f < 1] ** 2))),
        "measured_power_median_Hz": float(f[np.searchsorted(np.cumsum(pxx) / np.sum(pxx), 0.5)]),
        "model_power_median_Hz": float(f[np.searchsorted(np.cumsum(psd) / np.sum(psd), 0.5)]),
        "model_peak_Hz": float(f[np.argmax(psd)]),
        "sway_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "upright_stable": bool(np.all(eig.real < 0)),
        "measured_sd_rad": float(np.std(np.asarray(data.y))),
    }
    curves = {"frequency_Hz": f.tolist(), "measured_psd": pxx.tolist(), "model_psd": psd.tolist()}
    options = {"samples": int(data.y.shape[0]), "sample_interval_s": dt, "burn_in": 2, "method": describe(method),
               "detrend": "mean removed",
               "model": {"used": "stochastic-linear",
                         "reason": "linearised about upright, 2 slowest modes (modal truncation)"}}
    outcome = Outcome(values, best, int(run.iterations[i]), status, run.history[i])
    return fit_result("stochastic", trace, space, stats, outcome, goodness, curves, seed=seed, restarts=restarts,
                      start=start, options=options)


def _noise_for_variance(var, base, dt):
    """The noise intensity that gives the thesis model the trace's variance (a start value)."""
    f = jnp.linspace(0.005, 0.5 / dt, 4000)
    psd = np.asarray(model_spectrum(sway_model(base), 1.0, 0.0, dt, f))
    unit = float(np.trapezoid(psd, np.asarray(f)))
    return math.sqrt(var / unit) if unit > 0 and math.isfinite(unit) else 1.0
