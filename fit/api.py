"""``fit_trace`` and ``fit_batch``: the user-facing fits (objectives 3a and 3b).

Both objectives are negative log-likelihoods in the unconstrained coordinates ``u`` of
:mod:`fit.groups`.  The default optimiser is Fisher scoring (Levenberg-Marquardt in
coordinates whitened by the Gauss-Newton / Fisher information, :func:`fit.optimize.fisher_scoring`):
both objectives give that information from one forward-mode pass, and it converges in a
handful of iterations.  ``method="lbfgs"`` runs optax L-BFGS under ``jit`` instead (whitened
by the information at its start).  Release fits grow the fitted horizon (2 s, 4 s, ..., all):
an oscillation whose frequency is 15 % off is out of phase after a few cycles, and a short
horizon keeps the first stage in the basin of the true minimum.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from stance_jax.model import params as P
from stance_jax.model.inputs import TabulatedTorque, ZeroTorque

from . import stochastic as st
from . import trajectory as tr
from .groups import FitError, ParameterSpace
from .optimize import STATUS, fisher_scoring, least_squares_nll, minimize, whitener
from .result import FitResult
from .uncertainty import summarise

OBJECTIVES = ("trajectory", "stochastic")
METHODS = ("fisher-scoring", "lbfgs")
MODELS = ("auto", "full", "quasistatic")
CHECK_FRACTION = 0.1
"""A quasi-static trajectory fit is kept when the full model at its estimate differs from it by at
most this fraction of the residual SD; otherwise ``model="auto"`` refits with the full model."""
STOCHASTIC_NUISANCES = ("noise_torque", "measurement_noise")


class _Pair(tuple):
    """``(TrajectoryData, Params)`` exposing the trace's ``t``, ``weight`` and ``t_end``."""

    def __new__(cls, traj, base):
        return super().__new__(cls, (traj, base))

    t = property(lambda self: self[0].t)
    weight = property(lambda self: self[0].weight)
    t_end = property(lambda self: self[0].t_end)


jax.tree_util.register_pytree_node(_Pair, lambda p: (tuple(p), None), lambda _, c: _Pair(*c))


# ----------------------------------------------------------------------------- objectives
def _trajectory_residual_fn(space, segments, settings, model):
    def residual_fn(u, data):
        traj, base = data
        if segments > 1:
            return tr.segment_residuals(space, base, u, traj, segments, settings, model)
        return tr.residuals(space, base, u, traj, settings, model)

    return residual_fn


@functools.lru_cache(maxsize=None)
def _trajectory_objective(groups, segments, settings, model="full"):
    """Compiled pieces of objective 3a for one choice of free groups and model (cached)."""
    space = ParameterSpace(groups)
    p = len(space)
    residual_fn = _trajectory_residual_fn(space, segments, settings, model)

    def neg_prior(u):
        return -space.log_prior(space.to_values(u[:p]))

    def value_info(u, data):
        """Profiled NLL, gradient, Gauss-Newton information, residuals, Jacobian, success."""
        jac, (r, ok) = jax.jacfwd(lambda x: (lambda ro: (ro[0], ro))(residual_fn(x, data)), has_aux=True)(u)
        n_eff = jnp.sum(data.weight * (data.t <= data.t_end)) + (r.shape[0] - data.t.shape[0])
        ssr = jnp.sum(r**2)
        value = 0.5 * n_eff * jnp.log(ssr / n_eff) + neg_prior(u)
        grad = n_eff / ssr * (jac.T @ r) + jax.grad(neg_prior)(u)
        info = n_eff / ssr * (jac.T @ jac) + jax.hessian(neg_prior)(u)
        ok = ok & jnp.isfinite(value) & jnp.all(jnp.isfinite(grad))
        return jnp.where(ok, value, jnp.inf), grad, info, r, jac, ok

    nll = least_squares_nll(residual_fn, lambda u: -neg_prior(u))

    def preconditioned(v, data):
        pair, u_ref, L = data
        return nll(u_ref + L @ v, pair)

    return space, jax.jit(value_info), preconditioned


