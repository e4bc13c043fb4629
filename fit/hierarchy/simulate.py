"""A simulated two-group study of per-trial estimates: the hierarchical model's own second stage,
for recovery checks of :func:`~fit.hierarchy.compare_groups` (tests, notebook 09, benchmarks)."""

from __future__ import annotations

import math

import numpy as np

from .table import Trial

GROUPS = ("controls", "patients")


def simulated_study(
    seed: int,
    difference: float = 0.03,
    subjects: int = 20,
    trials: int = 3,
    *,
    mean: float = 0.18,
    between_subjects: float = 0.15,
    between_trials: float = 0.08,
    trial_se: float = 0.03,
    name: str = "tau",
) -> tuple[list[Trial], dict[str, float]]:
    """``(trials, own)``: per-trial estimates of ``name`` in two groups of ``subjects`` subjects x
    ``trials`` trials, the patients' mean ``difference`` above the controls' ``mean``; each
    subject's own value log-normal about its group's (SD ``between_subjects`` on the log scale),
    each trial's log-normal about its subject's (``between_trials``), each estimate that plus
    normal error of SD ``trial_se`` (a 60 s trial's standard error of the delay, s).  ``own`` maps
    each subject to its own value."""
    rng = np.random.default_rng(seed)
    out, own = [], {}
    for group, centre in zip(GROUPS, (mean, mean + difference)):
        for s in range(subjects):
            subject = f"{group}{s}"
            theta = math.log(centre) + between_subjects * rng.standard_normal()
            own[subject] = math.exp(theta)
            for t in range(trials):
                value = math.exp(theta + between_trials * rng.standard_normal())
                estimate = value + trial_se * rng.standard_normal()
                source = f"{subject}_trial_{t}"
                out.append(Trial(source, subject, group, {name: estimate}, {name: trial_se}))
    return out, own
