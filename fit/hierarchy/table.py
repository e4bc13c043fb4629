"""Per-trial estimates arranged for the hierarchical model: quantities, subjects, groups, trials."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

SCALES = ("log", "identity")


class GroupError(ValueError):
    """Trials, subjects or groups that cannot form a group comparison."""


@dataclasses.dataclass(frozen=True)
class Quantity:
    """A per-trial quantity compared across subjects: ``scale`` is ``"log"`` for a positive one
    (fitted on the log scale, intervals back-transformed) or ``"identity"``."""

    name: str
    unit: str
    scale: str = "log"

    def __post_init__(self):
        if self.scale not in SCALES:
            raise ValueError(f"quantity {self.name!r}: scale {self.scale!r}; expected {SCALES}")

    def forward(self, value, std_error) -> tuple[float, float]:
        """The estimate and its standard error on the fitted scale (delta method for the log);
        NaN where the trial does not determine it (None or non-finite as JSON keeps them, or a log
        quantity at or below 0)."""
        if value is None or std_error is None:
            return math.nan, math.nan
        value, std_error = float(value), float(std_error)
        if not (math.isfinite(value) and math.isfinite(std_error) and std_error >= 0):
            return math.nan, math.nan
        if self.scale == "identity":
            return value, std_error
        if value <= 0:
            return math.nan, math.nan
        return math.log(value), std_error / value

    def back(self, z):
        """Values on the quantity's own scale of fitted-scale values ``z``."""
        return np.exp(z) if self.scale == "log" else np.asarray(z)


@dataclasses.dataclass(frozen=True)
class Trial:
    """One trial's estimates (``{quantity: value}`` and standard errors, on the quantities' own
    scales; 0 for an exactly computed metric, inf for an undetermined one)."""

    source: str
    subject: str
    group: str
    values: Mapping[str, float]
    std_errors: Mapping[str, float]


@dataclasses.dataclass(frozen=True)
class TrialTable:
    """The trials as padded arrays, quantities first: ``z[q, s, t]``, ``error_variance`` and
    ``observed`` (False where trial ``t`` of subject ``s`` lacks quantity ``q`` or does not
    exist), ``group[s, g]`` one-hot."""

    quantities: tuple[Quantity, ...]
    groups: tuple[str, ...]
    subjects: tuple[str, ...]
    trials: tuple[tuple[str, ...], ...]
    z: np.ndarray
    error_variance: np.ndarray
    observed: np.ndarray
    group: np.ndarray

    @classmethod
    def from_trials(cls, trials: Sequence[Trial], quantities: Sequence[Quantity]) -> TrialTable:
        """Arrange ``trials``; a subject in two groups, a group without subjects or a quantity no
        two subjects determine is a :class:`GroupError`."""
        if not trials:
            raise GroupError("no trials to compare")
        subject_group: dict[str, str] = {}
        for t in trials:
            known = subject_group.setdefault(t.subject, t.group)
            if known != t.group:
                raise GroupError(
                    f"subject {t.subject!r} has trials in groups {known!r} and {t.group!r} "
                    f"({t.source}); expected each subject in one group"
                )
        groups = tuple(dict.fromkeys(t.group for t in trials))
        subjects = tuple(subject_group)
        by_subject = {s: [t for t in trials if t.subject == s] for s in subjects}
        width = max(len(v) for v in by_subject.values())
        shape = (len(quantities), len(subjects), width)
        z, variance = np.zeros(shape), np.ones(shape)
        observed = np.zeros(shape, bool)
        for k, q in enumerate(quantities):
            for i, s in enumerate(subjects):
                for j, t in enumerate(by_subject[s]):
                    if q.name not in t.values:
                        continue
                    value, error = q.forward(t.values[q.name], t.std_errors.get(q.name, 0.0))
                    if math.isfinite(value):
                        z[k, i, j], variance[k, i, j], observed[k, i, j] = value, error**2, True
            if observed[k].any(axis=1).sum() < 2:
                raise GroupError(
                    f"quantity {q.name!r} is determined in fewer than two subjects; expected at "
                    "least two to estimate a spread"
                )
        group = np.array([[subject_group[s] == g for g in groups] for s in subjects], float)
        return cls(
            tuple(quantities),
            groups,
            subjects,
            tuple(tuple(t.source for t in by_subject[s]) for s in subjects),
            z,
            variance,
            observed,
            group,
        )

    def standardised(self) -> tuple[np.ndarray, np.ndarray]:
        """Per quantity, the centre and scale the priors are stated in: the median of the observed
        estimates, and their SD (at least their median standard error, and positive)."""
        centre, scale = [], []
        for z, v, o in zip(self.z, self.error_variance, self.observed, strict=True):
            values = z[o]
            centre.append(np.median(values))
            spread = max(np.std(values), np.median(np.sqrt(v[o])))
            scale.append(spread if spread > 0 else 1.0)
        return np.array(centre), np.array(scale)