@functools.lru_cache(maxsize=None)
def _trajectory_residuals(groups, segments, settings, model):
    """Jitted residuals and success flag of objective 3a (no Jacobian: the model check)."""
    return jax.jit(_trajectory_residual_fn(ParameterSpace(groups), segments, settings, model))


@functools.lru_cache(maxsize=None)
def _stochastic_objective(groups):
    """Compiled pieces of objective 3b (vmapped across recordings) for one set of groups."""
    space = ParameterSpace(groups)
    i_noise, i_meas = space.index("noise_torque"), space.index("measurement_noise")

    def innov(u, data):
        obs, base = data
        v = space.to_values(u)
        return st.innovations(st.sway_model(space.apply(base, v)), v[i_noise], v[i_meas], obs)

    def neg_prior(u):
        return -space.log_prior(space.to_values(u))

    def value_info(u, data):
        value, grad, info = st.nll_and_fisher(lambda x: innov(x, data), u, data[0])
        value = value + neg_prior(u)
        grad = grad + jax.grad(neg_prior)(u)
        info = info + jax.hessian(neg_prior)(u)
        ok = jnp.isfinite(value) & jnp.all(jnp.isfinite(grad)) & jnp.all(jnp.isfinite(info))
        return jnp.where(ok, value, jnp.inf), grad, info, ok

    def nll(u, data):
        e, S = innov(u, data)
        w = st.innovation_weights(data[0])
        value = 0.5 * jnp.sum(w * (jnp.log(2 * jnp.pi * S) + e**2 / S)) + neg_prior(u)
        return jnp.where(jnp.isfinite(value), value, jnp.inf)

    def preconditioned(v, data):
        d, u_ref, L = data
        return nll(u_ref + L @ v, d)

    return space, jax.jit(jax.vmap(value_info)), preconditioned


# ------------------------------------------------------------------------------- helpers
def _as_arrays(trace):
    src = getattr(trace, "source", "trace")
    t = np.asarray(trace.time_s, dtype=float)
    y = np.asarray(trace.angle_rad, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise FitError(f"{src}: time_s and angle_rad must be 1-D and of equal length")
    if len(t) < 20:
        raise FitError(f"{src}: {len(t)} samples; a fit needs at least 20")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise FitError(f"{src}: non-finite time or angle values")
    dt = np.diff(t)
    if not np.all(dt > 0) or np.ptp(dt) > 1e-6 * np.mean(dt):
        raise FitError(f"{src}: time_s must be increasing and uniformly sampled")
    return t - t[0], y


def _start_values(space, base, start, extra=None):
    values = space.default_start(base)
    values.update(extra or {})
    unknown = [k for k in (start or {}) if k not in space.names]
    if unknown:
        raise FitError(f"start value(s) for {unknown}, which are not free ({', '.join(space.names)})")
    values.update({k: float(v) for k, v in (start or {}).items()})
    return values


def _starts(space, values, restarts, seed, spread=0.3):
    """Restart 0 is ``values``; the others perturb every log-scaled group by ``spread`` (PRNG ``seed``)."""
    u0 = np.asarray(space.to_internal(values))
    if restarts <= 1:
        return u0[None]
    noise = np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (restarts - 1, len(u0))))
    scale = np.array([spread if (g.positive or g.bounds is not None) else 0.0 for g in space.groups])
    return np.concatenate([u0[None], u0[None] + scale * noise], axis=0)


def _torque(torque):
    if torque is None:
        return ZeroTorque()
    if isinstance(torque, tuple):
        return TabulatedTorque(jnp.asarray(torque[0], dtype=float), jnp.asarray(torque[1], dtype=float))
    return torque


