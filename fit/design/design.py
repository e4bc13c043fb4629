"""Designing a perturbation: a multisine whose line amplitudes minimise a criterion of the
targets' predicted covariance within a laboratory's limits, and the assessment of any periodic
stimulus (the designed one, a flat multisine, Peterka's PRTS) under the same limits.

:func:`design` optimises the amplitudes on the band's lines (:mod:`fit.design.optimise`), lowers
the peak by the phases, and scales the result onto the limits; where a peak limit binds it
optimises once more with the rms limits the realised crest factors imply.  :func:`assess`
scales a signal to the largest multiple that meets every limit and predicts the standard errors
of its experiment.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from stance_jax.stimulus import PRTS, AbstractStimulus, Multisine
from stance_jax.stimulus.signals import AbstractSignal

from ..free import FitError
from .criteria import CRITERIA, Constraints
from .experiment import Experiment
from .information import TARGETS, LineInformation, line_information
from .optimise import low_crest_phases, optimise_amplitudes


class DesignError(FitError):
    """A design was asked for something impossible (no line in the band, a duration that is not
    a whole number of periods, an unknown target) or did not converge."""


@dataclasses.dataclass(frozen=True)
class Assessment:
    """A stimulus scaled onto the limits, the standard errors it predicts for every target
    (:data:`~fit.design.information.TARGETS`; inf where the kind leaves a target undetermined),
    its forced sway (rad) and stimulus (N m or rad) rms and peak, and the limit that binds."""

    signal: AbstractSignal
    std_errors: dict[str, float]
    sway_rms: float
    sway_peak: float
    stimulus_rms: float
    stimulus_peak: float
    binding: str

    @property
    def crest_factor(self) -> float:
        return self.stimulus_peak / self.stimulus_rms


@dataclasses.dataclass(frozen=True)
class Design:
    """The designed stimulus (``assessment.signal``, a :class:`Multisine`), its kind, duration,
    targets and criterion, every start's final criterion and whether the optimisation
    converged."""

    kind: type[AbstractStimulus]
    duration_s: float
    targets: tuple[str, ...]
    criterion: str
    assessment: Assessment
    start_criteria: tuple[float, ...]
    converged: bool

    @property
    def stimulus(self) -> AbstractStimulus:
        return self.kind(self.assessment.signal)


def _scaled(signal: AbstractSignal, factor: float) -> AbstractSignal:
    if isinstance(signal, Multisine):
        return eqx.tree_at(lambda s: s.amplitudes, signal, signal.amplitudes * factor)
    if isinstance(signal, PRTS):
        return eqx.tree_at(lambda s: s.peak_to_peak, signal, signal.peak_to_peak * factor)
    raise DesignError(f"cannot scale a {type(signal).__name__}: expected a Multisine or a PRTS")


def _harmonics(signal: AbstractSignal, frequencies: np.ndarray) -> tuple[int, ...]:
    return tuple(int(m) for m in np.rint(frequencies * signal.period_s))


def assess(
    experiment: Experiment,
    kind: type[AbstractStimulus],
    signal: AbstractSignal,
    constraints: Constraints,
    duration_s: float,
    info: LineInformation | None = None,
) -> Assessment:
    """``signal`` (periodic) scaled to the largest multiple that meets ``constraints``, and what
    its experiment of ``duration_s`` predicts (``info``: its lines' information, if computed)."""
    frequencies, X = signal.spectrum()
    if info is None:
        info = line_information(experiment, kind, frequencies, duration_s)
    h = np.asarray(info.transfer) * X
    sway = Multisine(signal.period_s, _harmonics(signal, frequencies), np.abs(h), np.angle(h))
    ratios = {
        "sway_rms": (constraints.sway_rms, sway.rms()),
        "sway_peak": (constraints.sway_peak, sway.peak()),
        "stimulus_rms": (constraints.stimulus_rms, signal.rms()),
        "stimulus_peak": (constraints.stimulus_peak, signal.peak()),
    }
    factors = {k: limit / value for k, (limit, value) in ratios.items() if limit is not None}
    binding = min(factors, key=factors.get)
    s = factors[binding]
    se = np.asarray(info.std_errors(jnp.abs(jnp.asarray(X)) * s))
    return Assessment(
        _scaled(signal, s),
        dict(zip(TARGETS, (float(x) for x in se))),
        s * sway.rms(),
        s * sway.peak(),
        s * signal.rms(),
        s * signal.peak(),
        binding,
    )


def lines_of(
    targets: tuple[str, ...],
    criterion: str,
    duration_s: float,
    period_s: float,
    band_hz: tuple[float, float],
    lines: str = "odd",
    *,
    rate_hz: float,
) -> Multisine:
    """The unit multisine on a design's lines, once its request is checked (:class:`DesignError`:
    an unknown target or criterion, a duration that is not a whole number of periods, a band
    reaching the Nyquist frequency of the likelihood's ``rate_hz``, or none of its lines)."""
    unknown = [t for t in targets if t not in TARGETS]
    if unknown or not targets:
        raise DesignError(
            f"target(s) {unknown or targets!r}; expected some of {', '.join(TARGETS)}"
        )
    if criterion not in CRITERIA:
        raise DesignError(f"criterion {criterion!r}; expected one of {', '.join(CRITERIA)}")
    periods = duration_s / period_s
    if not (math.isfinite(periods) and periods >= 1 and abs(periods - round(periods)) < 1e-9):
        raise DesignError(
            f"duration {duration_s!r} s: expected a whole number of the {period_s!r} s period"
        )
    if not band_hz[1] < 0.5 * rate_hz:
        raise DesignError(
            f"band up to {band_hz[1]!r} Hz: expected below the likelihood's Nyquist frequency "
            f"{0.5 * rate_hz:g} Hz"
        )
    try:
        return Multisine.design(period_s, *band_hz, lines=lines)
    except ValueError as error:
        raise DesignError(str(error)) from None


def design(
    experiment: Experiment,
    kind: type[AbstractStimulus],
    constraints: Constraints = Constraints(),
    *,
    targets: tuple[str, ...] = ("passive_stiffness",),
    criterion: str = "A",
    duration_s: float = 180.0,
    period_s: float = 20.0,
    band_hz: tuple[float, float] = (0.05, 3.0),
    lines: str = "odd",
    prior: Experiment | None = None,
) -> Design:
    """The multisine of period ``period_s`` on the ``lines`` harmonics in ``band_hz`` that
    minimises the ``criterion`` (``"A"`` or ``"D"``, :mod:`fit.design.criteria`) of ``targets``
    for ``duration_s`` of stimulus ``kind`` within ``constraints``; ``prior``: an
    :class:`Experiment` batched over draws of the truth (the criterion is their mean)."""
    template = lines_of(
        targets, criterion, duration_s, period_s, band_hz, lines, rate_hz=experiment.rate_hz
    )
    harmonics = template.harmonics
    frequencies = template.frequencies()
    info = line_information(experiment, kind, frequencies, duration_s)
    chosen = info.only(targets)
    blind = [t for t, g in zip(targets, np.asarray(chosen.targets)) if np.abs(g) @ info.held > 0]
    if blind:
        raise DesignError(
            f"target(s) {blind}: a {kind.name} stimulus does not reach that sensory channel"
        )
    if prior is not None:
        prior = jax.vmap(lambda e: line_information(e, kind, frequencies, duration_s))(prior)
        prior = prior.only(targets)
    crests = (math.sqrt(2), math.sqrt(2))
    for _ in range(2):
        solution = optimise_amplitudes(
            chosen, constraints.rms_limits(*crests), criterion, prior=prior
        )
        a = np.asarray(solution.amplitudes)
        signal = Multisine(period_s, harmonics, a, low_crest_phases(a, harmonics))
        assessment = assess(experiment, kind, signal, constraints, duration_s, info)
        if assessment.binding in ("sway_rms", "stimulus_rms"):
            break
        crests = (
            assessment.sway_peak / assessment.sway_rms,
            assessment.stimulus_peak / assessment.stimulus_rms,
        )
    return Design(
        kind,
        duration_s,
        tuple(targets),
        criterion,
        assessment,
        tuple(float(c) for c in np.asarray(solution.criteria)),
        solution.converged,
    )
