"""``read_trace``: one entry point for every format, inferring the format when not given."""

from __future__ import annotations

import pathlib
import re

from .c3d import read_c3d
from .csv_trace import ANGLE_COLUMNS, read_csv_trace
from .forceplate import read_forceplate
from .mocap import read_mocap
from .table import TraceError, header_names, shown
from .trace import Trace

READERS = {
    "csv": read_csv_trace,
    "mocap": read_mocap,
    "forceplate": read_forceplate,
    "c3d": read_c3d,
}
FORMATS = tuple(READERS)
_FORMAT_DEFAULT = object()


def _matches(names: tuple[str, ...]) -> list[str]:
    """Formats whose required columns a header has."""
    found = []
    if "time_s" in names and any(c in names for c in ANGLE_COLUMNS):
        found.append("csv")
    if any(re.fullmatch(r".+_X", n) for n in names) and any("ankle" in n.lower() for n in names):
        found.append("mocap")
    if any(n.endswith("Fap (N)") for n in names) and any(n.endswith("Fvert (N)") for n in names):
        found.append("forceplate")
    return found


def infer_format(path) -> str:
    """``c3d`` for a ``.c3d`` file;
    for text tables the format whose columns the header has; ``TraceError`` when none or several."""
    path = pathlib.Path(path)
    if path.suffix.lower() == ".c3d":
        return "c3d"
    names = header_names(path)
    found = _matches(names)
    if len(found) == 1:
        return found[0]
    what = "matches several formats " + str(found) if found else "matches no format"
    raise TraceError(
        f"{path}: the header {shown(list(names))} {what}; pass format= one of {list(FORMATS)} "
        "(csv: time_s + angle_rad|angle_deg; mocap: <marker>_X/_Y columns with ankles; "
        "forceplate: '<plate> Fap (N)', '<plate> Fvert (N)', '<plate> CPap (m)')"
    )


def read_trace(
    path,
    format: str | None = None,
    *,
    height_m: float | None = None,
    mass_kg: float | None = None,
    sample_rate: float | None = None,
    lowpass_hz=_FORMAT_DEFAULT,
    detrend=_FORMAT_DEFAULT,
    stimulus=None,
    stimulus_kind: str | None = None,
    **options,
) -> Trace:
    """Read a sway recording as a :class:`Trace` with the reader of ``format``
    (``"csv"``, ``"mocap"``, ``"forceplate"``, ``"c3d"``; inferred by :func:`infer_format` when
    None).

    ``lowpass_hz`` and ``detrend`` default to the reader's own defaults (csv: no filter;
    mocap, forceplate, c3d: 10 Hz; detrend None everywhere); ``sample_rate=None`` keeps the
    file's rate. ``stimulus=PATH`` (a ``time_s`` column and one stimulus column) and
    ``stimulus_kind`` give the trace its ``stimulus``; a CSV trace may carry its own stimulus
    column instead (docs/io.md, "Stimulus columns"). Other keyword options go to the reader
    (e.g. ``max_gap_s``, ``ankle_ap_m``)."""
    if format is None:
        format = infer_format(path)
    if format not in READERS:
        raise ValueError(f"format must be one of {list(FORMATS)} or None, got {format!r}")
    if lowpass_hz is not _FORMAT_DEFAULT:
        options["lowpass_hz"] = lowpass_hz
    if detrend is not _FORMAT_DEFAULT:
        options["detrend"] = detrend
    return READERS[format](
        path,
        height_m=height_m,
        mass_kg=mass_kg,
        sample_rate=sample_rate,
        stimulus=stimulus,
        stimulus_kind=stimulus_kind,
        **options,
    )
