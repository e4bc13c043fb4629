"""``fit_trace`` and ``fit_batch``: fits of recorded traces, by name, on :func:`fit.fit`.

They build the objective of each trace (:class:`~fit.trajectory.TrajectoryObjective` of a
release or perturbation, :class:`~fit.stochastic.StochasticObjective` of spontaneous sway), the
free quantities from their names (:mod:`fit.names`) and the model of a fit under feedback, then
call :func:`fit.fit`.  ``Auto()`` fits the quasi-static model first and checks it against the
full model (``docs/fitting.md``); active fits get their default prior, delay restarts and
likelihood sample rate here.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from stance_jax import processes
from stance_jax.model import AbstractAnkleModel, Auto, FullModel, QuasiStaticModel
from stance_jax.model import params as P
from stance_jax.model.control import ClosedLoop

from .active import ACTIVE_RATE_HZ, DELAY_RESTARTS, feedback_model, passive_stiffness_prior
from .core import fit
from .free import NOISE_NUISANCES, FitError
from .groups import ParameterSpace
from .names import CONTROL_NAMES
from .release import model_angle
from .result import FitResult, attach_comparison
from .solvers import FisherScoring
from .stochastic import StochasticObjective
from .traces import as_arrays
from .trajectory import TrajectoryObjective

OBJECTIVES = ("trajectory", "stochastic")
INITIAL = {"estimated": ["alpha0"], "first-sample": [], "free": ["alpha0", "alpha_dot0"]}
"""Release start conditions and the nuisances each one fits."""


def fit_trace(
    trace,
    free: Sequence[str] = ("stiffness_scale", "damping_scale"),
    objective: str = "trajectory",
    start: Mapping[str, float] | None = None,
    seed: int = 0,
    *,
    model=Auto(),
    method=None,
    restarts: int = 1,
    base: P.Params | None = None,
    bounds: Mapping | None = None,
    priors: Mapping | None = None,
    torque=None,
    segments: int = 1,
    maxiter: int | None = None,
    first_horizon: float = 2.0,
    initial: str = "estimated",
    progress=None,
    controller=None,
    compare: bool = False,
    sample_rate: float | None | str = "auto",
    noise_corner_hz: float | None = None,
) -> FitResult:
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

    Stochastic fits under neural feedback (:mod:`fit.stochastic`): ``controller`` is a
    ``DelayedPD`` (its fields are the start values, or the fixed values of control groups that
    are not free) or None; free control groups (``control_stiffness``, ``control_damping``,
    ``control_delay``, ``control_integral``, ``noise_corner_hz``) without a controller close the
    loop with ``DelayedPD`` at the default starts of :data:`fit.free.CONTROL`.  ``sample_rate``
    (Hz) subsamples the trace for the likelihood (``"auto"``: :data:`ACTIVE_RATE_HZ` for active
    fits and comparisons, every sample for passive ones; ``None``: every sample); ``compare=True``
    also fits the passive model to the same samples and fills ``comparison``.  The torque noise
    is white unless ``noise_corner_hz`` is free or given (a fixed corner, Hz: low-pass noise).  A
    free ``stiffness_scale`` of an active fit gets the prior :data:`PASSIVE_STIFFNESS_PRIOR_MGH`
    unless ``priors`` names it (``priors={"stiffness_scale": None}``: none), and ``derived`` reports
    the passive, neural and total stiffness (:func:`fit.derived.stiffness_decomposition`).
    """
    if objective not in OBJECTIVES:
        raise FitError(f"objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if not isinstance(model, (AbstractAnkleModel, Auto)):
        raise FitError(
            f"model {model!r}; expected one of auto, full, quasistatic "
            "(Auto(), FullModel() or QuasiStaticModel() from stance_jax.model)"
        )
    base = P.thesis_parameters() if base is None else base
    P.validate(base, source="fit: base parameters")
    free = list(dict.fromkeys(free))
    if objective == "stochastic":
        if torque is not None or segments != 1:
            raise FitError("torque and segments apply to trajectory fits only")
        if not isinstance(model, Auto):
            raise FitError(
                f"model {model.name!r} applies to trajectory fits; the stochastic objective always "
                "uses its 2-mode linear model"
            )
        return _fit_stochastic(
            [trace],
            free,
            start,
            seed,
            restarts=restarts,
            base=base,
            bounds=bounds,
            priors=priors,
            maxiter=maxiter,
            method=method,
            progress=progress,
            controller=controller,
            compare=compare,
            sample_rate=sample_rate,
            noise_corner_hz=noise_corner_hz,
            pad_to=0,
        )[0]
    if controller is not None or compare or sample_rate != "auto" or noise_corner_hz is not None:
        raise FitError("controller, compare and sample_rate apply to stochastic fits only")
    if initial not in INITIAL:
        raise FitError(f"initial {initial!r}; expected one of {', '.join(INITIAL)}")
    free = free + [n for n in INITIAL[initial] if n not in free]
    options = dict(
        start=start,
        restarts=restarts,
        seed=seed,
        max_steps=50 if maxiter is None else maxiter,
        progress=progress,
    )
    space = ParameterSpace.from_names(free, bounds, priors)

    def objective_of(model):
        return TrajectoryObjective.from_trace(
            trace,
            model=model,
            torque=torque,
            segments=segments,
            first_horizon=first_horizon,
            base=base,
        )

    method = FisherScoring() if method is None else method
    if isinstance(model, FullModel):
        return fit(objective_of(model), space.groups, method, **options)
    return _auto(objective_of, space, method, model, options)


def _auto(objective_of, space, method, model, options) -> FitResult:
    """The quasi-static fit, checked against the full model at its estimate and, for ``Auto()``,
    refitted with the full model where they disagree (module docstring)."""
    fraction = model.residual_fraction if isinstance(model, Auto) else Auto().residual_fraction
    full = objective_of(FullModel(friction=model.friction))
    quasistatic = fit(
        objective_of(QuasiStaticModel(friction=model.friction)), space.groups, method, **options
    )
    bound = full.bind(ParameterSpace(full.free_quantities(space.groups)))
    angle = model_angle(bound, bound.internal_start(quasistatic.estimates))
    diff = (
        np.inf
        if angle is None
        else float(np.max(np.abs(angle - np.asarray(quasistatic.curves["model_rad"]))))
    )
    sd = quasistatic.goodness["residual_sd_rad"]
    check = {
        "requested": model.name if not isinstance(model, Auto) else "auto",
        "used": "quasistatic",
        "check_max_abs_diff_rad": diff,
        "residual_sd_rad": sd,
        "threshold_rad": fraction * sd,
    }
    within = diff <= fraction * sd
    reason = (
        "full-model check at the quasi-static estimate: max |alpha_full - alpha_quasistatic| = "
        f"{diff:.3g} rad {'<=' if within else '>'} {fraction:g} x residual SD {sd:.3g} rad"
    )
    quasistatic.options["model"] = check | {"reason": reason}
    if not quasistatic.converged:
        reason = f"quasi-static fit did not converge ({quasistatic.message})"
    if not isinstance(model, Auto) or (within and quasistatic.converged):
        if not within and quasistatic.converged:
            reason += "; quasi-static model requested, estimates kept"
            warnings.warn(f"{quasistatic.source}: {reason}", stacklevel=3)
        quasistatic.options["model"]["reason"] = reason
        return quasistatic
    if quasistatic.converged:
        last = dataclasses.replace(full, horizons=full.horizons[-1:])
        result = fit(
            last,
            space.groups,
            method,
            **(options | {"start": quasistatic.estimates, "restarts": 1}),
            label="full-model refit",
        )
        result.start, result.restarts = quasistatic.start, options["restarts"]
        reason += "; refitted with the full model from the quasi-static estimate"
    else:
        result = fit(full, space.groups, method, **options)
        reason += "; fitted with the full model from the start values"
    summary = {
        k: getattr(quasistatic, k)
        for k in (
            "estimates",
            "std_errors",
            "converged",
            "message",
            "iterations",
            "objective_value",
        )
    }
    result.options["model"] = check | {"used": "full", "reason": reason, "quasistatic_fit": summary}
    return result


def fit_batch(
    traces: Sequence,
    free: Sequence[str] = ("stiffness_scale", "damping_scale"),
    objective: str = "stochastic",
    start: Mapping[str, float] | None = None,
    seed: int = 0,
    *,
    restarts: int = 1,
    base: P.Params | None = None,
    bounds: Mapping | None = None,
    priors: Mapping | None = None,
    maxiter: int | None = None,
    method=None,
    progress=None,
    controller=None,
    compare: bool = False,
    sample_rate: float | None | str = "auto",
    noise_corner_hz: float | None = None,
    **trajectory_options,
) -> list[FitResult]:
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
        return processes.shared(
            lambda share: [
                fit_trace(
                    x,
                    free,
                    objective,
                    start,
                    seed,
                    restarts=restarts,
                    base=base,
                    bounds=bounds,
                    priors=priors,
                    maxiter=maxiter,
                    method=method,
                    progress=progress,
                    **trajectory_options,
                )
                for x in share
            ],
            traces,
            lambda: processes.digest(*(a for x in traces for a in as_arrays(x))),
        )
    if trajectory_options:
        raise FitError(f"options {sorted(trajectory_options)} apply to trajectory fits only")
    pad = max(
        len(as_arrays(x)[1]) for x in traces
    )  # each process's share padded as the whole batch
    options = dict(
        restarts=restarts,
        base=base,
        bounds=bounds,
        priors=priors,
        maxiter=maxiter,
        method=method,
        progress=progress,
        controller=controller,
        compare=compare,
        sample_rate=sample_rate,
        noise_corner_hz=noise_corner_hz,
    )
    return processes.shared(
        lambda share: _fit_stochastic(
            [traces[i] for i in share],
            list(dict.fromkeys(free)),
            start,
            seed,
            pad_to=pad,
            **options,
        ),
        range(len(traces)),
        lambda: processes.digest(*(as_arrays(x)[1] for x in traces)),
    )


def _fit_stochastic(
    traces,
    free,
    start,
    seed,
    *,
    restarts,
    base,
    bounds,
    priors,
    maxiter,
    method,
    progress,
    controller,
    compare,
    sample_rate,
    noise_corner_hz,
    pad_to,
) -> list[FitResult]:
    """Stochastic fits of ``traces`` as one vmapped optimisation (:func:`fit_batch`)."""
    model, noise = feedback_model(free, controller, noise_corner_hz)
    active = isinstance(model, ClosedLoop)
    if compare and not active:
        raise FitError(
            "compare=True compares a passive fit with an active one: give a controller or free "
            "control groups"
        )
    user_priors = priors
    stiffness_prior = passive_stiffness_prior(base) if active else None
    if active and "stiffness_scale" in free and "stiffness_scale" not in (priors or {}):
        priors = dict(priors or {}) | {"stiffness_scale": stiffness_prior}
    rate = (ACTIVE_RATE_HZ if active or compare else None) if sample_rate == "auto" else sample_rate
    objectives = [
        StochasticObjective.from_trace(x, model=model, noise=noise, sample_rate=rate, base=base)
        for x in traces
    ]
    # the noise nuisances join by name, so that bounds and priors may name them
    space = ParameterSpace.from_names(
        free + [n for n in NOISE_NUISANCES if n not in free], bounds, priors
    )
    given = {"stiffness_scale": stiffness_prior[0]} if active and "stiffness_scale" in free else {}
    variants = (
        [{"control_delay": d} for d in DELAY_RESTARTS] if active and "control_delay" in free else []
    )
    results = fit(
        objectives,
        space.groups,
        method,
        start=given | dict(start or {}),
        start_variants=variants,
        restarts=restarts,
        seed=seed,
        max_steps=maxiter,
        progress=progress,
        pad_to=pad_to,
    )
    if compare:
        passive_free = [n for n in free if n not in CONTROL_NAMES]
        passive_bounds = {k: v for k, v in (bounds or {}).items() if k not in CONTROL_NAMES}
        passive_priors = {k: v for k, v in (user_priors or {}).items() if k not in CONTROL_NAMES}
        passive_start = {k: v for k, v in (start or {}).items() if k not in CONTROL_NAMES}
        passive = _fit_stochastic(
            traces,
            passive_free,
            passive_start,
            seed,
            restarts=restarts,
            base=base,
            bounds=passive_bounds,
            priors=passive_priors,
            maxiter=maxiter,
            method=method,
            progress=None,
            controller=None,
            compare=False,
            sample_rate=rate,
            noise_corner_hz=None,
            pad_to=pad_to,
        )  # passive: white torque noise
        results = [attach_comparison(a, p) for a, p in zip(results, passive)]
    return results
