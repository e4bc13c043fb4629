"""Gradient sensitivities: elasticities d ln(metric) / d ln(parameter) of sway and stability.

Every metric is a function of the parameter pytree.  Its elasticities with respect to the
parameters ``p_j`` of :data:`PARAMETERS` are the derivatives at ``s = 0`` of
``ln metric(p(s))`` with ``p_j(s) = p_j exp(s_j)``: one ``jax.jacfwd`` (through the
linearisation) or ``jax.jacrev`` (through the diffrax solve) per *family* of metrics that share
their work, so each metric costs one vectorised evaluation, never a loop over parameters.
A parameter whose value is zero (the CD ligament, ``m_c_CD = k_c_CD = c_c_CD = 0`` in the
thesis) has elasticity 0 by definition: ``0 * exp(s)`` does not move.

The metrics (:data:`METRICS`):

* ``sway_frequency`` |lambda| (rad/s) and ``sway_damping_ratio`` -Re(lambda)/|lambda| of the
  sway eigenvalue of the linearisation (3.18) (:func:`stance_jax.linear.sway_mode`);
* ``static_stiffness``: torque per radian seen by a static torque about the left ankle;
* ``critical_stiffness_scale``: the stiffness scale below which the upright stance is unstable
  (:func:`stance_jax.linear.critical_stiffness_scale`, section 5.6);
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

import csv
import dataclasses
import io
import json
import math
import pathlib
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, Int

from .model import full as dyn
from . import linear
from .model.equilibrium import equilibrium
from .model.params import PARAMETER_NAMES, TISSUE_NAMES, UNITS, Params, get, thesis_parameters
from .model.perturbation import thesis_perturbation
from .simulate import SolverSettings, sample_times, simulate, solve

PARAMETERS = (
    ("m", "h", "I_zz")
    + tuple(f"{stem}_{u}" for stem in ("d", "r", "alpha") for u in UNITS)
    + tuple(f"{q}_{s}_{u}" for q in ("m", "k", "c") for s in ("a", "b", "c") for u in UNITS)
)
"""The 51 parameters of the report, spelled and ordered as in the parameter file."""

SETTINGS = SolverSettings(method="kvaerno5", rtol=1e-8, atol=1e-11, max_steps=20_000)
"""Solver settings of the release (reverse mode needs a finite ``max_steps``)."""
PERTURBED_SETTINGS = SolverSettings(method="kvaerno5", rtol=1e-8, atol=1e-15, max_steps=20_000)
"""Solver settings of the perturbed run: its sway is ~5e-6 rad, so ``atol`` must be far below
it (at 1e-11 the elasticities moved by 4e-4 and disagreed with finite differences by 1e-3)."""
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


METRICS = dict([
    _metric("sway_frequency", "linear", "rad/s", "natural frequency |lambda| of the sway mode"),
    _metric("sway_damping_ratio", "linear", "1", "damping ratio -Re(lambda)/|lambda| of the sway mode"),
    _metric("static_stiffness", "linear", "N m/rad", "static ankle stiffness seen from the left-ankle torque"),
    _metric("critical_stiffness_scale", "stability", "1", "stiffness scale below which stance is unstable"),
    _metric("rms_sway_free", "release", "rad", "RMS sway of the free release"),
    _metric("peak_sway_free", "release", "rad", "smooth peak sway of the free release"),
    *(_metric(f"peak_torque_{u}", "release", "N m", f"smooth peak torque of unit {u} (left shank), release")
      for u in UNITS),
    _metric("fit_objective", "release", "rad^2",
            "mean squared residual of the release against the reference trace"),
    _metric("rms_sway_perturbed", "perturbed", "rad", "RMS sway under the chapter 7 perturbation"),
    _metric("peak_sway_perturbed", "perturbed", "rad", "smooth peak sway under the chapter 7 perturbation"),
])
"""Every metric, by name, with the family that computes it."""


class SensitivityError(ValueError):
    """Bad input to a sensitivity computation (unknown metric or parameter, bad reference)."""


def describe_parameter(name: str) -> tuple[str, str]:
    """``(group, kind)``: group ``body`` or a unit; kind ``m``/``h``/``I_zz``, ``d``/``r``/``alpha``,
    or ``<tendon|muscle|ligament> <mass|stiffness|damping>``."""
    if name in ("m", "h", "I_zz", "g", "foot_height"):
        return "body", name
    stem, _, unit = name.rpartition("_")
    if stem in ("d", "r", "alpha", "rest_angle"):
        return unit, stem
    quantity, sub = stem.split("_")
    return unit, f"{TISSUE_NAMES[sub]} {dict(m='mass', k='stiffness', c='damping')[quantity]}"


# ------------------------------------------------------------------------------ experiment


class Experiment(eqx.Module):
    """The simulated experiments behind the trajectory metrics.

    ``reference_t``/``reference_alpha``: the trace the free release starts from (its first
    sample, thesis initial condition) and is compared with (``fit_objective``);
    ``perturbation`` and ``perturbation_t``: torque and sample times of the perturbed run;
    ``settings`` and ``perturbed_settings``: the solver settings of each.
    """

    reference_t: Float[Array, "n"]
    reference_alpha: Float[Array, "n"]
    perturbation: eqx.Module
    perturbation_t: Float[Array, "m"]
    settings: SolverSettings = eqx.field(static=True, default=SETTINGS)
    perturbed_settings: SolverSettings = eqx.field(static=True, default=PERTURBED_SETTINGS)
    power: int = eqx.field(static=True, default=SMOOTH_MAX_POWER)


def reference_release(duration: float = 10.0, sample_rate: float = 100.0, alpha0: float = 0.01):
    """The default reference trace: a release of the thesis set at :data:`REFERENCE_SCALES`."""
    sol = simulate(thesis_parameters().scaled(*REFERENCE_SCALES), alpha0, duration,
                   sample_rate=sample_rate, settings=SETTINGS)
    return np.asarray(sol.t), np.asarray(sol.alpha)


def make_experiment(duration: float = 10.0, *, sample_rate: float = 100.0, seed: int = 0,
                    reference=None, settings: SolverSettings = SETTINGS,
                    perturbed_settings: SolverSettings = PERTURBED_SETTINGS) -> Experiment:
    """An :class:`Experiment`: release against ``reference`` (a ``Trace``, a ``(t, alpha)`` pair, or
    None for :func:`reference_release`) and ``duration`` s of the thesis perturbation (seed ``seed``)."""
    if not (math.isfinite(duration) and duration > 0):
        raise SensitivityError(f"duration = {duration!r} s; expected a positive finite number")
    if reference is None:
        t, alpha = reference_release(duration, sample_rate)
    elif hasattr(reference, "time_s"):
        t, alpha = np.asarray(reference.time_s, float), np.asarray(reference.angle_rad, float)
    else:
        t, alpha = (np.asarray(x, float) for x in reference)
    if t.ndim != 1 or t.shape != alpha.shape or t.size < 3 or not np.all(np.diff(t) > 0):
        raise SensitivityError("reference trace: need >= 3 samples of increasing time and one angle each")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(alpha))):
        raise SensitivityError("reference trace: time and angle must be finite")
    torque = thesis_perturbation(jax.random.key(seed), duration)
    return Experiment(jnp.asarray(t - t[0]), jnp.asarray(alpha), torque,
                      sample_times(duration, sample_rate), settings, perturbed_settings)


# ------------------------------------------------------------------------------ metrics


def smooth_peak(x: Float[Array, "n"], power: int = SMOOTH_MAX_POWER) -> Float[Array, ""]:
    """Smooth maximum of |x|, the power mean ``(mean x^p)^(1/p)`` (even p; <= max|x|)."""
    top = jax.lax.stop_gradient(jnp.max(jnp.abs(x)))
    top = jnp.where(top > 0, top, 1.0)
    return top * jnp.mean((x / top) ** power) ** (1.0 / power)


def _rms(x):
    return jnp.sqrt(jnp.mean(x**2))


def linear_metrics(params: Params, experiment: Experiment | None = None):
    """(sway frequency, sway damping ratio, static stiffness), ok."""
    ss = linear.state_space(params)
    lam = linear.sway_mode(ss)
    values = jnp.stack([jnp.abs(lam), -lam.real / jnp.abs(lam), linear.static_stiffness(ss)])
    return values, jnp.all(jnp.isfinite(values))


def stability_metrics(params: Params, experiment: Experiment | None = None):
    """(critical stiffness scale,), ok (NaN, not ok, where no boundary lies in (1e-3, 1))."""
    value = linear.critical_stiffness_scale(params, throw=False)
    return value[None], jnp.isfinite(value)


def release_metrics(params: Params, experiment: Experiment):
    """RMS and smooth peak sway, smooth peak unit torques, fit objective of the free release."""
    alpha_eq = equilibrium(params)[0]
    t, y = experiment.reference_t, experiment.reference_alpha
    sol = solve(params, dyn.initial_state(y[0], params), t, settings=experiment.settings)
    sway = sol.alpha - alpha_eq
    torques = jax.vmap(lambda x: smooth_peak(x, experiment.power), in_axes=1)(sol.unit_torque[:, 0, :])
    values = jnp.concatenate([jnp.stack([_rms(sway), smooth_peak(sway, experiment.power)]), torques,
                              jnp.mean((sol.alpha - y) ** 2)[None]])
    return values, sol.ok


def perturbed_metrics(params: Params, experiment: Experiment):
    """RMS and smooth peak sway from the equilibrium at rest under the perturbation torque."""
    z_eq = equilibrium(params)
    sol = solve(params, z_eq, experiment.perturbation_t, experiment.perturbation,
                settings=experiment.perturbed_settings)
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
    return tuple(name for name, m in METRICS.items() if m.family == family)


def _where(params: Params, names: Sequence[str]) -> Int[Array, "k"]:
    """Positions of the named parameters in ``ravel_pytree(params)``."""
    flat, unravel = ravel_pytree(params)
    ids = unravel(jnp.arange(flat.size, dtype=flat.dtype))
    return jnp.asarray([int(get(ids, n)) for n in names])


def log_scaled(params: Params, where: Int[Array, "k"], s: Float[Array, "k"]) -> Params:
    """``params`` with the parameters at ``where`` multiplied by ``exp(s)`` (traceable)."""
    flat, unravel = ravel_pytree(params)
    return unravel(flat * jnp.exp(jnp.zeros_like(flat).at[where].set(s)))


@eqx.filter_jit
def _family_jacobian(family: str, params: Params, experiment: Experiment, where):
    fn, mode = FAMILIES[family]

    def f(s):
        values, ok = fn(log_scaled(params, where, s), experiment)
        return values, (values, ok)

    jac = jax.jacfwd if mode == "fwd" else jax.jacrev
    derivative, (values, ok) = jac(f, has_aux=True)(jnp.zeros(where.shape))
    return values, derivative, ok


@eqx.filter_jit
def _family_values(family: str, params: Params, experiment: Experiment, where, s):
    return jax.vmap(lambda si: FAMILIES[family][0](log_scaled(params, where, si), experiment))(s)


# ------------------------------------------------------------------------------ results


@dataclasses.dataclass(frozen=True)
class Sensitivities:
    """Metric values and their elasticities ``elasticity[i, j] = d ln metric_i / d ln p_j``.

    ``undefined`` maps a metric whose elasticities do not exist to the reason (its row is NaN).
    """

    metrics: tuple[str, ...]
    parameters: tuple[str, ...]
    values: np.ndarray
    elasticity: np.ndarray
    undefined: dict[str, str]

    def value(self, metric: str) -> float:
        return float(self.values[self.metrics.index(metric)])

    def of(self, metric: str) -> dict[str, float]:
        """``{parameter: elasticity}`` of one metric."""
        row = self.elasticity[self.metrics.index(metric)]
        return {p: float(e) for p, e in zip(self.parameters, row)}

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{metric: {parameter: elasticity}}`` of the defined metrics."""
        return {m: self.of(m) for m in self.metrics if m not in self.undefined}

    def group_sum(self, metric: str, *, unit: str | None = None, kind: str | None = None) -> float:
        """Sum of the elasticities of ``metric`` over the parameters of a unit and/or kind
        (kind matched as a substring of :func:`describe_parameter`'s kind, e.g. ``stiffness``)."""
        total = 0.0
        for name, e in self.of(metric).items():
            group, k = describe_parameter(name)
            if (unit is None or group == unit) and (kind is None or kind in k):
                total += e
        return total

    def ranked(self, metric: str) -> list[tuple[str, float]]:
        """``(parameter, elasticity)`` by decreasing magnitude."""
        return sorted(self.of(metric).items(), key=lambda item: -abs(item[1]))

    def rows(self) -> list[dict]:
        """The ranked table: one row per defined metric and parameter."""
        out = []
        for m in self.metrics:
            if m in self.undefined:
                continue
            for rank, (p, e) in enumerate(self.ranked(m), start=1):
                group, kind = describe_parameter(p)
                out.append({"metric": m, "rank": rank, "parameter": p, "group": group, "kind": kind,
                            "elasticity": e})
        return out

    def to_csv(self) -> str:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, ["metric", "rank", "parameter", "group", "kind", "elasticity"],
                                lineterminator="\n")
        writer.writeheader()
        for row in self.rows():
            writer.writerow({**row, "elasticity": f"{row['elasticity']:.10g}"})
        return buffer.getvalue()

    def to_json_dict(self) -> dict:
        return {
            "sensitivities": self.as_dict(),
            "metrics": {m: {"value": float(v), "unit": METRICS[m].unit, "description": METRICS[m].description}
                        for m, v in zip(self.metrics, self.values)},
            "undefined": dict(self.undefined),
            "parameters": list(self.parameters),
            "ranked": self.rows(),
            "reading": self.reading(),
        }

    def to_markdown(self, top: int = 10) -> str:
        lines = ["# Sensitivities (elasticities d ln metric / d ln parameter)", ""]
        lines += ["| metric | value | unit |", "|---|---|---|"]
        lines += [f"| {m} | {v:.6g} | {METRICS[m].unit} |" for m, v in zip(self.metrics, self.values)]
        lines.append("")
        for m in self.metrics:
            lines.append(f"## {m}")
            lines.append("")
            if m in self.undefined:
                lines += [f"Undefined: {self.undefined[m]}", ""]
                continue
            lines += ["| rank | parameter | group | kind | elasticity |", "|---|---|---|---|---|"]
            for rank, (p, e) in enumerate(self.ranked(m)[:top], start=1):
                group, kind = describe_parameter(p)
                lines.append(f"| {rank} | {p} | {group} | {kind} | {e:+.4f} |")
            lines.append("")
        lines += ["## Reading", "", self.reading(), ""]
        return "\n".join(lines)

    def reading(self) -> str:
        """One paragraph on the largest entries (generated from the numbers)."""
        parts = []
        for m in self.metrics:
            if m in self.undefined:
                parts.append(f"{m} has no elasticities ({self.undefined[m]}).")
                continue
            top = ", ".join(f"{p} {e:+.2f}" for p, e in self.ranked(m)[:3])
            parts.append(f"{m} ({self.value(m):.4g} {METRICS[m].unit}) moves most with {top}.")
        if "sway_frequency" in self.metrics and "sway_frequency" not in self.undefined:
            total = self.group_sum("sway_frequency", kind="stiffness")
            by_unit = {u: self.group_sum("sway_frequency", unit=u, kind="stiffness") for u in UNITS}
            lead = max(by_unit, key=lambda u: abs(by_unit[u]))
            if total != 0:
                parts.append(
                    f"Of the summed stiffness elasticity of the sway frequency ({total:+.3f}), unit {lead} "
                    f"carries {by_unit[lead] / total:.0%} ("
                    + ", ".join(f"{u} {by_unit[u]:+.3f}" for u in UNITS) + ").")
        parts.append("An elasticity of +1 means a 1 % rise of the parameter raises the metric by 1 %; "
                     "zero-valued parameters (the CD ligament of the thesis set) have elasticity 0 by definition.")
        return " ".join(parts)


