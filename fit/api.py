"""``fit_trace`` and ``fit_batch``: fits of recorded traces on :func:`fit.fit`.

They build the objective of each trace (:class:`~fit.trajectory.TrajectoryObjective` of a
release or perturbation, :class:`~fit.stochastic.StochasticObjective` of spontaneous sway), the
nuisances it needs and the model of a fit under feedback around the free quantities given as
values (:mod:`fit.free`; their names are the command line's grammar, ``stance_jax/cli/``), then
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
from stance_jax.model.anthropometry import SubjectBody, fit_body
from stance_jax.model.control import ClosedLoop

from .active import (
    ACTIVE_RATE_HZ,
    DELAY_RESTARTS,
    PASSIVE_STIFFNESS_PRIOR_MGH,
    STIMULUS_RATE_HZ,
    PassivePrior,
    feedback_model,
    passive_stiffness_prior,
)
from .core import fit
from .free import AbstractFree, ControlGain, FitError, NoiseCorner, Nuisance, Scale
from .groups import ParameterSpace
from .release import model_angle
from .result import FitResult, attach_comparison
from .solvers import FisherScoring
from .stochastic import StochasticObjective
from .traces import as_arrays
from .trajectory import TrajectoryObjective

OBJECTIVES = ("trajectory", "stochastic")
INITIAL = {
    "estimated": (Nuisance("alpha0"),),
    "first-sample": (),
    "free": (Nuisance("alpha0"), Nuisance("alpha_dot0")),
}
"""Release start conditions and the nuisances each one fits (unless ``free`` has them)."""
DEFAULT_FREE = (Scale("stiffness"), Scale("damping"))
"""The free quantities of a fit unless told: the scales of all stiffness and all damping."""


def _values(free) -> list[AbstractFree]:
    """``free`` without repeats, or :class:`FitError` for anything but free quantity values."""
    free = list(dict.fromkeys(free))
    wrong = [q for q in free if not isinstance(q, AbstractFree)]
    if wrong:
        raise FitError(
            f"{wrong[0]!r} is not a free quantity: expected values such as Scale('stiffness'), "
            "Parameter('k_b_CD'), ControlGain('delay'), NoiseCorner() or Nuisance('alpha0') "
            "from fit (names such as 'stiffness_scale' are the command line's, stance fit --free)"
        )
    return free


def _with(free, extra) -> list[AbstractFree]:
    """``free`` followed by those of ``extra`` whose names it lacks."""
    names = {q.name for q in free}
    return list(free) + [q for q in extra if q.name not in names]


def _is_control(q) -> bool:
    return isinstance(q, (ControlGain, NoiseCorner))


def _is_total_stiffness(q) -> bool:
    """``q`` is ``Scale("stiffness")`` of every tissue entry (any transform and prior)."""
    return isinstance(q, Scale) and q.field == "stiffness" and q.tissue is q.unit_row is None


def fit_trace(
    trace,
    free: Sequence[AbstractFree] = DEFAULT_FREE,
    objective: str = "trajectory",
    start: Mapping[str, float] | None = None,
    seed: int = 0,
    *,
    model=Auto(),
    method=None,
    restarts: int = 1,
    base: P.Params | None = None,
    body: SubjectBody | None = None,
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
    """Fit the free quantities ``free`` (values of :mod:`fit.free`, with their bounds and priors:
    ``Scale("stiffness").bounded(0.1, 10)``, ``Nuisance("measurement_noise").bounded(1e-6, 1e-3)``)
    to one trace (anything with ``time_s``, ``angle_rad`` and ``source``).

    ``objective="trajectory"`` (3a: release/perturbation responses; known input ``torque`` as a
    ``TabulatedTorque`` or ``(times, values)``; ``segments > 1`` for multiple shooting) or
    ``"stochastic"`` (3b: spontaneous sway; ``noise_torque`` and ``measurement_noise`` always free).
    A release starts at rest in tendon balance at ``alpha0``: ``initial="estimated"`` fits it,
    ``"first-sample"`` takes the first sample, ``"free"`` fits ``alpha0`` and ``alpha_dot0``.
    ``model`` is ``Auto()`` (quasi-static, checked against and if need be refitted with the full
    model), ``QuasiStaticModel()`` or ``FullModel()``; ``method`` a solver object (None: the
    objective's default).  ``start`` maps quantity names (those of the result) to start values;
    a value in ``free`` of a nuisance the fit adds (``alpha0``, ``noise_torque``, ...) replaces
    the default one, with its bounds and prior.  ``restarts`` runs also start from 30 % log-scale
    perturbations drawn with PRNG ``seed``, the best kept.  ``progress(label, iterations, value)``
    reports.

    Stochastic fits under neural feedback (:mod:`fit.stochastic`): ``controller`` is a
    ``DelayedPD`` (its fields are the start values, or the fixed values of control gains that
    are not free) or None; free control quantities (:class:`~fit.free.ControlGain`,
    :class:`~fit.free.NoiseCorner`) without a controller close the loop with ``DelayedPD`` at the
    default starts of :data:`fit.free.CONTROL`.  ``sample_rate`` (Hz) subsamples the trace for
    the likelihood (``"auto"``: :data:`STIMULUS_RATE_HZ` for a trace that carries a stimulus,
    :data:`ACTIVE_RATE_HZ` for other active fits, comparisons and recordings a reader low-passed
    (``metadata["lowpass_hz"]``), every sample for other passive ones;
    ``None``: every sample); ``compare=True`` also fits the passive
    model to the same samples and fills ``comparison``.  The torque noise is white unless
    ``NoiseCorner()`` is free or ``noise_corner_hz`` given (a fixed corner, Hz: low-pass noise).
    A free ``Scale("stiffness")`` of an active fit gets the prior
    :data:`PASSIVE_STIFFNESS_PRIOR_MGH` unless it carries one (``prior=Flat()``: none), and
    ``derived`` reports the passive, neural and total stiffness
    (:func:`fit.derived.stiffness_decomposition`).  A trace's ``stimulus`` (a
    :class:`~stance_jax.io.trace.StimulusRecord`) is the known input of the likelihood
    (:mod:`fit.perturbed`); a passive fit of such a trace uses the quasi-static plant.
    """
    if objective not in OBJECTIVES:
        raise FitError(f"objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if not isinstance(model, (AbstractAnkleModel, Auto)):
        raise FitError(
            f"model {model!r}; expected one of auto, full, quasistatic "
            "(Auto(), FullModel() or QuasiStaticModel() from stance_jax.model)"
        )
    base, described = fit_body(base, body, trace)
    P.validate(base, source="fit: base parameters")
    free = _values(free)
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
            bases=[(base, described)],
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
    free = _with(free, INITIAL[initial])
    options = dict(
        start=start,
        restarts=restarts,
        seed=seed,
        max_steps=50 if maxiter is None else maxiter,
        progress=progress,
    )
    space = ParameterSpace(free)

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
        result = fit(objective_of(model), space.groups, method, **options)
    else:
        result = _auto(objective_of, space, method, model, options)
    result.options["body"] = described
    return result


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
    free: Sequence[AbstractFree] = DEFAULT_FREE,
    objective: str = "stochastic",
    start: Mapping[str, float] | None = None,
    seed: int = 0,
    *,
    restarts: int = 1,
    base: P.Params | None = None,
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
    (:func:`stance_jax.processes.shared`; every process must pass the same traces).  ``base``
    None: each trace on its own body (:func:`fit_trace`)."""
    if not traces:
        raise FitError("fit_batch needs at least one trace")
    if base is not None:
        P.validate(base, source="fit: base parameters")
    free = _values(free)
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
    bases = [fit_body(base, None, x) for x in traces]
    for b, _ in bases:
        P.validate(b, source="fit: base parameters")
    options = dict(
        restarts=restarts,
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
            free,
            start,
            seed,
            bases=[bases[i] for i in share],
            pad_to=pad,
            **options,
        ),
        range(len(traces)),
        lambda: processes.digest(*(as_arrays(x)[1] for x in traces)),
    )


