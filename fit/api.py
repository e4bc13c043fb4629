"""``fit_trace`` and ``fit_batch``: the user-facing fits (objectives 3a and 3b).

Both objectives are negative log-likelihoods in the unconstrained coordinates ``u`` of
:mod:`fit.groups`, minimised by a solver object (:mod:`fit.solvers`): by default :class:`FisherScoring` (measured
faster than ``optx.LevenbergMarquardt`` on release fits, ``docs/fitting.md``); optimistix
least-squares solvers work on the trajectory objective, optimistix minimisers (``optx.LBFGS``)
on either.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from stance_jax import processes
from stance_jax.model import AbstractAnkleModel, Auto
from stance_jax.model import params as P
from stance_jax.model.inputs import TabulatedTorque, ZeroTorque

from stance_jax.model.control import DelayedPD, Passive

from .closed_loop import CONTROL_FIELDS, ClosedLoopSpec
from .derived import gravitational_stiffness, passive_elastic_stiffness
from .groups import CONTROL, FitError, ParameterSpace
from .release import ReleaseProblem, fit_release
from .result import FitResult, attach_comparison
from .solvers import FisherScoring, describe
from .spontaneous import NUISANCES, fit_spontaneous
from .trajectory import TrajectoryData

OBJECTIVES = ("trajectory", "stochastic")
INITIAL = {"estimated": ["alpha0"], "first-sample": [], "free": ["alpha0", "alpha_dot0"]}
"""Release start conditions and the nuisances each one fits."""
ACTIVE_RATE_HZ = 5.0
"""Likelihood sample rate of active fits and comparisons (the readers' 10 Hz low-pass; docs/fitting.md)."""
PASSIVE_STIFFNESS_PRIOR_MGH = (0.6, 0.3)
"""Default prior (mean, sd) of the passive elastic stiffness in active fits with ``stiffness_scale`` free, in
m g h: quiet stance does not separate passive from neural stiffness (docs/fitting.md), and the literature puts
the passive share at 0.07-0.14 (Pasma et al. 2017), 0.67 (Loram et al. 2007, small rotations) and 0.91 +/- 0.23
m g h (Loram & Lakie 2002).  Also the start of ``stiffness_scale``."""
DELAY_RESTARTS = (0.08, 0.25)
"""Extra starts of the delay (s) in active fits, besides the controller's own."""
ACTIVE_MAXITER = 200
"""Iteration cap of active fits (quasi-Newton, optx.BFGS, by default)."""
CONSTANT_ANGLE_RAD = 1e-12
"""A trace whose angle varies by no more than this (rad; far below any sensor's resolution) is constant:
it carries no sway, and its Fisher information is singular (refused before the fit)."""


def fit_trace(trace, free: Sequence[str] = ("stiffness_scale", "damping_scale"), objective: str = "trajectory",
              start: Mapping[str, float] | None = None, seed: int = 0, *, model=Auto(), method=None,
              restarts: int = 1, base: P.Params | None = None, bounds: Mapping | None = None,
              priors: Mapping | None = None, torque=None, segments: int = 1, maxiter: int | None = None,
              first_horizon: float = 2.0, initial: str = "estimated", progress=None, controller=None,
              compare: bool = False, sample_rate: float | None | str = "auto",
              noise_corner_hz: float | None = None) -> FitResult:
    """Fit the free groups to one trace (anything with ``time_s``, ``angle_rad`` and ``source``).

    ``objective="trajectory"`` (3a: release/perturbation responses; known input ``torque`` as a
    ``TabulatedTorque`` or ``(times, values)``; ``segments > 1`` for multiple shooting) or
    ``"stochastic"`` (3b: spontaneous sway; ``noise_torque`` and ``measurement_noise`` always free).
    A release starts at rest in tendon balance at ``alpha0``: ``initial="estimated"`` fits it,
    ``"first-sample"`` takes the first sample, ``"free"`` fits ``alpha0`` and ``alpha_dot0``.
    ``model`` is ``Auto()`` (quasi-static, checked against and if need be refitted with the full
    model), ``QuasiStaticModel()`` or ``FullModel()``; ``method`` a solver object (None: the
    objective's default).  ``start``, ``bounds`` and ``priors`` map groups to start values,
    ``(lo, hi)`` and ``(mean, sd)``; ``restarts`` runs also start from 30 % log-scale perturbations
    drawn with PRNG ``seed``, the best kept.  ``progress(label, iterations, value)`` reports.

    Stochastic fits under neural feedback (:mod:`fit.closed_loop`): ``controller`` is a
    ``DelayedPD`` (its fields are the start values, or the fixed values of control groups that
    are not free) or None; free control groups (``control_stiffness``, ``control_damping``,
    ``control_delay``, ``control_integral``, ``noise_corner_hz``) without a controller close the
    loop with ``DelayedPD`` at the default starts of :data:`fit.groups.CONTROL`.  ``sample_rate``
    (Hz) subsamples the trace for the likelihood (``"auto"``: :data:`ACTIVE_RATE_HZ` for active
    fits and comparisons, every sample for passive ones; ``None``: every sample); ``compare=True``
    also fits the passive model to the same samples and fills ``comparison``.  The torque noise
    is white unless ``noise_corner_hz`` is free or given (a fixed corner, Hz: low-pass noise).  A free
    ``stiffness_scale`` of an active fit gets the prior :data:`PASSIVE_STIFFNESS_PRIOR_MGH` unless ``priors``
    names it (``priors={"stiffness_scale": None}``: none), and ``derived`` reports the passive, neural and
    total stiffness (:func:`fit.derived.stiffness_decomposition`).
    """
    if objective not in OBJECTIVES:
        raise FitError(f"objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if not isinstance(model, (AbstractAnkleModel, Auto)):
        raise FitError(f"model {model!r}; expected one of auto, full, quasistatic "
                       "(Auto(), FullModel() or QuasiStaticModel() from stance_jax.model)")
    base = P.thesis_parameters() if base is None else base
    P.validate(base, source="fit: base parameters")
    free = list(dict.fromkeys(free))
    if objective == "stochastic":
        if torque is not None or segments != 1:
            raise FitError("torque and segments apply to trajectory fits only")
        if not isinstance(model, Auto):
            raise FitError(f"model {model.name!r} applies to trajectory fits; the stochastic objective always "
                           "uses its 2-mode linear model")
        return fit_batch([trace], free, "stochastic", start, seed, restarts=restarts, base=base, bounds=bounds,
                         priors=priors, maxiter=maxiter, method=method, progress=progress, controller=controller,
                         compare=compare, sample_rate=sample_rate, noise_corner_hz=noise_corner_hz)[0]
    if controller is not None or compare or sample_rate != "auto" or noise_corner_hz is not None:
        raise FitError("controller, compare and sample_rate apply to stochastic fits only")
    if initial not in INITIAL:
        raise FitError(f"initial {initial!r}; expected one of {', '.join(INITIAL)}")
    free = free + [n for n in INITIAL[initial] if n not in free]
    problem = _release_problem(trace, free, start, seed, restarts, base, bounds, priors, torque, segments,
                               50 if maxiter is None else maxiter, first_horizon,
                               FisherScoring() if method is None else method, progress)
    return fit_release(problem, model)


def fit_batch(traces: Sequence, free: Sequence[str] = ("stiffness_scale", "damping_scale"),
              objective: str = "stochastic", start: Mapping[str, float] | None = None, seed: int = 0, *,
              restarts: int = 1, base: P.Params | None = None, bounds: Mapping | None = None,
              priors: Mapping | None = None, maxiter: int | None = None, method=None, progress=None,
              controller=None,
              compare: bool = False, sample_rate: float | None | str = "auto",
              noise_corner_hz: float | None = None, **trajectory_options) -> list[FitResult]:
    """One :class:`FitResult` per trace.  Stochastic fits of all traces run as one vmapped
    optimisation (traces of unequal length are padded with zero-weight samples); trajectory fits
    run in turn, sharing one compiled solver.  Under ``jax.distributed`` each process fits every
    n-th trace and every process returns all the results, in order, with the numbers of one process
    (:func:`stance_jax.processes.shared`; every process must pass the same traces)."""
    if not traces:
        raise FitError("fit_batch needs at least one trace")
    base = P.thesis_parameters() if base is None else base
    P.validate(base, source="fit: base parameters")
    if objective != "stochastic":
        maxiter = 50 if maxiter is None else maxiter
        if controller is not None or compare or sample_rate != "auto":
            raise FitError("controller, compare and sample_rate apply to stochastic fits only")
        return processes.shared(lambda share: [
            fit_trace(x, free, objective, start, seed, restarts=restarts, base=base, bounds=bounds, priors=priors,
                      maxiter=maxiter, method=method, progress=progress, **trajectory_options) for x in share],
            traces, lambda: processes.digest(*(a for x in traces for a in _as_arrays(x))))
    if trajectory_options:
        raise FitError(f"options {sorted(trajectory_options)} apply to trajectory fits only")
    free = list(dict.fromkeys(free))
    spec, control_start = closed_loop_spec(free, controller, noise_corner_hz)
    user_priors = priors
    stiffness_prior = passive_stiffness_prior(base) if spec is not None else None
    if spec is not None and "stiffness_scale" in free and "stiffness_scale" not in (priors or {}):
        priors = dict(priors or {}) | {"stiffness_scale": stiffness_prior}
    rate = (ACTIVE_RATE_HZ if spec is not None or compare else None) if sample_rate == "auto" else sample_rate
    arrays = [_subsample(*_as_arrays(x), rate, getattr(x, "source", "trace")) for x in traces]
    user_method, user_maxiter = method, maxiter
    if method is None:  # the closed loop's information is near-singular (docs/fitting.md): quasi-Newton copes
        method = FisherScoring() if spec is None else optx.BFGS(rtol=1e-8, atol=1e-3)
    if maxiter is None:
        maxiter = 50 if spec is None else ACTIVE_MAXITER

    def starts(space, base, guess):
        extra = dict(guess)
        if spec is not None:
            extra |= {k: v for k, v in control_start.items() if k in space.names}
            if "stiffness_scale" in space.names:
                extra["stiffness_scale"] = stiffness_prior[0]
        values = _start_values(space, base, start, extra)
        U = _starts(space, values, restarts, seed)
        if spec is not None and "control_delay" in space.names:  # the delay's likelihood can be multimodal
            U = np.concatenate([U] + [_starts(space, values | {"control_delay": d}, 1, seed)
                                      for d in DELAY_RESTARTS], axis=0)
        return values, U

    pad = max(len(y) for _, y in arrays)  # each process's share padded as the whole batch: the same numbers
    results = processes.shared(lambda share: fit_spontaneous(
        [traces[i] for i in share], [arrays[i][0] for i in share], [arrays[i][1] for i in share], free, base=base,
        bounds=bounds, priors=priors, starts=starts, seed=seed, maxiter=maxiter, method=method, progress=progress,
        closed_loop=spec, sample_rate=rate, pad_to=pad), range(len(traces)),
        lambda: processes.digest(*(y for _, y in arrays)))
    if compare:
        if spec is None:
            raise FitError("compare=True compares a passive fit with an active one: give a controller or free "
                           "control groups")
        passive_free = [n for n in free if n not in CONTROL]
        passive_bounds = {k: v for k, v in (bounds or {}).items() if k not in CONTROL}
        passive_priors = {k: v for k, v in (user_priors or {}).items() if k not in CONTROL}
        passive_start = {k: v for k, v in (start or {}).items() if k not in CONTROL}
        passive = fit_batch(traces, passive_free, "stochastic", passive_start, seed, restarts=restarts, base=base,
                            bounds=passive_bounds, priors=passive_priors, maxiter=user_maxiter, method=user_method,
                            sample_rate=rate)   # passive: white torque noise, the model of today
        results = [attach_comparison(a, p) for a, p in zip(results, passive)]
    return results


def passive_stiffness_prior(base: P.Params) -> tuple[float, float]:
    """:data:`PASSIVE_STIFFNESS_PRIOR_MGH` as a prior (mean, sd) of ``stiffness_scale`` on ``base``."""
    per_scale = float(passive_elastic_stiffness(base)) / float(gravitational_stiffness(base))
    mean, sd = PASSIVE_STIFFNESS_PRIOR_MGH
    return mean / per_scale, sd / per_scale


def closed_loop_spec(free, controller, noise_corner_hz=None):
    """The :class:`ClosedLoopSpec` of a stochastic fit and the control start values (None, {}: passive)."""
    control_free = [n for n in free if n in CONTROL]
    if noise_corner_hz is not None and not (np.isfinite(float(noise_corner_hz)) and float(noise_corner_hz) > 0):
        raise FitError(f"noise_corner_hz = {noise_corner_hz!r}: expected a positive finite frequency (Hz)")
    if noise_corner_hz is not None and controller is None and not control_free:
        raise FitError("noise_corner_hz applies to fits under neural feedback: give a controller")
    if controller is None and not control_free:
        return None, {}
    if isinstance(controller, Passive):
        if control_free:
            raise FitError(f"{control_free} are free but the controller is Passive(): use DelayedPD(...)")
        return None, {}
    if controller is None:
        controller = DelayedPD(CONTROL["control_stiffness"][1], CONTROL["control_damping"][1],
                               CONTROL["control_delay"][1],
                               CONTROL["control_integral"][1] if "control_integral" in control_free else None)
    if not isinstance(controller, DelayedPD):
        raise FitError(f"controller {controller!r}; expected DelayedPD(...), Passive() or None")
    if "control_integral" in control_free and controller.integral is None:
        controller = DelayedPD(controller.stiffness, controller.damping, controller.delay,
                               CONTROL["control_integral"][1], pade_order=controller.pade_order)
    values = [controller.stiffness, controller.damping, controller.delay,
              0.0 if controller.integral is None else controller.integral,
              CONTROL["noise_corner_hz"][1] if noise_corner_hz is None else float(noise_corner_hz)]
    for name, value in zip(CONTROL_FIELDS, values):
        if not np.isfinite(float(value)) or float(value) < 0 or (name == "control_delay" and not float(value) > 0):
            raise FitError(f"controller {name} = {float(value)!r}: expected a finite "
                           + ("positive" if name == "control_delay" else "non-negative") + " number")
    spec = ClosedLoopSpec(jnp.asarray([float(x) for x in values]), "pd", controller.pade_order,
                          controller.integral is not None, "noise_corner_hz" in free or noise_corner_hz is not None)
    return spec, {n: float(x) for n, x in zip(CONTROL_FIELDS, values) if n != "noise_corner_hz"}


def _subsample(t, y, rate, source):
    """Every k-th sample, ``k = round(fs / rate)`` (the likelihood's sample rate; module of docs/fitting.md)."""
    if rate is None:
        return t, y
    rate = float(rate)
    fs = 1.0 / (t[1] - t[0])
    if not (np.isfinite(rate) and rate > 0):
        raise FitError(f"sample_rate = {rate!r} Hz; expected a positive number or None")
    k = max(1, int(round(fs / rate)))
    if len(y[::k]) < 20:
        raise FitError(f"{source}: {len(y[::k])} samples at {fs / k:.3g} Hz; a fit needs at least 20")
    return t[::k], y[::k]


def _release_problem(trace, free, start, seed, restarts, base, bounds, priors, torque, segments, maxiter,
                     first_horizon, method, progress) -> ReleaseProblem:
    t, y = _as_arrays(trace)
    bad = [n for n in free if n in NUISANCES]
    if bad:
        raise FitError(f"{bad} belong to the stochastic objective, not to trajectory fits")
    if segments < 1 or (segments > 1 and (len(t) - 1) // segments < 10):
        raise FitError(f"segments = {segments}: need >= 1 and >= 10 samples per segment")
    space = ParameterSpace.from_names(free, bounds, priors)
    values = _start_values(space, base, start, {"alpha0": float(y[0])} if "alpha0" in free else None)
    length = (len(t) - 1) // segments
    seg_states = np.array([[y[k * length], _velocity(t, y, k * length)] for k in range(1, segments)]).ravel()
    data = TrajectoryData(jnp.asarray(t), jnp.asarray(y), jnp.ones(len(t)), jnp.asarray(t[-1]), _torque(torque))
    horizons = [float(t[-1])] if segments > 1 else _horizons(float(t[-1]), first_horizon)
    U0 = np.stack([np.concatenate([u, seg_states]) for u in _starts(space, values, restarts, seed)])
    initial = ("tendon balance at " + ("fitted alpha0" if "alpha0" in free else "first sample")
               + (", fitted alpha_dot0" if "alpha_dot0" in free else ", at rest"))
    options = {"segments": segments, "horizons_s": horizons, "method": describe(method), "initial_condition": initial}
    return ReleaseProblem(trace, space, base, data, segments, U0, horizons, method, maxiter, progress, values, seed,
                          restarts, options)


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
    if np.ptp(y) <= CONSTANT_ANGLE_RAD:
        raise FitError(f"{src}: the angle is constant ({float(y[0]):.6g} rad at all {len(y)} samples): "
                       "there is no sway to fit")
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


def _velocity(t, y, index: int, half_width: int = 3) -> float:
    """Angular velocity at sample ``index`` by a local least-squares line (start of a segment)."""
    lo, hi = max(0, index - half_width), min(len(y), index + half_width + 1)
    tt, yy = t[lo:hi], y[lo:hi]
    return float(np.polyfit(tt - tt.mean(), yy, 1)[0])
