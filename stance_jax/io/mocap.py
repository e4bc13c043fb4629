"""Motion-capture marker tables: whole-body centre of mass and ankle joint centres."""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

from . import preprocess, stimulus_columns
from .preprocess import MAX_ABS_ANGLE_RAD
from .table import TraceError, Where, read_table
from .trace import Trace

LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
COM_HEIGHT_RANGE_M = (0.3, 1.5)
"""Plausible height of a standing adult's centre of mass above the ankles."""


def sagittal_angle(
    com: Float[np.ndarray, "n 2"], ankles: Float[np.ndarray, "n k 2"]
) -> Float[np.ndarray, "n"]:
    """Sway angle about the ankles, ``atan2(com_fwd - ankle_fwd, com_up - ankle_up)``, with the
    ankle the mean of the ``k`` ankle centres; columns are (forward, vertical)."""
    ankle = ankles.mean(axis=1)
    with np.errstate(all="ignore"):
        return np.arctan2(com[:, 0] - ankle[:, 0], com[:, 1] - ankle[:, 1])


def marker_angle(com, ankles, where: Where, *, names, length_unit: str, limit: float):
    """Angle and mean CoM height above the ankles (m), with the plausibility checks."""
    if length_unit not in LENGTH_UNITS:
        raise ValueError(f"length_unit must be one of {list(LENGTH_UNITS)}, got {length_unit!r}")
    with np.errstate(all="ignore"):
        height = float(np.mean(com[:, 1] - ankles.mean(axis=1)[:, 1])) * LENGTH_UNITS[length_unit]
    low, high = COM_HEIGHT_RANGE_M
    if not low <= height <= high:
        raise TraceError(
            f"{where.source}: the centre of mass ({names[0]}) is on average {height:.4g} m above "
            f"the ankles ({names[1]}), not {low}-{high} m as for a standing adult; "
            f"check length_unit={length_unit!r} and the vertical axis"
        )
    angle = sagittal_angle(com, ankles)
    preprocess.check_angle(
        angle,
        where,
        f"angle from {names[0]} and {names[1]}",
        limit,
        "not quiet stance about the ankles: check the forward and vertical axes",
    )
    return angle, height


@preprocess.records_warnings
def read_mocap(
    path,
    *,
    time_column: str = "Time",
    com_marker: str = "COG",
    ankle_markers: tuple[str, ...] = ("R.Ankle", "L.Ankle"),
    forward_axis: str = "X",
    vertical_axis: str = "Y",
    length_unit: str = "m",
    height_m: float | None = None,
    mass_kg: float | None = None,
    sample_rate: float | None = None,
    lowpass_hz: float | None = 10.0,
    detrend: str | None = None,
    max_gap_s: float = 0.0,
    max_abs_angle_rad: float = MAX_ABS_ANGLE_RAD,
    stimulus=None,
    stimulus_kind: str | None = None,
) -> Trace:
    """Read a marker table (columns ``<marker>_<axis>``, e.g. ``COG_X``, ``R.Ankle_Y``) as the
    sagittal sway angle ``atan2(COG_X - ankle_X, COG_Y - ankle_Y)``, ankle = mean of the ankle
    centres (the format of ``shared/data/mocap``: X forward, Y up, metres, time in s).

    Defaults: ``sample_rate=None`` (the file's rate), ``lowpass_hz=10`` (4th-order zero-phase
    Butterworth on the angle; sway lies below 2 Hz), ``detrend=None`` (the mean lean is kept),
    ``max_gap_s=0`` (any missing marker value is an error). ``metadata["com_height_m"]`` is the
    mean CoM height above the ankles (``length_unit`` scales it; the angle does not depend on it).

    Stimulus: ``stimulus=PATH``, a separate file with ``time_s`` (the trace's clock) and one of
    ``torque_Nm``, ``surface_tilt_rad|deg``, ``visual_tilt_rad|deg`` (``stimulus_kind`` picks a
    kind), becomes ``Trace.stimulus`` on the trace's grid (docs/io.md, "Stimulus columns").
    """
    table = read_table(path)
    markers = (com_marker, *ankle_markers)
    names = [f"{m}_{a}" for m in markers for a in (forward_axis, vertical_axis)]
    columns = table.require([time_column, *names])
    time, coordinates = columns[:, 0], columns[:, 1:]
    preprocess.check_time(time, table.where, time_column)
    coordinates = preprocess.bridge_gaps(time, coordinates, names, table.where, max_gap_s)
    points = coordinates.reshape(len(time), len(markers), 2)
    angle, com_height = marker_angle(
        points[:, 0],
        points[:, 1:],
        table.where,
        length_unit=length_unit,
        names=(com_marker, "+".join(ankle_markers)),
        limit=max_abs_angle_rad,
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
        "format": "mocap",
        "columns": names,
        "com_height_m": com_height,
        "height_m": height_m,
        "mass_kg": mass_kg,
        **info,
    }
    trace = preprocess.finish(time, angle, table.source, metadata, max_abs_angle_rad)
    samples = stimulus_columns.file_samples(stimulus, stimulus_kind, table.source)
    return stimulus_columns.attach(trace, samples, max_gap_s)