def _stimulus_kinds(traces) -> set[str]:
    """The stimulus kinds the traces carry; a batch mixes neither kinds nor traces with and
    without a stimulus (their objectives are stacked)."""
    kinds = {getattr(getattr(x, "stimulus", None), "kind", None) for x in traces}
    if len(kinds) > 1:
        raise FitError(
            f"a batch of traces with stimulus kinds {sorted(map(str, kinds))}: fit traces with "
            "one stimulus kind (or none) together"
        )
    return kinds - {None}


def _fit_stochastic(traces, free, start, seed, *, bases, pad_to, **options) -> list[FitResult]:
    """Stochastic fits of ``traces`` as one vmapped optimisation (:func:`fit_batch`), each on its
    own ``bases`` entry ``(params, body description)``; ``options`` are :func:`fit_batch`'s
    (``restarts``, ``maxiter``, ``method``, ``progress``, ``controller``, ``compare``,
    ``sample_rate``, ``noise_corner_hz``).  The default prior of an active fit's
    ``stiffness_scale`` is stated in each body's m g h (:class:`~fit.active.PassivePrior`); it
    starts at the first body's prior mean."""
    model, noise = feedback_model(free, options["controller"], options["noise_corner_hz"])
    active, compare = isinstance(model, ClosedLoop), options["compare"]
    if compare and not active:
        raise FitError(
            "compare=True compares a passive fit with an active one: give a controller or free "
            "control groups"
        )
    stiffness = [q for q in free if _is_total_stiffness(q)] if active else []
    given = {stiffness[0].name: passive_stiffness_prior(bases[0][0])[0]} if stiffness else {}
    active_free = [
        dataclasses.replace(q, prior=PassivePrior(*PASSIVE_STIFFNESS_PRIOR_MGH))
        if stiffness and q is stiffness[0] and q.prior is None
        else q
        for q in free
    ]
    stimuli = _stimulus_kinds(traces)
    if stimuli and isinstance(model, FullModel):
        model = QuasiStaticModel()  # the full model's modal truncation has no stimulus entry
    low_passed = all((getattr(x, "metadata", None) or {}).get("lowpass_hz") for x in traces)
    auto_rate = (
        STIMULUS_RATE_HZ if stimuli else ACTIVE_RATE_HZ if active or compare or low_passed else None
    )
    rate = auto_rate if options["sample_rate"] == "auto" else options["sample_rate"]
    objectives = [
        StochasticObjective.from_trace(x, model=model, noise=noise, sample_rate=rate, base=b)
        for x, (b, _) in zip(traces, bases)
    ]
    delay = [q for q in free if isinstance(q, ControlGain) and q.gain == "delay"] if active else []
    variants = [{delay[0].name: d} for d in DELAY_RESTARTS] if delay else []
    results = fit(  # the objective adds the noise nuisances free lacks
        objectives,
        active_free,
        options["method"],
        start=given | dict(start or {}),
        start_variants=variants,
        restarts=options["restarts"],
        seed=seed,
        max_steps=options["maxiter"],
        progress=options["progress"],
        pad_to=pad_to,
    )
    for result, (_, body) in zip(results, bases):
        result.options["body"] = body
    if compare:
        control = {q.name for q in free if _is_control(q)}
        passive = _fit_stochastic(
            traces,
            [q for q in free if not _is_control(q)],
            {k: v for k, v in (start or {}).items() if k not in control},
            seed,
            bases=bases,
            pad_to=pad_to,
            **options
            | dict(
                progress=None,
                controller=None,
                compare=False,
                sample_rate=rate,
                noise_corner_hz=None,
            ),
        )  # passive: white torque noise
        results = [attach_comparison(a, p) for a, p in zip(results, passive)]
    return results
