"""Stimulus columns: the known stimulus of a perturbed-stance recording, read beside its angle.

A stimulus is a column of the trace's own CSV table or of a separate two-column file (``time_s``
and one stimulus column). :func:`attach` checks it (finite), puts it on a uniform grid at its own
median rate, low-pass filters it with the angle's zero-phase filter (the cut-off the angle got,
anti-alias included), interpolates it linearly onto the trace's time grid (so it follows the
angle's resampling and cropping), checks that it varies there, and never detrends it.
See docs/io.md, "Stimulus columns".
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from . import preprocess
from .table import Table, TraceError, Where, read_table, shown
from .trace import STIMULUS_KINDS, StimulusRecord, Trace

STIMULUS_COLUMNS = {
    "torque_Nm": ("torque", "N m"),
    "surface_tilt_rad": ("surface", "rad"),
    "surface_tilt_deg": ("surface", "deg"),
    "visual_tilt_rad": ("visual", "rad"),
    "visual_tilt_deg": ("visual", "deg"),
}
"""Column name -> (kind, unit in the file); degrees are converted to radians."""
WRITTEN_COLUMNS = {
    "torque": "torque_Nm",
    "surface": "surface_tilt_rad",
    "visual": "visual_tilt_rad",
}
"""The SI column each kind is written as."""
TIME_COLUMN = "time_s"
"""The time column of a separate stimulus file (seconds, on the trace's clock)."""
COVER_TOLERANCE = 1e-9
"""Fraction of the stimulus's duration by which its time span may fall short of the trace's."""
_LOOKS_LIKE = re.compile(r"(torque|surface_tilt|visual_tilt)(_[A-Za-z]+)?")
"""A header name of this form that is not in ``STIMULUS_COLUMNS`` is refused, not ignored."""


@dataclasses.dataclass(frozen=True)
class Samples:
    """A stimulus as read: SI values at the file's time stamps."""

    time: np.ndarray
    values: np.ndarray
    column: str
    time_column: str
    where: Where

    @property
    def kind(self) -> str:
        return STIMULUS_COLUMNS[self.column][0]


def check_kind(kind: str | None, source: str) -> None:
    """Refuse a ``stimulus_kind`` that is not one of :data:`STIMULUS_KINDS` or None."""
    if kind is not None and kind not in STIMULUS_KINDS:
        raise TraceError(
            f"{source}: stimulus_kind={kind!r} is unknown; expected one of {STIMULUS_KINDS} or None"
        )


def stimulus_column(names, source: str, kind: str | None) -> str | None:
    """The one stimulus column of a header (of ``kind`` when given); None when it has none."""
    check_kind(kind, source)
    unknown = [n for n in names if _LOOKS_LIKE.fullmatch(n) and n not in STIMULUS_COLUMNS]
    if unknown:
        raise TraceError(
            f"{source}: column {shown(unknown[0])} looks like a stimulus but names no known kind "
            f"and unit; expected one of {list(STIMULUS_COLUMNS)} (units are never guessed)"
        )
    found = [n for n in names if n in STIMULUS_COLUMNS and kind in (None, STIMULUS_COLUMNS[n][0])]
    if len(found) > 1:
        several_kinds = len({STIMULUS_COLUMNS[n][0] for n in found}) > 1
        hint = "; stimulus_kind= reads one kind" if several_kinds else ""
        raise TraceError(
            f"{source}: columns {shown(found)} are each a stimulus; expected one (combined "
            f"stimuli are not supported yet{hint})"
        )
    return found[0] if found else None


def to_si(raw: np.ndarray, column: str, where: Where) -> np.ndarray:
    """The column's values in N m or rad, refused when any is missing or not finite."""
    bad = np.flatnonzero(~np.isfinite(raw))
    if bad.size:
        raise TraceError(
            f"{where.source}: column {column!r}, {where.at(bad[0])}: {float(raw[bad[0]])!r} "
            f"({bad.size} such value(s)); expected a finite number (a stimulus has no gaps)"
        )
    return np.radians(raw) if STIMULUS_COLUMNS[column][1] == "deg" else raw


def table_samples(table: Table, time_column: str, kind: str | None) -> Samples | None:
    """The stimulus column of a table, or None when it has none (and no ``kind`` is asked for)."""
    column = stimulus_column(table.names, table.source, kind)
    if column is None:
        if kind is None:
            return None
        names = [n for n, (k, _) in STIMULUS_COLUMNS.items() if k == kind]
        raise TraceError(
            f"{table.source}: stimulus_kind={kind!r}, but none of the columns {names}; "
            f"the header has {shown(list(table.names))}"
        )
    time, raw = table.require([time_column, column]).T
    return Samples(time, to_si(raw, column, table.where), column, time_column, table.where)


def read_stimulus(path, kind: str | None = None) -> Samples:
    """A separate stimulus file: ``time_s`` (strictly increasing) and one stimulus column."""
    table = read_table(path)
    samples = table_samples(table, TIME_COLUMN, kind)
    if samples is None:
        raise TraceError(
            f"{table.source}: a stimulus file needs {TIME_COLUMN!r} and one of the columns "
            f"{list(STIMULUS_COLUMNS)}; the header has {shown(list(table.names))}"
        )
    preprocess.check_time(samples.time, samples.where, TIME_COLUMN)
    return samples


def file_samples(path, kind: str | None, source: str) -> Samples | None:
    """The stimulus of the ``stimulus=`` file of a reader whose format has no stimulus columns."""
    if path is not None:
        return read_stimulus(path, kind)
    check_kind(kind, source)
    if kind is not None:
        raise TraceError(
            f"{source}: stimulus_kind={kind!r} without a stimulus file; expected stimulus=PATH "
            "(this format has no stimulus columns)"
        )
    return None


def csv_samples(table: Table, time_column: str, path, kind: str | None) -> Samples | None:
    """The stimulus of a CSV trace: its own stimulus column, or the ``stimulus=`` file's."""
    if path is None:
        return table_samples(table, time_column, kind)
    column = stimulus_column(table.names, table.source, None)
    if column is not None:
        raise TraceError(
            f"{table.source}: has the stimulus column {column!r} and stimulus={str(path)!r} was "
            "given too; expected one of them"
        )
    return read_stimulus(path, kind)


def stimulus_cutoff(cutoff: float | None, native: float, rate: float) -> tuple:
    """``(cutoff, anti_alias)``: the angle's cut-off, lowered to 0.4 x the trace's rate when the
    stimulus is sampled faster than the trace (the readers' anti-alias rule)."""
    if native > rate * (1 + 1e-9) and (cutoff is None or cutoff > 0.4 * rate * (1 + 1e-9)):
        return 0.4 * rate, True
    return cutoff, False


def check_covers(time: np.ndarray, grid: np.ndarray, samples: Samples) -> None:
    """Refuse a stimulus whose time span does not cover the trace's."""
    slack = COVER_TOLERANCE * (time[-1] - time[0])
    if time[0] - slack <= grid[0] and grid[-1] <= time[-1] + slack:
        return
    raise TraceError(
        f"{samples.where.source}: column {samples.time_column!r} spans {time[0]:.6g} to "
        f"{time[-1]:.6g} s, the trace {grid[0]:.6g} to {grid[-1]:.6g} s; expected a stimulus "
        "that covers the whole trace (time on the trace's clock)"
    )


def check_varies(record: StimulusRecord, time: np.ndarray, source: str) -> None:
    """Refuse a stimulus that is constant over the trace: no perturbation."""
    values = record.values
    if np.ptp(values) > 1e-12 * np.abs(values).max():
        return
    raise TraceError(
        f"{source}: column {record.column!r} is constant ({values[0]:.6g} {record.unit}) from "
        f"t = {time[0]:.6g} to {time[-1]:.6g} s: no perturbation; expected a varying stimulus "
        "(leave it out to read the trace as unperturbed)"
    )


def treatment(cutoff: float | None, anti_alias: bool) -> str:
    """What was done to the stimulus, in words (``metadata["stimulus"]["treatment"]``)."""
    why = " (anti-alias: sampled faster than the trace)" if anti_alias else " (the angle's filter)"
    low = (
        "unfiltered (as the angle)"
        if cutoff is None
        else f"low-pass {cutoff:.4g} Hz, Butterworth order {preprocess.LOWPASS_ORDER}, zero-phase "
        f"(sosfiltfilt){why}"
    )
    return f"{low}; linear interpolation onto the trace's time grid; not detrended"


def condition(samples: Samples, trace: Trace, max_gap_s: float) -> tuple:
    """``(values, info)``: the stimulus on the trace's time grid, and what was done to it."""
    time, values, irregular = preprocess.uniform_grid(
        samples.time, samples.values, samples.where, samples.time_column, max_gap_s
    )
    native = (len(time) - 1) / (time[-1] - time[0])
    cutoff, anti_alias = stimulus_cutoff(trace.metadata["lowpass_hz"], native, trace.sample_rate)
    with np.errstate(all="ignore"):
        values = preprocess.lowpass(values, native, cutoff, samples.where.source)
    check_covers(time, trace.time_s, samples)
    values = preprocess.interpolate(np.clip(trace.time_s, time[0], time[-1]), time, values)
    info = {
        "kind": samples.kind,
        "column": samples.column,
        "unit_in_file": STIMULUS_COLUMNS[samples.column][1],
        "source": samples.where.source,
        "native_sample_rate_hz": float(native),
        "irregular_time_interpolated": bool(irregular),
        "lowpass_hz": None if cutoff is None else float(cutoff),
        "anti_alias": anti_alias,
        "detrend": None,
        "treatment": treatment(cutoff, anti_alias),
    }
    return np.ascontiguousarray(values, dtype=float), info


def attach(trace: Trace, samples: Samples | None, max_gap_s: float) -> Trace:
    """The trace with its stimulus (and ``metadata["stimulus"]``); unchanged when there is none."""
    if samples is None:
        return trace
    values, info = condition(samples, trace, max_gap_s)
    record = StimulusRecord(samples.kind, values, samples.column)
    check_varies(record, trace.time_s, samples.where.source)
    metadata = {**trace.metadata, "stimulus": info}
    return dataclasses.replace(trace, metadata=metadata, stimulus=record)
