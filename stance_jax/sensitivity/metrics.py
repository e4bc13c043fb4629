"""The metrics of a sensitivity report, the experiments they simulate, and the families of metrics
that share their work (one derivative evaluation each, :mod:`.elasticity`).

The metrics (:data:`METRICS`):

* ``sway_frequency`` |lambda| (rad/s) and ``sway_damping_ratio`` -Re(lambda)/|lambda| of the
  sway eigenvalue of the linearisation (3.18) (:func:`stance_jax.analysis.linear.sway_mode`);
* ``static_stiffness``: torque per radian seen by a static torque about the left ankle;
* ``critical_stiffness_scale``: the stiffness scale below which the upright stance is unstable
  (:func:`stance_jax.analysis.linear.critical_stiffness_scale`, section 5.6);
* ``rms_sway_free``, ``peak_sway_free``: RMS and smooth peak of alpha - alpha_eq over a free
  release from the first sample of the reference trace (thesis initial condition);
* ``peak_torque_<unit>``: smooth peak of each unit's torque on the left shank in that release;
* ``fit_objective``: mean squared difference between the released angle and the reference
  trace -- the least-squares objective 3a of ``fit.trajectory`` (its profiled negative
  log-likelihood ``n/2 ln(SSR/n)`` has gradient ``n/2`` times these elasticities);
* ``rms_sway_perturbed``, ``peak_sway_perturbed``: RMS and smooth peak of alpha - alpha_eq
  from the equilibrium at rest under the chapter 7 perturbation torque.

Peaks use the smooth maximum ``(mean x^p)^(1/p)`` with even ``p`` (32 by default): it lies
below max|x| and tends to it as p grows, and unlike ``max`` it has a gradient that weighs every
large excursion (a hard max would move only with the one sample that attains it).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float

from ..analysis import linear
from ..model.equilibrium import equilibrium
from ..model.full import FullModel
from ..model.names import FRICTION_NAMES, PARAMETER_NAMES, UNITS, split_name
from ..model.params import Params, thesis_parameters
from ..model.perturbation import thesis_perturbation
from ..simulate import sample_times, simulate, solve
from ..solver import SolverSettings

PARAMETERS = tuple(
    name
    for name in PARAMETER_NAMES
    if split_name(name)[0] not in ("g", "foot_height", "rest_angle", *FRICTION_NAMES)
)
"""The 51 parameters of the report, spelled and ordered as in the parameter file: body mass, height
and inertia, the unit geometry ``d``, ``r``, ``alpha`` and every tissue mass, stiffness and
damping."""

SETTINGS = SolverSettings(
    dfx.Kvaerno5(root_finder=optx.Newton(rtol=1e-8, atol=1e-11)),
    rtol=1e-8,
    atol=1e-11,
    max_steps=20_000,
)
"""Solver settings of the release (reverse mode needs a finite ``max_steps``)."""
PERTURBED_SETTINGS = SolverSettings(
    dfx.Kvaerno5(root_finder=optx.Newton(rtol=1e-8, atol=1e-15)),
    rtol=1e-8,
    atol=1e-15,
    max_steps=20_000,
)
"""Solver settings of the perturbed run: its sway is ~5e-6 rad, so ``atol`` must be far below
it (at 1e-11 the elasticities moved by 4e-4 and disagreed with finite differences by 1e-3)."""
MODEL = FullModel()
"""The model the trajectory metrics simulate: the full 18-state model (3.15)."""
SMOOTH_MAX_POWER = 32
REFERENCE_SCALES = (0.9, 2.0)
"""Stiffness and damping scale of the default synthetic reference trace (thesis set)."""


@dataclasses.dataclass(frozen=True)
class Metric:
    name: str
    family: str
    unit: str
    description: str


def _metric(name, family, unit, description):
    return name, Metric(name, family, unit, description)


METRICS = dict(
    [
        _metric("sway_frequency", "linear", "rad/s", "natural frequency |lambda| of the sway mode"),
        _metric(
            "sway_damping_ratio",
            "linear",
            "1",
            "damping ratio -Re(lambda)/|lambda| of the sway mode",
        ),
        _metric(
            "static_stiffness",
            "linear",
            "N m/rad",
            "static ankle stiffness seen from the left-ankle torque",
        ),
        _metric(
            "critical_stiffness_scale",
            "stability",
            "1",
            "stiffness scale below which stance is unstable",
        ),
        _metric("rms_sway_free", "release", "rad", "RMS sway of the free release"),
        _metric("peak_sway_free", "release", "rad", "smooth peak sway of the free release"),
        *(
            _metric(
                f"peak_torque_{u}",
                "release",
                "N m",
                f"smooth peak torque of unit {u} (left shank), release",
            )
            for u in UNITS
        ),
        _metric(
            "fit_objective",
            "release",
            "rad^2",
            "mean squared residual of the release against the reference trace",
        ),
        _metric(
            "rms_sway_perturbed", "perturbed", "rad", "RMS sway under the chapter 7 perturbation"
        ),
        _metric(
            "peak_sway_perturbed",
            "perturbed",
            "rad",
            "smooth peak sway under the chapter 7 perturbation",
        ),
    ]
)
"""Every metric, by name, with the family that computes it."""


class SensitivityError(ValueError):
    """Bad input to a sensitivity computation (unknown metric or parameter, bad reference)."""


# ------------------------------------------------------------------------------ experiment


class Experiment(eqx.Module):
    """The simulated experiments behind the trajectory metrics.

    ``reference_t``/``reference_alpha``: the trace the free release starts from (its first
    sample, thesis initial condition) and is compared with (``fit_objective``);
    ``perturbation`` and ``perturbation_t``: torque and sample times of the perturbed run;
    ``settings`` and ``perturbed_settings``: the solver settings of each.
    """

    reference_t: Float[Array, " n"]
    reference_alpha: Float[Array, " n"]
    perturbation: eqx.Module
    perturbation_t: Float[Array, " m"]
    settings: SolverSettings = eqx.field(static=True, default=SETTINGS)
    perturbed_settings: SolverSettings = eqx.field(static=True, default=PERTURBED_SETTINGS)
    power: int = eqx.field(static=True, default=SMOOTH_MAX_POWER)


def reference_release(duration: float = 10.0, sample_rate: float = 100.0, alpha0: float = 0.01):
    """The default reference trace: a release of the thesis set at :data:`REFERENCE_SCALES`."""
    sol = simulate(
        thesis_parameters().scaled(*REFERENCE_SCALES),
        alpha0,
        duration,
        sample_rate=sample_rate,
        settings=SETTINGS,
    )
    return np.asarray(sol.t), np.asarray(sol.alpha)


def make_experiment(
    duration: float = 10.0,
    *,
    sample_rate: float = 100.0,
    seed: int = 0,
    reference=None,
    settings: SolverSettings = SETTINGS,
    perturbed_settings: SolverSettings = PERTURBED_SETTINGS,
) -> Experiment:
    """An :class:`Experiment`: release against ``reference`` (a ``Trace``, a ``(t, alpha)`` pair, or
    None for :func:`reference_release`) and ``duration`` s of the thesis perturbation (seed
    ``seed``)."""
    if not (math.isfinite(duration) and duration > 0):
        raise SensitivityError(f"duration = {duration!r} s; expected a positive finite number")
    if reference is None:
        t, alpha = reference_release(duration, sample_rate)
    elif hasattr(reference, "time_s"):
        t, alpha = np.asarray(reference.time_s, float), np.asarray(reference.angle_rad, float)
    else:
        t, alpha = _arrays(reference)
    if t.ndim != 1 or t.shape != alpha.shape or t.size < 3 or not np.all(np.diff(t) > 0):
        raise SensitivityError(
            "reference trace: need >= 3 samples of increasing time and one angle each"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(alpha))):
        raise SensitivityError("reference trace: time and angle must be finite")
    torque = thesis_perturbation(jax.random.key(seed), duration)
    return Experiment(
        jnp.asarray(t - t[0]),
        jnp.asarray(alpha),
        torque,
        sample_times(duration, sample_rate),
        settings,
        perturbed_settings,
    )


def _arrays(reference) -> tuple[np.ndarray, np.ndarray]:
    """A ``(t, alpha)`` pair as float arrays (SensitivityError if it is not two sequences of
    numbers)."""
    try:
        t, alpha = (np.asarray(x, float) for x in reference)
    except (TypeError, ValueError):
        raise SensitivityError(
            "reference trace: expected a (time, angle) pair of number sequences"
        ) from None
    return t, alpha


# ------------------------------------------------------------------------------ metrics


Values = tuple[Float[Array, " k"], Bool[Array, ""]]
"""What a family of metrics returns: its values and whether they are valid (solve succeeded,
finite)."""


def smooth_peak(x: Float[Array, " n"], power: int = SMOOTH_MAX_POWER) -> Float[Array, ""]:
    """Smooth maximum of |x|, the power mean ``(mean x^p)^(1/p)`` (even p; <= max|x|)."""
    top = jax.lax.stop_gradient(jnp.max(jnp.abs(x)))
    top = jnp.where(top > 0, top, 1.0)
    return top * jnp.mean((x / top) ** power) ** (1.0 / power)


def _rms(x: Float[Array, " n"]) -> Float[Array, ""]:
    return jnp.sqrt(jnp.mean(x**2))


def linear_metrics(params: Params, experiment: Experiment | None = None) -> Values:
    """(sway frequency, sway damping ratio, static stiffness), ok."""
    ss = linear.state_space(params)
    lam = linear.sway_mode(ss)
    values = jnp.stack([jnp.abs(lam), -lam.real / jnp.abs(lam), linear.static_stiffness(ss)])
    return values, jnp.all(jnp.isfinite(values))


def stability_metrics(params: Params, experiment: Experiment | None = None) -> Values:
    """(critical stiffness scale,), ok (NaN, not ok, where no boundary lies in (1e-3, 1))."""
    value = linear.critical_stiffness_scale(params, throw=False)
    return value[None], jnp.isfinite(value)


def release_metrics(params: Params, experiment: Experiment) -> Values:
    """RMS and smooth peak sway, smooth peak unit torques, fit objective of the free release."""
    alpha_eq = equilibrium(params)[0]
    t, y = experiment.reference_t, experiment.reference_alpha
    sol = solve(MODEL, params, MODEL.initial_state(y[0], params), t, settings=experiment.settings)
    sway = sol.alpha - alpha_eq
    torques = jax.vmap(lambda x: smooth_peak(x, experiment.power), in_axes=1)(
        sol.unit_torque[:, 0, :]
    )
    values = jnp.concatenate(
        [
            jnp.stack([_rms(sway), smooth_peak(sway, experiment.power)]),
            torques,
            jnp.mean((sol.alpha - y) ** 2)[None],
        ]
    )
    return values, sol.ok


def perturbed_metrics(params: Params, experiment: Experiment) -> Values:
    """RMS and smooth peak sway from the equilibrium at rest under the perturbation torque."""
    z_eq = equilibrium(params)
    sol = solve(
        MODEL,
        params,
        z_eq,
        experiment.perturbation_t,
        experiment.perturbation,
        settings=experiment.perturbed_settings,
    )
    sway = sol.alpha - z_eq[0]
    return jnp.stack([_rms(sway), smooth_peak(sway, experiment.power)]), sol.ok


FAMILIES = {
    "linear": (linear_metrics, "fwd"),
    "stability": (stability_metrics, "fwd"),
    "release": (release_metrics, "rev"),
    "perturbed": (perturbed_metrics, "rev"),
}
"""Family name -> (function(params, experiment) -> (values, ok), AD mode)."""


def family_metrics(family: str) -> tuple[str, ...]:
    """The metrics a family computes, in the order of its values."""
    return tuple(name for name, m in METRICS.items() if m.family == family)


def metric_names(names: Sequence[str] | None = None) -> tuple[str, ...]:
    """``names`` (default every metric) checked and without repeats."""
    if names is None:
        return tuple(METRICS)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise SensitivityError(
            f"unknown metric(s) {unknown}; expected some of: {', '.join(METRICS)}"
        )
    return tuple(dict.fromkeys(names))