def _horizons(duration, first):
    out, h = [], first
    while h < 0.75 * duration:
        out.append(h)
        h *= 2
    return out + [duration]


def _with_horizon(traj: tr.TrajectoryData, horizon) -> tr.TrajectoryData:
    return tr.TrajectoryData(traj.t, traj.y, traj.weight, jnp.asarray(float(horizon)), traj.torque)


def _result(objective, trace, space, stats, values_all, best, iterations, status, history, goodness, curves,
            seed, restarts, start_values, options):
    finite = bool(np.all(np.isfinite(list(stats["estimates"].values())))) and np.isfinite(values_all[best])
    decrement_ok = stats["newton_decrement"] < 0.05
    runaway = [g.name for g in space.groups if g.positive and g.bounds is None and start_values.get(g.name)
               and not 1e-5 < stats["estimates"][g.name] / start_values[g.name] < 1e5]
    converged = bool(finite and status in (0, 1) and decrement_ok and not runaway)
    message = STATUS[status]
    if status in (0, 1) and not decrement_ok:
        message = (f"optimiser stopped ({STATUS[status]}) but the optimum is still "
                   f"{stats['newton_decrement']:.3g} standard errors away (Newton decrement > 0.05)")
    at_bound = [g.name for i, g in enumerate(space.groups) if g.bounds is not None
                and abs(stats["internal"][i]) > 9]
    if at_bound and converged:
        message = (f"converged, with {', '.join(at_bound)} at a bound (within 0.02 % of the bound's "
                   "log-range): the data push it outside; its standard error is not meaningful")
    if runaway:
        message = (f"{', '.join(runaway)} ran off by more than 1e5 from the start (the likelihood keeps "
                   "improving towards 0 or infinity): the data do not bound it; fix it, or give it "
                   "bounds or a prior")
    return FitResult(
        objective=objective, source=str(getattr(trace, "source", "trace")), free=list(space.names),
        estimates=stats["estimates"], std_errors=stats["std_errors"], correlation=stats["correlation"],
        covariance_log=stats["covariance_internal"], identifiability=stats["identifiability"],
        converged=converged, message=message, iterations=int(iterations), objective_value=float(values_all[best]),
        restart_values=[float(v) for v in values_all], best_restart=int(best), history=[float(h) for h in history],
        goodness=goodness, curves=curves, seed=int(seed), restarts=int(restarts),
        start={k: float(v) for k, v in start_values.items()}, options=options,
        groups=space.describe(), newton_decrement=float(stats["newton_decrement"]),
    )


