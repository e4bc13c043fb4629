"""Checks and conditioning shared by every reader: time checks, gap bridging, a uniform grid,
zero-phase low-pass filtering, resampling and detrending.

Order (every reader): check time -> bridge short NaN gaps (only up to ``max_gap_s``) ->
uniform grid at the file's own (median) rate -> low-pass (4th-order Butterworth, forward and
backward: ``scipy.signal.sosfiltfilt``) -> resample to ``sample_rate`` by linear interpolation
(with an anti-alias cut-off of 0.4 x the new rate when downsampling) -> detrend -> final checks.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.signal

from .table import TraceError, Where
from .trace import Trace

MIN_SAMPLES = 32
"""Fewest samples a trace may have (before and after conditioning)."""
MAX_ABS_ANGLE_RAD = 0.5
"""Default plausibility limit: no standing body sways 0.5 rad (28.6 deg) about the ankles, so a
larger value in an ``angle_rad`` column means it holds degrees (or the axes are wrong)."""
LOWPASS_ORDER = 4
UNIFORM_TOLERANCE = 0.01
"""Steps within 1 % of the median step count as uniform sampling (jittery time stamps)."""
MAX_STEP = 2.5
"""A time step longer than 2.5 median steps (and than ``max_gap_s``) is a gap: an error."""
DETRENDS = (None, "none", "constant", "linear")


def check_time(time: np.ndarray, where: Where, column: str) -> None:
    """Finite, strictly increasing, at least ``MIN_SAMPLES`` samples."""
    if len(time) < MIN_SAMPLES:
        raise TraceError(f"{where.source}: {len(time)} samples; at least {MIN_SAMPLES} are needed")
    bad = np.flatnonzero(~np.isfinite(time))
    if bad.size:
        raise TraceError(f"{where.source}: column {column!r}, {where.at(bad[0])}: time is not a finite number")
    step = np.diff(time)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        what = "repeats" if step[bad[0]] == 0 else "goes backwards"
        raise TraceError(f"{where.source}: column {column!r}, {where.at(i)}: time {what} "
                         f"({float(time[i - 1])!r} then {float(time[i])!r} s); time must increase strictly")


def bridge_gaps(time: np.ndarray, values: np.ndarray, names, where: Where, max_gap_s: float) -> np.ndarray:
    """Replace non-finite values (NaN, inf, empty fields) by linear interpolation where the gap
    between the finite neighbours is at most ``max_gap_s`` (with a warning); else raise."""
    values = np.array(values, dtype=float)
    bad = ~np.isfinite(values)
    for k in np.flatnonzero(bad.any(axis=0)):
        rows = np.flatnonzero(bad[:, k])
        good = np.flatnonzero(~bad[:, k])
        starts = rows[np.r_[True, np.diff(rows) > 1]]
        ends = rows[np.r_[np.diff(rows) > 1, True]]
        edge = (starts == 0) | (ends == len(time) - 1)
        # each gap's span, measured between its finite neighbours
        spans = time[np.minimum(ends + 1, len(time) - 1)] - time[np.maximum(starts - 1, 0)]
        worst = int(np.argmax(edge)) if edge.any() else int(np.argmax(spans))
        if edge.any() or spans[worst] > max_gap_s:
            extent = ("a gap at the start or end of the recording, which cannot be bridged" if edge.any() else
                      f"a gap of {spans[worst]:.3g} s (pass max_gap_s >= {spans[worst]:.3g} to bridge "
                      "gaps by linear interpolation)")
            raise TraceError(f"{where.source}: column {names[k]!r} has {rows.size} missing or non-finite "
                             f"value(s); {where.at(starts[worst])}: {extent}")
        values[rows, k] = np.interp(time[rows], time[good], values[good, k])
        warnings.warn(f"{where.source}: column {names[k]!r}: bridged {rows.size} missing value(s) "
                      f"(first at {where.at(rows[0])}) by linear interpolation", stacklevel=3)
    return values


def check_angle(angle: np.ndarray, where: Where, what: str, limit: float, hint: str) -> None:
    """Raise if |angle| exceeds the plausibility limit anywhere; name the first such row."""
    bad = np.flatnonzero(~(np.abs(angle) <= limit))
    if bad.size:
        i = bad[0]
        raise TraceError(f"{where.source}: {what}, {where.at(i)}: angle {angle[i]:.4g} rad "
                         f"({np.degrees(angle[i]):.4g} deg) exceeds the plausible sway limit "
                         f"{limit} rad ({np.degrees(limit):.3g} deg); {hint}")


def interpolate(new_time: np.ndarray, time: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (n,) or (n, k) ``values`` at ``new_time`` (inside the range)."""
    i = np.clip(np.searchsorted(time, new_time, side="right") - 1, 0, len(time) - 2)
    w = (new_time - time[i]) / (time[i + 1] - time[i])
    w = w.reshape(w.shape + (1,) * (values.ndim - 1))
    return values[i] * (1 - w) + values[i + 1] * w


