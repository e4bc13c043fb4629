"""What a group comparison compares, from each trial's fit and recording: the controller, the
stiffness per the subject's m g h, the sway metrics and each leg's weight and torque shares."""

from __future__ import annotations

import math
import pathlib
import re

import numpy as np

from stance_jax.analysis.sway_metrics import sway_metrics

from .table import GroupError, Quantity, Trial

SUBJECT_PATTERN = r"^(?P<subject>.+?)_trial_\d+$"
"""Default subject of a file: its stem up to ``_trial_<n>`` (the whole stem where it has none)."""
FIT_QUANTITIES = (
    Quantity("control_stiffness_per_mgh", "m g h"),
    Quantity("control_damping_per_mgh_s", "m g h s"),
    Quantity("control_delay_s", "s"),
    Quantity("total_stiffness_per_mgh", "m g h"),
    Quantity("noise_torque", "N m s^1/2"),
)
"""The active fit's quantities (``fit.derived``'s per-m g h values, the delay, the torque noise).
The passive share is left out: quiet sway leaves it to its prior (docs/fitting.md)."""
SWAY_QUANTITIES = (
    Quantity("sway_rms_deg", "deg"),
    Quantity("sway_mean_velocity_deg_s", "deg/s"),
)
"""Sway metrics of the recording (``stance_jax.analysis.sway_metrics``)."""
SWAY_SEGMENTS = 4
"""A trial's sway metric is the mean over this many equal segments, its standard error their SD
over sqrt(4): the sampling error of a finite recording (without it, a metric computed exactly
leaves the between-subject and between-trial spreads a curved ridge that NUTS diverges in)."""
LEG_FIELDS = ("weight_share", "torque_share")


def subject_of(path, pattern: str = SUBJECT_PATTERN) -> str:
    """The subject named by a file's stem: the ``subject`` group of ``pattern`` (or its first
    group), the whole stem where ``pattern`` does not match."""
    stem = pathlib.Path(path).stem
    match = re.match(pattern, stem)
    if match is None:
        return stem
    groups = match.groupdict()
    name = groups.get("subject") if "subject" in groups else (match.groups() or (stem,))[0]
    if not name:
        raise GroupError(f"{path}: --subject-pattern {pattern!r} matched an empty subject name")
    return name


def fit_values(result) -> tuple[dict, dict]:
    """``(values, std_errors)`` of :data:`FIT_QUANTITIES` from an active stochastic fit."""
    d, e, s = result.derived, result.estimates, result.std_errors
    values = {
        "control_stiffness_per_mgh": (d["control"]["per_mgh"], d["control"]["std_error_per_mgh"]),
        "control_damping_per_mgh_s": (
            d["control_damping"]["per_mgh"],
            d["control_damping"]["std_error_per_mgh"],
        ),
        "control_delay_s": (e["control_delay"], s["control_delay"]),
        "total_stiffness_per_mgh": (d["total"]["per_mgh"], d["total"]["std_error_per_mgh"]),
        "noise_torque": (e["noise_torque"], s["noise_torque"]),
    }
    return {k: v[0] for k, v in values.items()}, {k: v[1] for k, v in values.items()}


def sway_values(trace) -> tuple[dict, dict]:
    """``(values, std_errors)`` of :data:`SWAY_QUANTITIES` (degrees), over
    :data:`SWAY_SEGMENTS` segments of the recording."""
    segments = np.array_split(np.asarray(trace.angle_rad), SWAY_SEGMENTS)
    metrics = [sway_metrics(x, trace.sample_rate) for x in segments]
    out = {
        "sway_rms_deg": [math.degrees(m["rms"]) for m in metrics],
        "sway_mean_velocity_deg_s": [math.degrees(m["mean_velocity"]) for m in metrics],
    }
    values = {k: float(np.mean(v)) for k, v in out.items()}
    errors = {k: float(np.std(v, ddof=1) / math.sqrt(SWAY_SEGMENTS)) for k, v in out.items()}
    return values, errors


def leg_values(legs: dict) -> tuple[dict, dict]:
    """Each leg's weight and torque shares (``<leg>_weight_share``, ...), the file's first leg also
    as ``first_leg_...``, from ``stance_jax.analysis.legs.leg_shares``."""
    values, errors = {}, {}
    named = [(name, v) for name, v in legs.items() if isinstance(v, dict) and LEG_FIELDS[0] in v]
    for k, (name, leg) in enumerate(named):
        for prefix in [name] + (["first_leg"] if k == 0 else []):
            for field in LEG_FIELDS:
                values[f"{prefix}_{field}"] = leg[field]
                errors[f"{prefix}_{field}"] = leg.get(f"{field}_std_error", 0.0)
    return values, errors


def leg_quantities(trials) -> tuple[Quantity, ...]:
    """The leg shares every trial has, in the first trial's order (shares: the identity scale)."""
    names = [n for n in trials[0].values if n.endswith(LEG_FIELDS)]
    return tuple(
        Quantity(n, "fraction", "identity") for n in names if all(n in t.values for t in trials)
    )


def trial(result, trace, subject: str, group: str, legs: dict | None = None) -> Trial:
    """One trial of a group comparison: the fit's quantities, the sway metrics and the legs."""
    values, errors = fit_values(result)
    sway, sway_errors = sway_values(trace)
    values, errors = values | sway, errors | sway_errors
    if legs:
        leg_v, leg_e = leg_values(legs)
        values, errors = values | leg_v, errors | leg_e
    finite = {k: float(v) if np.isfinite(v) else math.nan for k, v in values.items()}
    return Trial(str(trace.source), subject, group, finite, errors)