# ------------------------------------------------------------------------------------ fits
def fit_trace(trace, free: Sequence[str] = ("stiffness_scale", "damping_scale"), objective: str = "trajectory",
              start: Mapping[str, float] | None = None, seed: int = 0, *, restarts: int = 1,
              base: P.Params | None = None, bounds: Mapping | None = None, priors: Mapping | None = None,
              torque=None, segments: int = 1, maxiter: int = 50, tol: float = 1e-3,
              first_horizon: float = 2.0, method: str = "fisher-scoring", initial: str = "estimated",
              model: str = "auto", progress=None) -> FitResult:
    """Fit the free groups to one trace (``stance_jax.io.trace.Trace`` or anything with
    ``time_s``, ``angle_rad`` and ``source``) and return a :class:`FitResult`.

    ``objective="trajectory"`` (3a: release/perturbation responses; known input ``torque`` as a
    ``TabulatedTorque`` or ``(times, values)``; ``segments > 1`` for multiple shooting) or
    ``"stochastic"`` (3b: spontaneous sway; ``noise_torque`` and ``measurement_noise`` are
    always free).  The release starts at rest in static tendon balance (the thesis convention)
    at ``alpha0``; ``initial="estimated"`` (default) fits ``alpha0`` as a nuisance (taking the
    first, noisy sample biases the damping by about noise/alpha0 relative), ``"first-sample"``
    takes ``alpha0 = y[0]``, ``"free"`` fits ``alpha0`` and ``alpha_dot0``.  ``start`` maps groups to start values (default 1 for scales, base values
    otherwise); ``bounds`` and ``priors`` map groups to ``(lo, hi)`` and ``(mean, sd)``.
    ``restarts`` optimisations start from ``start`` and from 30 % log-scale perturbations of
    it drawn with PRNG ``seed``; the best is kept (same seed, same result).  ``tol`` is the
    convergence threshold on the Newton decrement (standard errors).  ``progress(label,
    iterations, value)`` is called after every iteration.

    ``model`` picks the model of trajectory fits: ``"full"`` (3.15), ``"quasistatic"``
    (:mod:`stance_jax.model.quasistatic`, 2 states, 4-30x faster) or ``"auto"`` (default): fit with the
    quasi-static model, simulate the full model at its estimate, and refit with the full model
    from there if the two differ by more than ``CHECK_FRACTION`` of the residual SD.  Which model
    produced the estimates, and the check, are in ``result.options["model"]``.
    """
    if objective not in OBJECTIVES:
        raise FitError(f"objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if method not in METHODS:
        raise FitError(f"method {method!r}; expected one of {', '.join(METHODS)}")
    if model not in MODELS:
        raise FitError(f"model {model!r}; expected one of {', '.join(MODELS)}")
    base = P.thesis_parameters() if base is None else base
    free = list(dict.fromkeys(free))
    if objective == "stochastic":
        if torque is not None or segments != 1:
            raise FitError("torque and segments apply to trajectory fits only")
        if model != "auto":
            raise FitError(f"model {model!r} applies to trajectory fits; the stochastic objective always uses "
                           "its 2-mode linear model")
        return _fit_stochastic([trace], free, start, seed, restarts, base, bounds, priors, maxiter, tol, method,
                               progress)[0]
    initials = {"estimated": ["alpha0"], "first-sample": [], "free": ["alpha0", "alpha_dot0"]}
    if initial not in initials:
        raise FitError(f"initial {initial!r}; expected one of {', '.join(initials)}")
    free = free + [n for n in initials[initial] if n not in free]
    return _fit_trajectory(trace, free, start, seed, restarts, base, bounds, priors, torque, segments, maxiter,
                           tol, first_horizon, method, progress, model)


def _fit_trajectory(trace, free, start, seed, restarts, base, bounds, priors, torque, segments, maxiter, tol,
                    first_horizon, method, progress, model):
    t, y = _as_arrays(trace)
    bad = [n for n in free if n in STOCHASTIC_NUISANCES]
    if bad:
        raise FitError(f"{bad} belong to the stochastic objective, not to trajectory fits")
    if segments < 1 or (segments > 1 and (len(t) - 1) // segments < 10):
        raise FitError(f"segments = {segments}: need >= 1 and >= 10 samples per segment")
    groups = tuple(ParameterSpace.from_names(free, bounds, priors).groups)
    space = ParameterSpace(groups)
    values = _start_values(space, base, start, {"alpha0": float(y[0])} if "alpha0" in free else None)
    length = (len(t) - 1) // segments
    seg_states = np.array([[y[k * length], tr.velocity_estimate(t, y, k * length)]
                           for k in range(1, segments)]).ravel() if segments > 1 else np.zeros(0)
    trajectory = tr.TrajectoryData(jnp.asarray(t), jnp.asarray(y), jnp.ones(len(t)), jnp.asarray(t[-1]),
                                   _torque(torque))
    horizons = [float(t[-1])] if segments > 1 else _horizons(float(t[-1]), first_horizon)
    U0 = [np.concatenate([u, seg_states]) for u in _starts(space, values, restarts, seed)]
    stage = functools.partial(_trajectory_fit, groups, segments, trajectory, base, maxiter=maxiter, tol=tol,
                              method=method, progress=progress)
    options = {"segments": segments, "horizons_s": horizons, "method": method,
               "initial_condition": ("tendon balance at " + ("fitted alpha0" if "alpha0" in free else "first sample")
                                     + (", fitted alpha_dot0" if "alpha_dot0" in free else ", at rest"))}

    def result(fit, choice):
        return _result("trajectory", trace, fit["space"], fit["stats"], fit["values_all"], fit["best"],
                       fit["iterations"], fit["status"], fit["history"], fit["goodness"], fit["curves"], seed,
                       restarts, values, options | {"model": choice,
                                                    "solver": tr.MODELS[choice["used"]].settings.describe()})

    if model == "full":
        fit = stage("full", U0, horizons)
        return result(fit, {"requested": "full", "used": "full", "check_max_abs_diff_rad": None,
                            "residual_sd_rad": fit["goodness"]["residual_sd_rad"], "threshold_rad": None,
                            "reason": "full model requested"})
    fit = stage("quasistatic", U0, horizons)
    diff = _full_model_check(groups, segments, trajectory, base, fit)
    sd = fit["goodness"]["residual_sd_rad"]
    check = {"requested": model, "used": "quasistatic", "check_max_abs_diff_rad": diff, "residual_sd_rad": sd,
             "threshold_rad": CHECK_FRACTION * sd}
    within = diff <= CHECK_FRACTION * sd
    reason = (f"full-model check at the quasi-static estimate: max |alpha_full - alpha_quasistatic| = {diff:.3g} "
              f"rad {'<=' if within else '>'} {CHECK_FRACTION:g} x residual SD {sd:.3g} rad")
    quasistatic = result(fit, check | {"reason": reason})
    if not quasistatic.converged:
        reason = f"quasi-static fit did not converge ({quasistatic.message})"
    if model == "quasistatic" or (within and quasistatic.converged):
        if not within and quasistatic.converged:
            reason += "; quasi-static model requested, estimates kept"
            warnings.warn(f"{quasistatic.source}: {reason}", stacklevel=3)
        quasistatic.options["model"]["reason"] = reason
        return quasistatic
    if quasistatic.converged:
        fit = stage("full", [fit["u"]], [float(t[-1])], label="full-model refit")
        reason += "; refitted with the full model from the quasi-static estimate"
    else:
        fit = stage("full", U0, horizons)
        reason += "; fitted with the full model from the start values"
    summary = {k: getattr(quasistatic, k) for k in ("estimates", "std_errors", "converged", "message", "iterations",
                                                    "objective_value")}
    return result(fit, check | {"used": "full", "reason": reason, "quasistatic_fit": summary})


def _trajectory_fit(groups, segments, trajectory, base, model, U0, horizons, *, maxiter, tol, method, progress,
                    label="start"):
    """Optimise objective 3a with ``model`` from each start in ``U0`` over the growing ``horizons``;
    the best run's estimates, uncertainty, goodness and curves (a dict)."""
    space, value_info, preconditioned = _trajectory_objective(groups, segments, tr.MODELS[model].settings, model)
    p = len(space)
    runs = []
    for k, u in enumerate(U0):
        history, iterations, status = [], 0, 0
        for stage, horizon in enumerate(horizons):
            pair = _Pair(_with_horizon(trajectory, horizon), base)
            text = f"{label} {k + 1}/{len(U0)}, {model} model, horizon {horizon:.1f} s"
            stage_tol = tol if stage == len(horizons) - 1 else 0.1
            if method == "fisher-scoring":
                def batch(U, pair=pair):
                    value, grad, info, _, _, ok = value_info(jnp.asarray(U[0]), pair)
                    return value[None], grad[None], info[None], ok[None]

                U, its, statuses, hists = fisher_scoring(batch, np.asarray(u)[None], maxiter=maxiter, tol=stage_tol,
                                                         progress=progress, label=text)
                u, it, status, hist = U[0], int(its[0]), int(statuses[0]), hists[0]
            else:
                u, it, status, hist = _lbfgs(value_info(jnp.asarray(u), pair)[2], preconditioned, u, pair,
                                             maxiter, progress, text)
            iterations += it
            history.extend(hist)
            if status == 3:
                break
        runs.append((u, iterations, status, history))
    t, y = np.asarray(trajectory.t), np.asarray(trajectory.y)
    full = _Pair(_with_horizon(trajectory, t[-1]), base)
    evaluated = [value_info(jnp.asarray(u), full) for u, *_ in runs]
    values_all = [float(e[0]) if bool(e[5]) and s != 3 else math.inf for e, (_, _, s, _) in zip(evaluated, runs)]
    best = int(np.argmin(values_all))
    u, iterations, status, history = runs[best]
    _, _, _, r, J, ok = evaluated[best]
    if not bool(ok):
        status = 3
    r, J = np.asarray(r), np.asarray(J)
    sigma2 = float(np.sum(r**2)) / max(r.shape[0] - len(u), 1)
    neg_prior = lambda x: -space.log_prior(space.to_values(x[:p]))  # noqa: E731
    with np.errstate(invalid="ignore", over="ignore"):  # a failed solve: non-finite r, J, status 3 says so
        F = J.T @ J / sigma2 + np.asarray(jax.hessian(neg_prior)(jnp.asarray(u)))
        grad = J.T @ r / sigma2 + np.asarray(jax.grad(neg_prior)(jnp.asarray(u)))
    names = list(space.names) + [f"segment{k}_{q}" for k in range(1, segments) for q in ("alpha", "alpha_dot")]
    model_rad = y + _sample_residuals(r, len(t), segments)
    resid = model_rad - y
    goodness = {"rmse_rad": float(np.sqrt(np.mean(resid**2))),
                "r2": float(1 - np.sum(resid**2) / np.sum((y - y.mean()) ** 2)),
                "residual_sd_rad": math.sqrt(sigma2)}
    stats = summarise(space, u, F, grad, p, names)
    return {"space": space, "u": np.asarray(u), "stats": stats, "values_all": values_all, "best": best,
            "iterations": int(iterations), "status": status, "history": history, "goodness": goodness,
            "curves": {"time_s": t.tolist(), "measured_rad": y.tolist(), "model_rad": model_rad.tolist()},
            "estimates": stats["estimates"], "std_errors": stats["std_errors"],
            "objective_value": float(values_all[best])}


def _full_model_check(groups, segments, trajectory, base, fit) -> float:
    """max |alpha_full - alpha_quasistatic| over the trace at the quasi-static estimate (rad)."""
    residual = _trajectory_residuals(groups, segments, tr.FIT_SETTINGS, "full")
    n = trajectory.t.shape[0]
    r, ok = residual(jnp.asarray(fit["u"]), _Pair(_with_horizon(trajectory, trajectory.t[-1]), base))
    if not bool(ok):
        return math.inf
    alpha_full = np.asarray(trajectory.y) + _sample_residuals(np.asarray(r), n, segments)
    return float(np.max(np.abs(alpha_full - np.asarray(fit["curves"]["model_rad"]))))


def _sample_residuals(r, n, segments):
    """Residuals of the samples in sample order (dropping multiple shooting's continuity defects)."""
    length = (n - 1) // segments
    body = r[: segments * length + 1]
    return np.pad(body, (0, n - len(body)))


def _lbfgs(info, preconditioned, u, data, maxiter, progress, label):
    """optax L-BFGS under ``jit`` in coordinates whitened by the information ``info`` at ``u``."""
    L = jnp.asarray(whitener(np.asarray(info)))
    out = minimize(preconditioned, jnp.zeros_like(jnp.asarray(u)), (data, jnp.asarray(u), L), maxiter=maxiter,
                   gtol=1e-3, progress=None if progress is None else (lambda i, v: progress(label, i, v)))
    hist = np.asarray(out.history)[: int(out.iterations)].tolist()
    return np.asarray(u + L @ out.v), int(out.iterations), int(out.status), hist


def _stochastic_data(trace):
    t, y = _as_arrays(trace)
    return st.StochasticData(jnp.asarray(y - y.mean()), jnp.asarray(t[1] - t[0]), jnp.ones(len(y)))


def _noise_for_variance(var, base, dt):
    """The noise intensity that gives the thesis model the trace's variance (a start value)."""
    f = jnp.linspace(0.005, 0.5 / dt, 4000)
    psd = np.asarray(st.model_spectrum(st.sway_model(base), 1.0, 0.0, dt, f))
    unit = float(np.trapezoid(psd, np.asarray(f)))
    return math.sqrt(var / unit) if unit > 0 and math.isfinite(unit) else 1.0


def _fit_stochastic(traces, free, start, seed, restarts, base, bounds, priors, maxiter, tol, method, progress):
    names = list(free) + [n for n in STOCHASTIC_NUISANCES if n not in free]
    bad = [n for n in names if n in ("alpha0", "alpha_dot0")]
    if bad:
        raise FitError(f"{bad} belong to trajectory fits, not to the stochastic objective")
    space, value_info, preconditioned = _stochastic_objective(
        tuple(ParameterSpace.from_names(names, bounds, priors).groups))
    datas = [_stochastic_data(x) for x in traces]
    n_max = max(d.y.shape[0] for d in datas)
    batch = st.StochasticData(
        jnp.stack([jnp.pad(d.y, (0, n_max - d.y.shape[0])) for d in datas]),
        jnp.stack([d.dt for d in datas]),
        jnp.stack([jnp.pad(d.weight, (0, n_max - d.y.shape[0])) for d in datas]))
    R = len(traces)
    bases = jax.tree.map(lambda x: jnp.broadcast_to(x, (R,) + x.shape), base)
    pairs = (batch, bases)
    starts = []
    for d in datas:
        var, dt = float(jnp.var(d.y)), float(d.dt)
        guess = {"noise_torque": _noise_for_variance(var, space.apply(base, jnp.asarray(
            [space.default_start(base)[n] for n in space.names])), dt),
            "measurement_noise": max(0.05 * math.sqrt(var), 1e-8)}
        starts.append(_start_values(space, base, start, guess))
    U0 = np.stack([_starts(space, s, restarts, seed) for s in starts], axis=1)  # (restarts, R, p)

    def vi(U):
        value, grad, info, ok = value_info(jnp.asarray(U), pairs)
        return value, grad, info, ok

    runs = []
    for k in range(U0.shape[0]):
        label = f"start {k + 1}/{U0.shape[0]}"
        if method == "fisher-scoring":
            runs.append(fisher_scoring(vi, U0[k], maxiter=maxiter, tol=tol, progress=progress, label=label))
        else:
            info = np.asarray(vi(U0[k])[2])
            L = jnp.asarray(whitener(info))
            out = minimize(preconditioned, jnp.zeros_like(jnp.asarray(U0[k])), (pairs, jnp.asarray(U0[k]), L),
                           maxiter=maxiter, gtol=1e-3, batched=True,
                           progress=None if progress is None else (lambda i, v, label=label: progress(label, i, v)))
            U = U0[k] + np.einsum("rij,rj->ri", np.asarray(L), np.asarray(out.v))
            hist = [np.asarray(h)[: int(i)].tolist() for h, i in zip(out.history, out.iterations)]
            runs.append((U, np.asarray(out.iterations), np.asarray(out.status), hist))
    finals = [vi(run[0]) for run in runs]
    values = np.array([[float(v) if bool(o) else np.inf for v, o in zip(f[0], f[3])] for f in finals])
    best = np.argmin(values, axis=0)
    results = []
    for i, trace in enumerate(traces):
        b = int(best[i])
        U, its, statuses, hists = runs[b]
        _, grad, info, ok = (np.asarray(x)[i] for x in finals[b])
        status = int(statuses[i]) if bool(ok) else 3
        u = U[i]
        stats = summarise(space, u, info, grad, len(space), list(space.names))
        v = space.to_values(jnp.asarray(u))
        model = st.sway_model(space.apply(base, v))
        dt = float(datas[i].dt)
        f, pxx = st.welch_spectrum(np.asarray(datas[i].y), dt)
        psd = np.asarray(st.model_spectrum(model, v[space.index("noise_torque")],
                                           v[space.index("measurement_noise")], dt, jnp.asarray(f)))
        eig = np.linalg.eigvals(np.asarray(model.A))
        ratio = np.log10(pxx / psd)
        peak = f[np.argmax(psd)]
        goodness = {
            "spectrum_log10_rms_ratio": float(np.sqrt(np.mean(ratio**2))),
            "spectrum_log10_rms_ratio_below_1Hz": float(np.sqrt(np.mean(ratio[f < 1] ** 2))),
            "measured_power_median_Hz": float(f[np.searchsorted(np.cumsum(pxx) / np.sum(pxx), 0.5)]),
            "model_power_median_Hz": float(f[np.searchsorted(np.cumsum(psd) / np.sum(psd), 0.5)]),
            "model_peak_Hz": float(peak),
            "sway_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
            "upright_stable": bool(np.all(eig.real < 0)),
            "measured_sd_rad": float(np.std(np.asarray(datas[i].y))),
        }
        curves = {"frequency_Hz": f.tolist(), "measured_psd": pxx.tolist(), "model_psd": psd.tolist()}
        results.append(_result("stochastic", trace, space, stats, values[:, i].tolist(), b, int(its[i]), status,
                               hists[i], goodness, curves, seed, restarts, starts[i],
                               {"samples": int(datas[i].y.shape[0]), "sample_interval_s": dt, "burn_in": 2,
                                "method": method, "detrend": "mean removed",
                                "model": {"used": "stochastic-linear",
                                          "reason": "linearised about upright, 2 slowest modes (modal truncation)"}}))
    return results


def fit_batch(traces: Sequence, free: Sequence[str] = ("stiffness_scale", "damping_scale"),
              objective: str = "stochastic", start: Mapping[str, float] | None = None, seed: int = 0, *,
              restarts: int = 1, base: P.Params | None = None, bounds: Mapping | None = None,
              priors: Mapping | None = None, maxiter: int = 50, tol: float = 1e-3, method: str = "fisher-scoring",
              progress=None, **trajectory_options) -> list[FitResult]:
    """One :class:`FitResult` per trace.  Stochastic fits of all traces run as one vmapped
    optimisation (traces of unequal length are padded with zero-weight samples); trajectory fits
    run in turn, sharing one compiled solver."""
    if not traces:
        raise FitError("fit_batch needs at least one trace")
    base = P.thesis_parameters() if base is None else base
    if objective == "stochastic":
        if trajectory_options:
            raise FitError(f"options {sorted(trajectory_options)} apply to trajectory fits only")
        if method not in METHODS:
            raise FitError(f"method {method!r}; expected one of {', '.join(METHODS)}")
        return _fit_stochastic(list(traces), list(dict.fromkeys(free)), start, seed, restarts, base, bounds, priors,
                               maxiter, tol, method, progress)
    return [fit_trace(x, free, objective, start, seed, restarts=restarts, base=base, bounds=bounds, priors=priors,
                      maxiter=maxiter, tol=tol, method=method, progress=progress, **trajectory_options)
            for x in traces]


__all__ = ["CHECK_FRACTION", "METHODS", "MODELS", "OBJECTIVES", "fit_batch", "fit_trace"]
