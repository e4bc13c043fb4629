"""Angle tables: a ``time_s`` column, exactly one of ``angle_rad`` / ``angle_deg``, and at most
one stimulus column (:mod:`.stimulus_columns`)."""

from __future__ import annotations

import os
import pathlib
import tempfile

import numpy as np

from . import preprocess, stimulus_columns
from .preprocess import MAX_ABS_ANGLE_RAD
from .table import TraceError, read_table, shown
from .trace import Trace

ANGLE_COLUMNS = ("angle_rad", "angle_deg")


@preprocess.records_warnings
def read_csv_trace(
    path,
    *,
    time_column: str = "time_s",
    height_m: float | None = None,
    mass_kg: float | None = None,
    sample_rate: float | None = None,
    lowpass_hz: float | None = None,
    detrend: str | None = None,
    max_gap_s: float = 0.0,
    max_abs_angle_rad: float = MAX_ABS_ANGLE_RAD,
    stimulus=None,
    stimulus_kind: str | None = None,
) -> Trace:
    """Read a table with ``time_s`` and an explicit ``angle_rad`` or ``angle_deg`` column.

    Delimiter: comma, tab or semicolon (from the header); ``#`` lines are skipped; other columns
    are ignored. Units are never guessed: the column name states them, and an ``angle_rad``
    value beyond ``max_abs_angle_rad`` (0.5 rad = 28.6 deg) raises ``TraceError`` as "labelled
    radians but looks like degrees".

    Defaults (the trace is taken as the user made it): ``sample_rate=None`` keeps the file's
    rate (a uniform grid at the median step if the time stamps are irregular by more than 1 %),
    ``lowpass_hz=None`` (no filter), ``detrend=None``, ``max_gap_s=0`` (any NaN is an error).
    ``height_m`` and ``mass_kg`` are only recorded in ``metadata``.

    Stimulus: one of the columns ``torque_Nm``, ``surface_tilt_rad|deg``, ``visual_tilt_rad|deg``
    (``stimulus_kind`` picks a kind), or a separate file ``stimulus=PATH`` (``time_s`` and one
    such column), becomes ``Trace.stimulus`` (docs/io.md, "Stimulus columns").
    """
    table = read_table(path)
    present = [c for c in ANGLE_COLUMNS if c in table.names]
    if len(present) != 1:
        found = "both" if present else "neither"
        hint = " (units are never guessed: rename it)" if "angle" in table.names else ""
        raise TraceError(
            f"{table.source}: needs exactly one of the columns {list(ANGLE_COLUMNS)}, found "
            f"{found}{hint}; the header has {shown(list(table.names))}"
        )
    column = present[0]
    time, raw = table.require([time_column, column]).T
    preprocess.check_time(time, table.where, time_column)
    raw = preprocess.bridge_gaps(time, raw[:, None], [column], table.where, max_gap_s)[:, 0]
    if column == "angle_rad":
        preprocess.check_angle(
            raw,
            table.where,
            f"column {column!r}",
            max_abs_angle_rad,
            "the column is labelled radians but looks like degrees: rename it angle_deg",
        )
        angle = raw
    else:
        angle = np.radians(raw)
        preprocess.check_angle(
            angle,
            table.where,
            f"column {column!r}",
            max_abs_angle_rad,
            "not quiet standing sway (is the column in degrees?)",
        )
    time, angle, info = preprocess.condition(
        time,
        angle,
        table.where,
        sample_rate=sample_rate,
        lowpass_hz=lowpass_hz,
        detrend_mode=detrend,
        max_gap_s=max_gap_s,
        column=time_column,
    )
    metadata = {
        "format": "csv",
        "angle_column": column,
        "height_m": height_m,
        "mass_kg": mass_kg,
        **info,
    }
    trace = preprocess.finish(time, angle, table.source, metadata, max_abs_angle_rad)
    samples = stimulus_columns.csv_samples(table, time_column, stimulus, stimulus_kind)
    return stimulus_columns.attach(trace, samples, max_gap_s)


def write_csv_trace(trace: Trace, path, *, overwrite: bool = False) -> pathlib.Path:
    """Write ``time_s,angle_rad`` (17 significant digits) atomically, and the stimulus as its SI
    column (``torque_Nm``, ``surface_tilt_rad`` or ``visual_tilt_rad``); refuses to overwrite."""
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    columns, names = [trace.time_s, trace.angle_rad], ["time_s", "angle_rad"]
    if trace.stimulus is not None:
        columns.append(trace.stimulus.values)
        names.append(stimulus_columns.WRITTEN_COLUMNS[trace.stimulus.kind])
    table = np.column_stack(columns)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as stream:
            np.savetxt(
                stream, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g"
            )
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
    return path