def metric_names(names: Sequence[str] | None = None) -> tuple[str, ...]:
    if names is None:
        return tuple(METRICS)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise SensitivityError(f"unknown metric(s) {unknown}; expected some of: {', '.join(METRICS)}")
    return tuple(dict.fromkeys(names))


def _check_parameters(params: Params, parameters: Sequence[str]) -> tuple[str, ...]:
    parameters = tuple(parameters)
    if len(set(parameters)) != len(parameters):
        raise SensitivityError(f"parameters repeat a name: {parameters}")
    unknown = [p for p in parameters if p not in PARAMETER_NAMES]
    if unknown:
        raise SensitivityError(f"unknown parameter(s) {unknown}; expected names such as k_b_CD")
    return parameters


def _experiment_of(family: str, experiment):
    """The experiment a family simulates, None for those that do not (one compilation each)."""
    return experiment if FAMILIES[family][1] == "rev" else None


def _needs_experiment(metrics) -> bool:
    return any(FAMILIES[METRICS[m].family][1] == "rev" for m in metrics)


def sensitivities(params: Params, metrics: Sequence[str] | None = None, *,
                  parameters: Sequence[str] = PARAMETERS, experiment: Experiment | None = None,
                  progress=None) -> Sensitivities:
    """Elasticities of ``metrics`` (default all of :data:`METRICS`) w.r.t. ``parameters``.

    One Jacobian evaluation per family of metrics.  A metric whose solve failed, whose value is
    not finite or is zero, or whose derivative is not finite is listed in ``undefined`` with
    the reason, and its row is NaN.  ``progress(message)`` is called before each family.
    """
    metrics = metric_names(metrics)
    parameters = _check_parameters(params, parameters)
    if experiment is None and _needs_experiment(metrics):
        experiment = make_experiment()
    where = _where(params, parameters)
    values = np.full(len(metrics), np.nan)
    elasticity = np.full((len(metrics), len(parameters)), np.nan)
    undefined = {}
    for family in dict.fromkeys(METRICS[m].family for m in metrics):
        if progress is not None:
            progress(f"differentiating the {family} metrics ({FAMILIES[family][1]}-mode) ...")
        v, d, ok = _family_jacobian(family, params, _experiment_of(family, experiment), where)
        v, d, ok = np.asarray(v), np.asarray(d), bool(ok)
        for k, name in enumerate(family_metrics(family)):
            if name not in metrics:
                continue
            i = metrics.index(name)
            values[i] = v[k]
            reason = _undefined_reason(family, ok, v[k], d[k])
            if reason:
                undefined[name] = reason
            else:
                elasticity[i] = d[k] / v[k]
    return Sensitivities(metrics, parameters, values, elasticity, undefined)


