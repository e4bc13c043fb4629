"""The ``--stimulus`` options of ``stance simulate``: a known stimulus (a PRTS, a multisine or a
recorded file) of one of the three kinds of :mod:`stance_jax.stimulus` (docs/stimuli.md)."""

from __future__ import annotations

import math
import pathlib

from ..io.trace import STIMULUS_KINDS
from ._common import CommandError, finite_float, positive_float

SIGNALS = ("prts", "multisine")
"""The generated signals of ``--stimulus``; any other value names a file."""
MULTISINE_DEFAULTS = {"stimulus_band": (0.05, 2.0), "stimulus_slope": 0.0, "stimulus_period": 20.0}
"""The multisine's band (Hz), amplitude slope and period (s) unless given."""
_MULTISINE_OPTIONS = tuple(MULTISINE_DEFAULTS)
COVER_TOLERANCE = 1e-9
"""Fraction of the run by which a stimulus file's time span may fall short of it."""


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_stimulus_arguments(parser) -> None:
    """``--stimulus``, ``--stimulus-kind``, ``--stimulus-amplitude`` and the multisine's
    ``--stimulus-band``, ``--stimulus-slope``, ``--stimulus-period``."""
    group = parser.add_argument_group("known stimulus (perturbed stance; docs/stimuli.md)")
    group.add_argument(
        "--stimulus",
        metavar="prts|multisine|FILE",
        help="a PRTS (Peterka's, 60.5 s cycle), a multisine, or a CSV file with time_s and one of "
        "torque_Nm, surface_tilt_rad|deg, visual_tilt_rad|deg; added to any torque noise",
    )
    group.add_argument(
        "--stimulus-kind",
        choices=STIMULUS_KINDS,
        metavar="KIND",
        help="torque (about both ankles), surface (support-surface tilt) or visual "
        "(visual-surround tilt); default torque, or for a FILE its column's kind",
    )
    group.add_argument(
        "--stimulus-amplitude",
        type=positive_float,
        metavar="A",
        help="peak-to-peak for prts, rms for multisine: in N m for a torque, in DEGREES for a tilt",
    )
    group.add_argument(
        "--stimulus-band",
        type=positive_float,
        nargs=2,
        metavar=("F_MIN", "F_MAX"),
        help="multisine: odd harmonics of 1/period in F_MIN..F_MAX Hz (default 0.05 2)",
    )
    group.add_argument(
        "--stimulus-slope",
        type=finite_float,
        metavar="X",
        help="multisine: line amplitudes proportional to f^X (default 0, flat)",
    )
    group.add_argument(
        "--stimulus-period",
        type=positive_float,
        metavar="S",
        help="multisine: period in s (default 20)",
    )


def stimulus_from_args(args, duration: float):
    """The stimulus the arguments ask for (an ``AbstractStimulus``), or None; bad input:
    :class:`CommandError` (status 2)."""
    _check_applicable(args)
    if args.stimulus is None:
        return None
    if args.stimulus in SIGNALS:
        return _generated(args)
    return _recorded(args, duration)


def _check_applicable(args) -> None:
    """Refuse options that do not apply to the ``--stimulus`` given (or to none)."""
    given = [
        name
        for name in ("stimulus_kind", "stimulus_amplitude") + _MULTISINE_OPTIONS
        if getattr(args, name) is not None
    ]
    if args.stimulus is None and given:
        raise CommandError(f"{_option(given[0])} needs --stimulus prts|multisine|FILE")
    if args.stimulus != "multisine":
        extra = [name for name in given if name in _MULTISINE_OPTIONS]
        if extra:
            raise CommandError(
                f"{_option(extra[0])} applies to --stimulus multisine, not {args.stimulus}"
            )
    if args.stimulus in SIGNALS and args.stimulus_amplitude is None:
        raise CommandError(
            f"--stimulus {args.stimulus} needs --stimulus-amplitude A (peak-to-peak for prts, rms "
            "for multisine; N m for a torque, degrees for a tilt)"
        )
    if args.stimulus not in SIGNALS and args.stimulus_amplitude is not None:
        raise CommandError(
            f"--stimulus-amplitude applies to --stimulus prts|multisine, not a file "
            f"({args.stimulus}: its values are the stimulus)"
        )


def _si_amplitude(args, kind: str) -> float:
    """``--stimulus-amplitude`` in SI units: N m for a torque, degrees to radians for a tilt."""
    amplitude = args.stimulus_amplitude
    return amplitude if kind == "torque" else math.radians(amplitude)


