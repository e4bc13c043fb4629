"""What a fit returns: estimates, uncertainty, goodness of fit, history; JSON save and reload."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import NamedTuple

import numpy as np

from stance_jax.io.files import json_ready, read_json, restore_nonfinite, write_text_atomic

from .solvers import DECREMENT_TOL, RESULTS

FORMAT = "stance_jax.fit/1"


class NotConvergedError(RuntimeError):
    """Raised by :meth:`FitResult.check` for a fit that did not converge."""


@dataclasses.dataclass
class FitResult:
    """The result of one fit (scikit-learn style: the estimates travel with their uncertainty).

    ``estimates`` and ``std_errors`` are ``{group: value}`` (scales dimensionless, parameters
    and nuisances in SI); ``correlation`` is ordered as ``free``; ``identifiability`` lists the
    eigen-directions of the Fisher information (log units), least determined first;
    ``goodness`` holds RMSE and R^2 (trajectory) or the spectrum misfit (stochastic) and
    ``curves`` the measured and model trace or spectrum; ``options["model"]`` says which model
    produced the estimates and why (``docs/fitting.md``), ``options["body"]`` on which body
    (:func:`stance_jax.model.anthropometry.describe`, ``docs/subjects.md``).  ``converged`` is
    False, and ``message`` says why, whenever the optimiser did not reach a stationary point.
    Stochastic fits carry ``log_likelihood`` (at the estimate, without priors),
    ``aic = 2 k - 2 log L`` and ``bic = k log n - 2 log L`` (k free groups, nuisances included; n
    samples in the likelihood); ``comparison`` holds a passive-vs-active comparison
    (:func:`compare`) where one was made, ``derived`` the passive, neural and total stiffness of an
    active fit (:func:`fit.derived.stiffness_decomposition`), ``frf`` the measured and model
    frequency response of a fit with a known periodic stimulus (:mod:`fit.frf_report`; None, and
    ``options["stimulus"]["frf_reason"]`` says why, where the stimulus does not repeat).
    """

    objective: str
    source: str
    free: list
    estimates: dict
    std_errors: dict
    correlation: list
    covariance_log: list
    identifiability: list
    converged: bool
    message: str
    iterations: int
    objective_value: float
    restart_values: list
    best_restart: int
    history: list
    goodness: dict
    curves: dict
    seed: int
    restarts: int
    start: dict
    options: dict
    groups: list
    newton_decrement: float
    log_likelihood: float | None = None
    aic: float | None = None
    bic: float | None = None
    comparison: dict | None = None
    derived: dict | None = None
    frf: dict | None = None

    def check(self) -> FitResult:
        """Return ``self`` if converged, else raise :class:`NotConvergedError` with the reason."""
        if not self.converged:
            raise NotConvergedError(f"fit of {self.source} did not converge: {self.message}")
        return self

    def interval(self, name: str, z: float = 2.0) -> tuple[float, float]:
        """``estimate -/+ z`` standard errors, computed in the fitted (log) scale for positive
        groups."""
        value, se = self.estimates[name], self.std_errors[name]
        group = next((g for g in self.groups if g["name"] == name), None)
        if group is not None and group["transform"] == "log" and value > 0:
            s = se / value
            return value * math.exp(-z * s), value * math.exp(z * s)
        return value - z * se, value + z * se

    def to_dict(self) -> dict:
        out = {"format": FORMAT, **dataclasses.asdict(self)}
        if "stimulus" not in self.options:
            del out["frf"]  # only a fit with a known stimulus has a frequency response
        if self.objective == "trajectory":
            out["rmse_rad"] = self.goodness["rmse_rad"]
        return out

    def to_json(self) -> str:
        return json.dumps(json_ready(self.to_dict(), nonfinite="string"))

    def save(self, path, *, overwrite: bool = False) -> None:
        """Write the JSON report (atomically; refuses to replace a file unless ``overwrite``)."""
        text = json.dumps(json_ready(self.to_dict(), nonfinite="string"), indent=1) + "\n"
        write_text_atomic(path, text, overwrite=overwrite)

    @classmethod
    def load(cls, path) -> FitResult:
        """Read a report written by :meth:`save`."""
        document = read_json(path, "fit report")
        if not isinstance(document, dict) or document.get("format") != FORMAT:
            raise ValueError(f"{path}: not a fit report (expected format {FORMAT!r})")
        fields = {f.name for f in dataclasses.fields(cls)}
        optional = {f.name for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
        missing = sorted(fields - optional - set(document))
        if missing:
            raise ValueError(f"{path}: fit report lacks {missing}")
        return cls(**{k: restore_nonfinite(document[k]) for k in fields if k in document})

    def summary(self) -> str:
        """A short human summary: one line per group, then the goodness of fit."""
        lines = [
            f"{self.objective} fit of {self.source}: "
            + (
                ("converged" if self.message == "converged" else self.message)
                if self.converged
                else f"NOT CONVERGED ({self.message})"
            )
            + f" after {self.iterations} iterations"
        ]
        for name in self.free:
            lo, hi = self.interval(name)
            lines.append(
                f"  {name:>22s} = {self.estimates[name]:.6g} +/- {self.std_errors[name]:.2g}"
                f"  (2-sigma {lo:.4g} .. {hi:.4g})"
            )
        if self.objective == "trajectory":
            lines.append(
                f"  RMSE {self.goodness['rmse_rad']:.3g} rad, R^2 {self.goodness['r2']:.6f}"
            )
        else:
            lines.append(
                "  spectrum misfit (rms log10 ratio) "
                f"{self.goodness['spectrum_log10_rms_ratio']:.2f}; upright "
                f"{'stable' if self.goodness['upright_stable'] else 'UNSTABLE'}"
            )
            floor = self.goodness.get("spectrum_log10_rms_floor_below_1Hz")
            if floor is not None:
                lines.append(
                    "  spectrum misfit below 1 Hz "
                    f"{self.goodness['spectrum_log10_rms_ratio_below_1Hz']:.2f} "
                    f"(Welch scatter floor {floor:.2f})"
                )
            lines += _sway_lines(self.goodness.get("sway_metrics"))
            if self.log_likelihood is not None:
                lines.append(
                    f"  log-likelihood {self.log_likelihood:.6g}, AIC {self.aic:.6g}, BIC "
                    f"{self.bic:.6g}"
                )
            if self.derived:
                d = self.derived
                lines.append(
                    "  stiffness / m g h: total {:.3g} +/- {:.2g} = passive {:.3g} +/- {:.2g} + "
                    "neural {:.3g} +/- {:.2g} (m g h = {:.4g} N m/rad)".format(
                        *(
                            d[k][f]
                            for k in ("total", "passive_elastic", "control")
                            for f in ("per_mgh", "std_error_per_mgh")
                        ),
                        d["mgh_Nm_per_rad"],
                    )
                )
                if d.get("split"):
                    lines.append(f"  {d['split']}")
            if self.comparison:
                p, a = self.comparison["passive"], self.comparison["active"]
                lines.append(
                    f"  active - passive: dAIC {a['aic'] - p['aic']:.4g}, dBIC "
                    f"{a['bic'] - p['bic']:.4g}"
                )
        body = self.options.get("body")
        if body:
            lines.append(
                "  body: {mass_kg:.4g} kg, {height_m:.3g} m, CoM {com_height_m:.3g} m above the "
                "ankles, m g h {mgh_Nm_per_rad:.4g} N m/rad ({source})".format(**body)
            )
        if "warning" in self.options:
            lines.append(f"  WARNING: {self.options['warning']}")
        model = self.options.get("model")
        if isinstance(model, dict):
            lines.append(f"  model: {model['used']} ({model['reason']})")
        weak = [
            d for d in self.identifiability if not d["determined"] or (d["sd_log_units"] or 0) > 1
        ]
        if weak:
            top = max(weak[0]["direction"].items(), key=lambda kv: abs(kv[1]))[0]
            lines.append(
                f"  poorly determined direction (mostly {top}): "
                f"sd {weak[0]['sd_log_units'] or float('inf'):.3g} in log units"
            )
        return "\n".join(lines)


def _sway_lines(sway: dict | None) -> list[str]:
    """The summary's sway-metric lines: recording | model mean +/- SD | model without measurement
    noise."""
    if not sway:
        return []
    if sway["model_mean"] is None:
        return [f"  sway metrics of the model: {sway['reason']}"]
    rec, mean, sd, lat = (
        sway["recording"],
        sway["model_mean"],
        sway["model_sd"],
        sway["latent_mean"],
    )
    lines = [
        f"  sway metrics: recording | model, mean +/- SD of {sway['replicates']} | without "
        "measurement noise"
    ]
    for k in (
        "rms",
        "range",
        "mean_velocity",
        "mean_frequency",
        "median_frequency",
        "frequency_95",
    ):
        latent = f"{lat[k]:.4g}" if lat is not None else "-"
        lines.append(f"    {k:>16s} {rec[k]:10.4g} | {mean[k]:10.4g} +/- {sd[k]:<8.2g} | {latent}")
    if lat is None:
        lines.append(f"    (without measurement noise: {sway['reason']})")
    return lines


class Outcome(NamedTuple):
    """How the optimisation of one trace ended: objective of every restart, the best one, its
    accepted steps, :class:`~fit.solvers.RESULTS` code and objective history."""

    values: list
    best: int
    iterations: int
    status: int
    history: list


def fit_result(
    objective: str,
    source: str,
    space,
    stats: dict,
    outcome: Outcome,
    goodness: dict,
    curves: dict,
    *,
    seed: int,
    restarts: int,
    start: dict,
    options: dict,
) -> FitResult:
    """The :class:`FitResult` of a finished fit: converged only at a finite stationary point whose
    Newton decrement is below 0.05 standard errors, with no group run off by more than 1e5."""
    values, status = outcome.values, outcome.status
    estimates, decrement = stats["estimates"], stats["newton_decrement"]
    finite = bool(np.all(np.isfinite(list(estimates.values())))) and np.isfinite(
        values[outcome.best]
    )
    decrement_ok = decrement < DECREMENT_TOL
    runaway = [
        g.name
        for g in space.groups
        if g.positive
        and g.bounds is None
        and start.get(g.name)
        and not 1e-5 < estimates[g.name] / start[g.name] < 1e5
    ]
    converged = bool(
        finite
        and status in (RESULTS.successful, RESULTS.stationary)
        and decrement_ok
        and not runaway
    )
    message = RESULTS(status).message
    if status in (RESULTS.successful, RESULTS.stationary) and not decrement_ok:
        message = (
            f"optimiser stopped ({RESULTS(status).message}) but the optimum is still "
            f"{decrement:.3g} standard errors away (Newton decrement > {DECREMENT_TOL})"
        )
    at_bound = [
        g.name
        for i, g in enumerate(space.groups)
        if g.bounds is not None and abs(stats["internal"][i]) > 9
    ]
    if at_bound and converged:
        message = (
            f"converged, with {', '.join(at_bound)} at a bound (within 0.02 % of the bound's "
            "log-range): the data push it outside; its standard error is not meaningful"
        )
    if runaway:
        message = (
            f"{', '.join(runaway)} ran off by more than 1e5 from the start (the likelihood keeps "
            "improving towards 0 or infinity): the data do not bound it; fix it, or give it "
            "bounds or a prior"
        )
    return FitResult(
        objective=objective,
        source=source,
        free=list(space.names),
        estimates=estimates,
        std_errors=stats["std_errors"],
        correlation=stats["correlation"],
        covariance_log=stats["covariance_internal"],
        identifiability=stats["identifiability"],
        converged=converged,
        message=message,
        iterations=int(outcome.iterations),
        objective_value=float(values[outcome.best]),
        restart_values=[float(v) for v in values],
        best_restart=int(outcome.best),
        history=[float(h) for h in outcome.history],
        goodness=goodness,
        curves=curves,
        seed=int(seed),
        restarts=int(restarts),
        start={k: float(v) for k, v in start.items()},
        options=options,
        groups=space.describe(),
        newton_decrement=float(decrement),
    )


def _comparison_entry(result: FitResult) -> dict:
    return {
        "log_likelihood": result.log_likelihood,
        "aic": result.aic,
        "bic": result.bic,
        "spectrum_log10_rms_ratio_below_1Hz": result.goodness["spectrum_log10_rms_ratio_below_1Hz"],
        "converged": result.converged,
        "upright_stable": result.goodness["upright_stable"],
        "free": list(result.free),
        "sway_metrics": result.goodness.get("sway_metrics"),
    }


def compare(passive: FitResult, active: FitResult) -> dict:
    """``{passive: {...}, active: {...}, delta_aic, delta_bic, preferred}`` of two stochastic fits
    of the same samples (``delta`` = active - passive: negative favours the active model)."""
    for r in (passive, active):
        if r.log_likelihood is None:
            raise ValueError(
                f"fit of {r.source} has no likelihood (a {r.objective} fit): "
                "compare stochastic fits"
            )
    rates = [r.options.get("likelihood_sample_rate_Hz") for r in (passive, active)]
    samples = [r.options.get("samples") for r in (passive, active)]
    if samples[0] != samples[1] or rates[0] != rates[1]:
        raise ValueError(
            f"the fits used different samples ({samples} samples at {rates} Hz): their likelihoods "
            "do not compare"
        )
    d_aic, d_bic = active.aic - passive.aic, active.bic - passive.bic
    return {
        "passive": _comparison_entry(passive),
        "active": _comparison_entry(active),
        "delta_aic": d_aic,
        "delta_bic": d_bic,
        "preferred_by_aic": "active" if d_aic < 0 else "passive",
    }


def attach_comparison(active: FitResult, passive: FitResult) -> FitResult:
    """``active`` with ``comparison`` filled from :func:`compare` and the passive model's spectrum
    in ``curves`` (``passive_model_psd``, on the same frequencies: the fits used the same
    samples)."""
    active.comparison = compare(passive, active)
    active.curves["passive_model_psd"] = passive.curves["model_psd"]
    return active