def _undefined_reason(family, ok, value, derivative) -> str | None:
    if not ok:
        return ("no stability boundary for stiffness scales in (0.001, 1): the set must be asymptotically "
                "stable at scale 1 and unstable at 0.001 (an undamped set is only marginally stable)"
                if family == "stability"
                else "the solve failed or gave non-finite values")
    if not math.isfinite(value):
        return f"the metric is not finite ({value!r})"
    if abs(value) < 1e-12:
        return f"the metric is zero ({value:.3g}), so its logarithm is undefined"
    if not np.all(np.isfinite(derivative)):
        return "the derivative is not finite"
    return None


def finite_differences(params: Params, family: str, parameters: Sequence[str] = PARAMETERS, *,
                       experiment: Experiment | None = None, step: float = 1e-3) -> np.ndarray:
    """Central-difference elasticities of a family's metrics (rows as :func:`family_metrics`).

    The fourth-order stencil ``(8 [L(h) - L(-h)] - [L(2h) - L(-2h)]) / 12h`` of
    ``L(s) = ln|M(p e^s)|``, all perturbed sets in one vmapped evaluation (a check, not the
    method: it costs four evaluations per parameter).
    """
    parameters = _check_parameters(params, parameters)
    where = _where(params, parameters)
    eye = step * jnp.eye(len(parameters))
    steps = jnp.concatenate([eye, -eye, 2 * eye, -2 * eye])
    values, ok = _family_values(family, params, _experiment_of(family, experiment), where, steps)
    if not bool(jnp.all(ok)):
        raise SensitivityError(f"finite differences of {family}: a perturbed evaluation failed")
    plus, minus, plus2, minus2 = np.split(np.log(np.abs(np.asarray(values))), 4)
    return ((8 * (plus - minus) - (plus2 - minus2)) / (12 * step)).T


def save_report(result: Sensitivities, folder, extra: dict | None = None) -> list[str]:
    """Write ``sensitivities.{md,csv,json}`` and the two figures into ``folder``; return the names."""
    from .plots_sensitivity import bar_chart, heat_map

    folder = pathlib.Path(folder)
    (folder / "sensitivities.md").write_text(result.to_markdown())
    (folder / "sensitivities.csv").write_text(result.to_csv())
    (folder / "sensitivities.json").write_text(json.dumps({**result.to_json_dict(), **(extra or {})}, indent=1))
    bar_chart(result, folder / "sensitivity_bars.png")
    heat_map(result, folder / "sensitivity_heatmap.png")
    return list(REPORT_FILES)


REPORT_FILES = ("sensitivities.md", "sensitivities.csv", "sensitivities.json", "sensitivity_bars.png",
                "sensitivity_heatmap.png")
