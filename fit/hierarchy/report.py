"""The posterior as a report: per group the subjects' shrunk estimates, the mean and the spread,
with 95 % intervals; with two groups their difference."""

from __future__ import annotations

import numpy as np

from .sample import Posterior
from .table import TrialTable

LEVEL = 0.95


def _interval(draws) -> dict:
    """Posterior median and central 95 % interval of ``draws``."""
    lo, mid, hi = np.percentile(draws, [50 * (1 - LEVEL), 50, 50 * (1 + LEVEL)])
    return {"estimate": float(mid), "interval_95": [float(lo), float(hi)]}


def group_report(table: TrialTable, posterior: Posterior) -> dict:
    """``{groups: {NAME: {subjects, mean, spread}}, within_subject_sd, difference?, sampler}``.

    Means and subjects' estimates are on each quantity's own scale (a log quantity's mean is its
    group's geometric mean); spreads are SDs on the fitted scale (for a log quantity, the SD of the
    log: about the coefficient of variation); ``difference`` (two groups, the second less the first)
    is the difference of the group means with its interval, and for a log quantity their ratio."""
    groups = {}
    for g, name in enumerate(table.groups):
        members = [s for s in range(len(table.subjects)) if table.group[s, g]]
        subjects = {}
        for s in members:
            subjects[table.subjects[s]] = {"trials": list(table.trials[s])} | {
                q.name: _interval(q.back(posterior.theta[:, k, s]))
                | {
                    "trial_mean": float(q.back(table.z[k, s][table.observed[k, s]].mean()))
                    if table.observed[k, s].any()
                    else None,
                    "shrinkage": float(posterior.shrinkage[:, k, s].mean()),
                }
                for k, q in enumerate(table.quantities)
            }
        groups[name] = {
            "subjects": subjects,
            "mean": {
                q.name: _interval(q.back(posterior.mu[:, k, g])) | {"unit": q.unit}
                for k, q in enumerate(table.quantities)
            },
            "spread": {
                q.name: _interval(posterior.sigma[:, k, g]) | {"scale": q.scale}
                for k, q in enumerate(table.quantities)
            },
        }
    out = {
        "groups": groups,
        "within_subject_sd": {
            q.name: _interval(posterior.omega[:, k]) | {"scale": q.scale}
            for k, q in enumerate(table.quantities)
        },
    }
    if len(table.groups) == 2:
        out["difference"] = {}
        for k, q in enumerate(table.quantities):
            first, second = (q.back(posterior.mu[:, k, g]) for g in (0, 1))
            entry = _interval(second - first) | {"unit": q.unit}
            if q.scale == "log":
                entry["ratio"] = _interval(second / first)
            out["difference"][q.name] = entry
        out["difference_of"] = f"{table.groups[1]} - {table.groups[0]}"
    out["sampler"] = {
        "method": "NUTS (numpyro), hyperparameters; subjects from their normal conditionals",
        "r_hat_max": posterior.r_hat,
        "effective_draws_min": posterior.effective_draws,
        "divergences": posterior.divergences,
        "draws": int(posterior.mu.shape[0]),
        "converged": posterior.converged,
        "message": posterior.message,
    }
    return out