def uniform_grid(time: np.ndarray, values: np.ndarray, where: Where, column: str, max_gap_s: float):
    """(time, values, resampled) on a uniform grid at the median step of the file.

    Steps within ``UNIFORM_TOLERANCE`` of the median are taken as uniform (time stamps are
    replaced by the exact grid); otherwise the values are linearly interpolated. Steps longer
    than ``MAX_STEP`` median steps and longer than ``max_gap_s`` are gaps and raise."""
    step = np.diff(time)
    median = float(np.median(step))
    gaps = np.flatnonzero((step > MAX_STEP * median) & (step > max_gap_s))
    if gaps.size:
        i = gaps[0]
        raise TraceError(f"{where.source}: column {column!r}: time jumps from {float(time[i])!r} to "
                         f"{float(time[i + 1])!r} s between {where.at(i)} and {where.at(i + 1)} "
                         f"(median step {median:.4g} s); pass max_gap_s >= {step[i]:.3g} to interpolate across it")
    if np.all(np.abs(step - median) <= UNIFORM_TOLERANCE * median):
        grid = time[0] + np.arange(len(time)) * ((time[-1] - time[0]) / (len(time) - 1))
        return grid, values, False
    count = int(np.floor((time[-1] - time[0]) / median + 1e-9)) + 1
    grid = time[0] + np.arange(count) * median
    return grid, interpolate(grid, time, values), True


def lowpass(values: np.ndarray, rate: float, cutoff_hz: float | None, source: str) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass along axis 0 (``sosfiltfilt``); None: no filter."""
    if cutoff_hz is None:
        return values
    if not cutoff_hz > 0:
        raise ValueError(f"lowpass_hz must be positive or None, got {cutoff_hz!r}")
    if cutoff_hz >= 0.5 * rate:
        raise TraceError(f"{source}: lowpass_hz={cutoff_hz:.4g} is not below the Nyquist frequency "
                         f"{0.5 * rate:.4g} Hz of the {rate:.4g} Hz recording; pass a lower lowpass_hz or None")
    sos = scipy.signal.butter(LOWPASS_ORDER, cutoff_hz, fs=rate, output="sos")
    return scipy.signal.sosfiltfilt(sos, values, axis=0)


def resample(time: np.ndarray, values: np.ndarray, rate: float):
    """Linear interpolation onto ``time[0] + k / rate`` within the recording."""
    count = int(np.floor((time[-1] - time[0]) * rate + 1e-9)) + 1
    grid = time[0] + np.arange(count) / rate
    return grid, interpolate(grid, time, values)


def detrend(values: np.ndarray, mode: str | None) -> np.ndarray:
    """None/"none": unchanged; "constant": minus the mean; "linear": minus the least-squares line."""
    if mode not in DETRENDS:
        raise ValueError(f"detrend must be one of {DETRENDS}, got {mode!r}")
    if mode in (None, "none"):
        return values
    return scipy.signal.detrend(values, axis=0, type=mode)


def condition(time, values, where: Where, *, sample_rate, lowpass_hz, detrend_mode, max_gap_s,
              column: str, before_resample=None):
    """Uniform grid -> low-pass -> (``before_resample`` hook) -> resample -> detrend.

    Returns ``(time, values, info)``; ``info`` records what was done (for ``Trace.metadata``).
    ``before_resample(time, values) -> (time, values, extra_info)`` lets the force-plate reader
    integrate on the filtered native grid."""
    if sample_rate is not None and not sample_rate > 0:
        raise ValueError(f"sample_rate must be positive or None, got {sample_rate!r}")
    time, values, irregular = uniform_grid(time, values, where, column, max_gap_s)
    native = (len(time) - 1) / (time[-1] - time[0])
    cutoff = lowpass_hz
    anti_alias = sample_rate is not None and sample_rate < native * (1 - 1e-9) and (
        cutoff is None or cutoff > 0.4 * sample_rate)
    if anti_alias:
        cutoff = 0.4 * sample_rate
    with np.errstate(all="ignore"):
        values = lowpass(values, native, cutoff, where.source)
    info = {"native_sample_rate_hz": float(native), "irregular_time_interpolated": bool(irregular),
            "lowpass_hz": None if cutoff is None else float(cutoff), "lowpass": (
                None if cutoff is None else f"Butterworth order {LOWPASS_ORDER}, zero-phase (sosfiltfilt)"),
            "anti_alias": bool(anti_alias)}
    if before_resample is not None:
        time, values, extra = before_resample(time, values)
        info.update(extra)
    resampled = sample_rate is not None and abs(sample_rate - native) > 1e-9 * native
    if resampled:
        time, values = resample(time, values, sample_rate)
    info["resampled"] = bool(resampled)
    info["detrend"] = None if detrend_mode in (None, "none") else detrend_mode
    return time, detrend(values, detrend_mode), info


def finish(time, angle, source: str, metadata: dict, limit: float) -> Trace:
    """The Trace, after the checks every reader's output must pass."""
    time = np.ascontiguousarray(time, dtype=float)
    angle = np.ascontiguousarray(angle, dtype=float)
    if len(time) < MIN_SAMPLES:
        raise TraceError(f"{source}: only {len(time)} samples remain after conditioning "
                         f"({metadata.get('format')}); at least {MIN_SAMPLES} are needed")
    bad = np.flatnonzero(~np.isfinite(angle))
    if bad.size or not np.all(np.isfinite(time)):
        raise TraceError(f"{source}: the computed angle is not finite at {bad.size} sample(s), first at "
                         f"t = {time[bad[0]] if bad.size else float('nan'):.4g} s (values too large?)")
    if not np.all(np.abs(angle) <= limit):
        i = int(np.argmax(np.abs(angle)))
        raise TraceError(f"{source}: the computed angle reaches {angle[i]:.4g} rad at t = {time[i]:.4g} s, "
                         f"beyond the plausible sway limit {limit} rad")
    metadata = dict(metadata, sample_rate_hz=float((len(time) - 1) / (time[-1] - time[0])),
                    samples=int(len(time)))
    return Trace(time, angle, source, metadata)
