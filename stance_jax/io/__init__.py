"""Readers for recorded sway traces: CSV, motion-capture markers, force plates, C3D.

Every reader returns a :class:`Trace` (uniformly sampled sagittal angle in radians) or raises
:class:`TraceError` (a ``ValueError``) naming the file, column and line. See ``docs/io.md``.
"""

from .c3d import read_c3d
from .csv_trace import read_csv_trace, write_csv_trace
from .forceplate import read_forceplate, zero_point_com
from .mocap import read_mocap, sagittal_angle
from .preprocess import MAX_ABS_ANGLE_RAD, MIN_SAMPLES
from .read import FORMATS, infer_format, read_trace
from .table import TraceError
from .trace import Trace

__all__ = ["FORMATS", "MAX_ABS_ANGLE_RAD", "MIN_SAMPLES", "Trace", "TraceError", "infer_format",
           "read_c3d", "read_csv_trace", "read_forceplate", "read_mocap", "read_trace",
           "sagittal_angle", "write_csv_trace", "zero_point_com"]
