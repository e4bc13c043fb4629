"""C3D files through ezc3d: an analog angle channel, or centre-of-mass and ankle markers."""

from __future__ import annotations

import pathlib
import struct

import numpy as np

from . import preprocess, stimulus_columns
from .mocap import marker_angle
from .preprocess import MAX_ABS_ANGLE_RAD
from .table import QUOTE_LIMIT, TraceError, Where, shown
from .trace import Trace

ANGLE_CHANNELS = {"angle_rad": 1.0, "angle_deg": np.pi / 180}
UNIT_WORDS = {
    "rad": 1.0,
    "radian": 1.0,
    "radians": 1.0,
    "deg": np.pi / 180,
    "degree": np.pi / 180,
    "degrees": np.pi / 180,
}
AXES = {"X": 0, "Y": 1, "Z": 2}


def _value(group: dict, name: str, default):
    entry = group.get(name)
    value = default if entry is None else entry["value"]
    return default if value is None or len(value) == 0 else value


def frame_count(path: pathlib.Path) -> tuple[int, int] | None:
    """(frames the header promises, whole frames the file's bytes hold), from the 512-byte header
    (words 2-5 and 7-9: points, analog samples per frame, first and last frame, scale, data block),
    in the byte order of the processor the parameter section names; None when the header cannot
    say. A header saturated at 65535 frames promises a lower bound."""
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(512 * 256)
    if len(head) < 512 or head[1] != 0x50 or head[0] < 2 or len(head) < 512 * (head[0] - 1) + 4:
        return None
    processor = head[512 * (head[0] - 1) + 3]  # 84 Intel, 85 DEC, 86 MIPS
    order = ">" if processor == 86 else "<"
    points, analogs, first, last = struct.unpack(order + "4H", head[2:10])
    data_block = struct.unpack(order + "H", head[16:18])[0]
    negative_scale = head[{86: 12, 85: 13}.get(processor, 15)] & 0x80  # the sign bit of the float
    frame_bytes = (4 * points + analogs) * (4 if negative_scale else 2)
    if last < first or frame_bytes == 0 or data_block < 2:
        return None
    return last - first + 1, max(size - 512 * (data_block - 1), 0) // frame_bytes


def _load(path: pathlib.Path):
    """The ezc3d object, after checking that the file holds every frame its header promises
    (ezc3d reads a truncated file as far as it goes)."""
    import ezc3d

    if not path.is_file():
        raise TraceError(f"{path}: no such file")
    count = frame_count(path)
    if count is not None and count[1] < count[0]:
        raise TraceError(
            f"{path}: truncated C3D file: its header promises {count[0]} frames, its "
            f"{path.stat().st_size} bytes hold {count[1]}"
        )
    try:
        return ezc3d.c3d(str(path))
    except (OSError, RuntimeError, ValueError, IndexError) as error:
        raise TraceError(f"{path}: not a readable C3D file ({str(error)[:QUOTE_LIMIT]})") from None


def _analog(c3d, source: str, channel: str | None, unit: str | None):
    """(time, angle_rad, label) of the analog channel, or None when there is none to use."""
    group = c3d["parameters"]["ANALOG"]
    labels = [str(s).strip() for s in _value(group, "LABELS", [])]
    if channel is None:
        channel = next((s for s in labels if s in ANGLE_CHANNELS), None)
        if channel is None:
            return None
    if channel not in labels:
        raise TraceError(
            f"{source}: no analog channel {shown(channel)}; the file has {shown(labels)}"
        )
    k = labels.index(channel)
    units = [str(s).strip().lower() for s in _value(group, "UNITS", [])]
    if channel in ANGLE_CHANNELS and unit is None:
        scale = ANGLE_CHANNELS[channel]
    else:
        word = unit or (units[k] if k < len(units) else "")
        if word.lower() not in UNIT_WORDS:
            raise TraceError(
                f"{source}: analog channel {shown(channel)} has unit {shown(word)}; name it "
                "angle_rad or angle_deg, or pass angle_unit='rad'|'deg' (units are never guessed)"
            )
        scale = UNIT_WORDS[word.lower()]
    rate = float(_value(group, "RATE", [0.0])[0])
    values = np.asarray(c3d["data"]["analogs"], dtype=float)[0, k] * scale
    first = int(c3d["header"]["points"]["first_frame"])
    ratio = rate / float(c3d["header"]["points"]["frame_rate"] or rate or 1.0)
    time = (
        (first * ratio + np.arange(values.size)) / rate
        if rate > 0
        else np.full(values.size, np.nan)
    )
    return time, values, channel


