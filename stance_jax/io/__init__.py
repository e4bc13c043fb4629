"""Readers for recorded sway traces: CSV, motion-capture markers, force plates, C3D.

Every reader returns a :class:`Trace` (uniformly sampled sagittal angle in radians, with its
:class:`StimulusRecord` when the recording has a known stimulus) or raises
:class:`TraceError` (a ``ValueError``) naming the file, column and line. See ``docs/io.md``.

Its names are imported on first use (as in ``stance_jax``): a command that reads no trace does not
pay for the readers' imports (what ``scipy.signal`` costs a warm start: docs/benchmarks.md,
"Start-up").
"""

import importlib
from typing import TYPE_CHECKING

_PUBLIC = {
    "read_c3d": "c3d",
    "read_csv_trace": "csv_trace",
    "write_csv_trace": "csv_trace",
    "read_forceplate": "forceplate",
    "zero_point_com": "forceplate",
    "read_mocap": "mocap",
    "sagittal_angle": "mocap",
    "MAX_ABS_ANGLE_RAD": "preprocess",
    "MIN_SAMPLES": "preprocess",
    "FORMATS": "read",
    "infer_format": "read",
    "read_trace": "read",
    "STIMULUS_COLUMNS": "stimulus_columns",
    "read_stimulus": "stimulus_columns",
    "TraceError": "table",
    "STIMULUS_KINDS": "trace",
    "StimulusRecord": "trace",
    "Trace": "trace",
}
__all__ = sorted(_PUBLIC)

if TYPE_CHECKING:
    from .c3d import read_c3d as read_c3d
    from .csv_trace import read_csv_trace as read_csv_trace
    from .csv_trace import write_csv_trace as write_csv_trace
    from .forceplate import read_forceplate as read_forceplate
    from .forceplate import zero_point_com as zero_point_com
    from .mocap import read_mocap as read_mocap
    from .mocap import sagittal_angle as sagittal_angle
    from .preprocess import MAX_ABS_ANGLE_RAD as MAX_ABS_ANGLE_RAD
    from .preprocess import MIN_SAMPLES as MIN_SAMPLES
    from .read import FORMATS as FORMATS
    from .read import infer_format as infer_format
    from .read import read_trace as read_trace
    from .stimulus_columns import STIMULUS_COLUMNS as STIMULUS_COLUMNS
    from .stimulus_columns import read_stimulus as read_stimulus
    from .table import TraceError as TraceError
    from .trace import STIMULUS_KINDS as STIMULUS_KINDS
    from .trace import StimulusRecord as StimulusRecord
    from .trace import Trace as Trace


def __getattr__(name: str):
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