def _generated(args):
    """``--stimulus prts`` or ``multisine``, of ``--stimulus-kind`` (default torque)."""
    from ..stimulus import KINDS, PRTS, Multisine

    kind = args.stimulus_kind or "torque"
    amplitude = _si_amplitude(args, kind)
    if args.stimulus == "prts":
        return KINDS[kind](PRTS(peak_to_peak=amplitude))
    options = {
        name: MULTISINE_DEFAULTS[name] if getattr(args, name) is None else getattr(args, name)
        for name in _MULTISINE_OPTIONS
    }
    f_min, f_max = options["stimulus_band"]
    try:
        signal = Multisine.design(
            options["stimulus_period"],
            f_min,
            f_max,
            slope=options["stimulus_slope"],
            rms=amplitude,
        )
    except ValueError as error:
        raise CommandError(f"--stimulus multisine: {error}") from None
    return KINDS[kind](signal)


def _recorded(args, duration: float):
    """``--stimulus FILE``: its one stimulus column (of ``--stimulus-kind`` when given), which
    must span the run."""
    from ..io import TraceError, read_stimulus
    from ..stimulus import from_record

    path = pathlib.Path(args.stimulus)
    if not path.is_file():
        raise CommandError(
            f"--stimulus {args.stimulus}: no such file; expected prts, multisine or a CSV file"
        )
    try:
        samples = read_stimulus(path, args.stimulus_kind)
    except TraceError as error:
        message = f"--stimulus {error}".replace("stimulus_kind=", "--stimulus-kind ")
        raise CommandError(message) from None
    _check_covers(samples, duration)
    return from_record(samples.kind, samples.time, samples.values)


def _check_covers(samples, duration: float) -> None:
    """Refuse a stimulus file whose time span does not cover the run, 0 to ``duration`` s."""
    start, end = float(samples.time[0]), float(samples.time[-1])
    slack = COVER_TOLERANCE * duration
    if start <= slack and end >= duration - slack:
        return
    raise CommandError(
        f"--stimulus {samples.where.source}: column {samples.time_column!r} spans {start:.6g} to "
        f"{end:.6g} s; expected a stimulus over the whole run, 0 to {duration:g} s"
    )


def stimulus_column(stimulus, times) -> dict:
    """The stimulus at the sample ``times`` as its SI column of a trace file, e.g.
    ``{"surface_tilt_rad": values}`` (empty without a stimulus)."""
    if stimulus is None:
        return {}
    from ..io.stimulus_columns import WRITTEN_COLUMNS

    return {WRITTEN_COLUMNS[stimulus.name]: stimulus.signal(times)}


KIND_WORDS = {"torque": "external torque", "surface": "surface tilt", "visual": "visual tilt"}


def rms_words(kind: str, rms: float) -> str:
    """An rms in the command line's units: ``"3.2 N m rms"`` or ``"0.52 deg rms"``."""
    return f"{rms:.3g} N m rms" if kind == "torque" else f"{math.degrees(rms):.3g} deg rms"


def stimulus_words(stimulus) -> str:
    """The stimulus in a few words, e.g. ``"surface tilt (PRTS), 0.52 deg rms, crest factor
    1.7"``."""
    signal = stimulus.signal
    return (
        f"{KIND_WORDS[stimulus.name]} ({type(signal).__name__}), "
        f"{rms_words(stimulus.name, signal.rms())}, crest factor {signal.crest_factor():.3g}"
    )


def add_recorded_stimulus_arguments(parser) -> None:
    """``--stimulus FILE`` and ``--stimulus-kind`` of a command that reads a trace (the readers'
    ``stimulus=`` and ``stimulus_kind=``)."""
    group = parser.add_argument_group("known stimulus (docs/io.md, 'Stimulus columns')")
    group.add_argument(
        "--stimulus",
        type=pathlib.Path,
        metavar="FILE",
        help="a CSV file with time_s (the trace's clock) and one of torque_Nm, "
        "surface_tilt_rad|deg, visual_tilt_rad|deg (default: the trace's own stimulus column)",
    )
    group.add_argument(
        "--stimulus-kind",
        choices=STIMULUS_KINDS,
        metavar="KIND",
        help="read the stimulus column of this kind: torque, surface or visual",
    )


def _rms(values) -> float:
    import numpy as np

    return float(np.sqrt(np.mean(np.square(values))))


def record_words(record) -> str:
    """A trace's known stimulus in a few words, e.g. ``"known stimulus: surface tilt, 0.52 deg
    rms (column surface_tilt_rad)"``."""
    return (
        f"known stimulus: {KIND_WORDS[record.kind]}, {rms_words(record.kind, _rms(record.values))}"
        f" (column {record.column})"
    )


def record_report(record, options: dict) -> dict:
    """The trace's stimulus as the fit's JSON reports it: kind, unit, rms and column (with the
    fit's own ``options["stimulus"]`` where it has one)."""
    own = options.get("stimulus", {})
    return (
        {"kind": record.kind, "unit": record.unit, "rms": _rms(record.values)}
        | own
        | {"column": record.column}
    )