@preprocess.records_warnings
def read_c3d(
    path,
    *,
    com_marker: str = "COG",
    ankle_markers: tuple[str, ...] = ("R.Ankle", "L.Ankle"),
    forward_axis: str = "X",
    vertical_axis: str = "Z",
    angle_channel: str | None = None,
    angle_unit: str | None = None,
    use: str = "auto",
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
    """Read a C3D file (ezc3d) as the sagittal sway angle.

    ``use="auto"``: an analog channel labelled ``angle_rad`` or ``angle_deg`` (or named by
    ``angle_channel``, whose unit comes from ``angle_unit`` or the ANALOG:UNITS parameter,
    'rad' or 'deg') if present, else markers. Markers: the points labelled ``com_marker`` and
    ``ankle_markers`` (default ``COG``, ``R.Ankle``, ``L.Ankle``), the angle
    ``atan2(com_fwd - ankle_fwd, com_up - ankle_up)`` with the C3D lab-frame convention
    ``forward_axis="X"``, ``vertical_axis="Z"`` and length unit from POINT:UNITS ('mm' when absent);
    points with a negative residual (invalid in C3D) count as missing. Time is
    ``(first_frame + k) / rate``.

    Defaults: ``sample_rate=None`` (the file's rate), ``lowpass_hz=10`` (4th-order zero-phase
    Butterworth on the angle), ``detrend=None``, ``max_gap_s=0`` (any missing point is an error).

    Stimulus: ``stimulus=PATH``, a separate file with ``time_s`` (the trace's clock) and one of
    ``torque_Nm``, ``surface_tilt_rad|deg``, ``visual_tilt_rad|deg`` (``stimulus_kind`` picks a
    kind), becomes ``Trace.stimulus`` on the trace's grid (docs/io.md, "Stimulus columns").
    """
    if use not in ("auto", "markers", "analog"):
        raise ValueError(f"use must be 'auto', 'markers' or 'analog', got {use!r}")
    if (
        not {forward_axis.upper(), vertical_axis.upper()} <= set(AXES)
        or forward_axis.upper() == vertical_axis.upper()
    ):
        raise ValueError(
            f"forward_axis and vertical_axis must be two of X, Y, Z; "
            f"got {forward_axis!r}, {vertical_axis!r}"
        )
    path = pathlib.Path(path)
    source = str(path)
    c3d = _load(path)
    analog = None if use == "markers" else _analog(c3d, source, angle_channel, angle_unit)
    if analog is None and use == "analog":
        raise TraceError(
            f"{source}: no analog channel labelled {list(ANGLE_CHANNELS)}; pass angle_channel"
        )
    if analog is not None:
        time, angle, label = analog
        where = Where(source, np.arange(1, time.size + 1), "analog sample")
        names = [label]
    else:
        group = c3d["parameters"]["POINT"]
        labels = [str(s).strip() for s in _value(group, "LABELS", [])]
        markers = (com_marker, *ankle_markers)
        missing = [m for m in markers if m not in labels]
        if missing:
            raise TraceError(
                f"{source}: no point(s) {missing} (and no analog angle_rad/angle_deg channel); "
                f"the points are {shown(labels)}"
            )
        unit = str(_value(group, "UNITS", ["mm"])[0]).strip().lower()
        if unit not in ("m", "cm", "mm"):
            raise TraceError(f"{source}: POINT:UNITS is {shown(unit)}; expected 'm', 'cm' or 'mm'")
        axes = [AXES[forward_axis.upper()], AXES[vertical_axis.upper()]]
        index = [labels.index(m) for m in markers]
        points = np.asarray(c3d["data"]["points"], dtype=float)[
            np.ix_(axes, index)
        ]  # (2, markers, n)
        residual = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)[0][index]
        points = np.where(residual[None] < 0, np.nan, points).transpose(2, 1, 0)  # (n, markers, 2)
        rate = float(c3d["header"]["points"]["frame_rate"])
        first = int(c3d["header"]["points"]["first_frame"])
        time = (
            (first + np.arange(points.shape[0])) / rate
            if rate > 0
            else np.full(points.shape[0], np.nan)
        )
        where = Where(source, first + np.arange(1, points.shape[0] + 1), "frame")
        names = [f"{m}_{a}" for m in markers for a in (forward_axis, vertical_axis)]
        preprocess.check_time(time, where, "POINT:RATE")
        flat = preprocess.bridge_gaps(time, points.reshape(len(time), -1), names, where, max_gap_s)
        points = flat.reshape(points.shape)
        angle, com_height = marker_angle(
            points[:, 0],
            points[:, 1:],
            where,
            length_unit=unit,
            names=(com_marker, "+".join(ankle_markers)),
            limit=max_abs_angle_rad,
        )
    if analog is not None:
        preprocess.check_time(time, where, "ANALOG:RATE")
        angle = preprocess.bridge_gaps(time, angle[:, None], names, where, max_gap_s)[:, 0]
        preprocess.check_angle(
            angle,
            where,
            f"analog channel {shown(names[0])}",
            max_abs_angle_rad,
            "not quiet standing sway (a channel in degrees labelled radians?)",
        )
        com_height = None
    time, angle, info = preprocess.condition(
        time,
        angle,
        where,
        sample_rate=sample_rate,
        lowpass_hz=lowpass_hz,
        detrend_mode=detrend,
        max_gap_s=max_gap_s,
        column="time",
    )
    metadata = {
        "format": "c3d",
        "from": "analog" if analog is not None else "markers",
        "columns": names,
        "com_height_m": com_height,
        "height_m": height_m,
        "mass_kg": mass_kg,
        **info,
    }
    trace = preprocess.finish(time, angle, source, metadata, max_abs_angle_rad)
    samples = stimulus_columns.file_samples(stimulus, stimulus_kind, source)
    return stimulus_columns.attach(trace, samples, max_gap_s)
