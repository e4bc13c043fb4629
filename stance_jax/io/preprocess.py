"""Checks and conditioning shared by every reader: time checks, gap bridging, a uniform grid,
zero-phase low-pass filtering, resampling and detrending.

Order (every reader): check time -> bridge short NaN gaps (only up to ``max_gap_s``) ->
uniform grid at the file's own (median) rate -> low-pass (4th-order Butterworth, forward and
backward: ``scipy.signal.sosfiltfilt``) -> resample to ``sample_rate`` by linear interpolation
(with an anti-alias cut-off of 0.4 x the new rate when downsampling) -> detrend -> final checks.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import scipy.signal

from ..memory import check_memory
from .table import TraceError, Where, shown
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
RATE_RANGE_HZ = (2.0, 10_000.0)
"""Sample rates accepted for a quiet-stance recording. Below 2 Hz the Nyquist frequency is under
the model's ~1 Hz sway mode; above 10 kHz lies beyond the analog rates of force-plate and EMG
amplifiers (typically 1-4 kHz; motion capture 50-500 Hz). Outside, the time unit is wrong."""
TIME_UNITS = {
    "milliseconds": 1e-3,
    "microseconds": 1e-6,
    "nanoseconds": 1e-9,
    "minutes": 60.0,
    "hours": 3600.0,
}
TYPICAL_RATE_HZ = (10.0, 5000.0)
"""The rates a unit hint aims at: a time unit is suggested when it turns the file's rate into one
of these."""
MIN_KEPT_FRACTION = 0.5
"""A reader that would keep less of the recording's duration than this refuses
(``min_kept_fraction``)."""


def check_time(time: np.ndarray, where: Where, column: str) -> None:
    """Finite, strictly increasing, at least ``MIN_SAMPLES`` samples."""
    if len(time) < MIN_SAMPLES:
        raise TraceError(f"{where.source}: {len(time)} samples; at least {MIN_SAMPLES} are needed")
    bad = np.flatnonzero(~np.isfinite(time))
    if bad.size:
        raise TraceError(
            f"{where.source}: column {shown(column)}, {where.at(bad[0])}: time is not a "
            "finite number"
        )
    step = np.diff(time)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        what = "repeats" if step[bad[0]] == 0 else "goes backwards"
        raise TraceError(
            f"{where.source}: column {shown(column)}, {where.at(i)}: time {what} "
            f"({float(time[i - 1])!r} then {float(time[i])!r} s); time must increase strictly"
        )
    check_rate(float(1 / np.median(step)), where.source, column)


def check_rate(rate: float, source: str, column: str) -> None:
    """Refuse a sample rate outside ``RATE_RANGE_HZ``, naming the time unit that would explain
    it."""
    low, high = RATE_RANGE_HZ
    if low <= rate <= high:
        return
    hint = next(
        (
            f"times look like {unit} (that would make it a {rate / scale:.4g} Hz recording); "
            "convert the time column to seconds"
            for unit, scale in TIME_UNITS.items()
            if TYPICAL_RATE_HZ[0] <= rate / scale <= TYPICAL_RATE_HZ[1]
        ),
        "is the time column in seconds?",
    )
    raise TraceError(
        f"{source}: column {shown(column)}: the time stamps imply a sample rate of {rate:.4g} Hz, "
        f"outside the {low:g}-{high:g} Hz of quiet-stance recordings; {hint}"
    )


def bridge_gaps(
    time: np.ndarray, values: np.ndarray, names, where: Where, max_gap_s: float
) -> np.ndarray:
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
            extent = (
                "a gap at the start or end of the recording, which cannot be bridged"
                if edge.any()
                else f"a gap of {spans[worst]:.3g} s (pass max_gap_s >= {spans[worst]:.3g} to "
                "bridge gaps by linear interpolation)"
            )
            raise TraceError(
                f"{where.source}: column {shown(names[k])} has {rows.size} missing or non-finite "
                f"value(s); {where.at(starts[worst])}: {extent}"
            )
        values[rows, k] = np.interp(time[rows], time[good], values[good, k])
        warnings.warn(
            f"{where.source}: column {shown(names[k])}: bridged {rows.size} missing value(s) "
            f"(first at {where.at(rows[0])}) by linear interpolation",
            stacklevel=3,
        )
    return values


def check_angle(angle: np.ndarray, where: Where, what: str, limit: float, hint: str) -> None:
    """Raise if |angle| exceeds the plausibility limit anywhere; name the first such row."""
    bad = np.flatnonzero(~(np.abs(angle) <= limit))
    if bad.size:
        i = bad[0]
        raise TraceError(
            f"{where.source}: {what}, {where.at(i)}: angle {angle[i]:.4g} rad "
            f"({np.degrees(angle[i]):.4g} deg) exceeds the plausible sway limit "
            f"{limit} rad ({np.degrees(limit):.3g} deg); {hint}"
        )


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
        raise TraceError(
            f"{where.source}: column {shown(column)}: time jumps from {float(time[i])!r} to "
            f"{float(time[i + 1])!r} s between {where.at(i)} and {where.at(i + 1)} "
            f"(median step {median:.4g} s); pass max_gap_s >= {step[i]:.3g} to interpolate "
            "across it"
        )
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
        raise TraceError(
            f"{source}: lowpass_hz={cutoff_hz:.4g} is not below the Nyquist frequency "
            f"{0.5 * rate:.4g} Hz of the {rate:.4g} Hz recording; pass a lower lowpass_hz or None"
        )
    sos = scipy.signal.butter(LOWPASS_ORDER, cutoff_hz, fs=rate, output="sos")
    return scipy.signal.sosfiltfilt(sos, values, axis=0)


def resample(time: np.ndarray, values: np.ndarray, rate: float):
    """Linear interpolation onto ``time[0] + k / rate`` within the recording (refused with
    :class:`~stance_jax.memory.MemoryLimitError` if the resampled trace could not fit in memory)."""
    count = np.floor((time[-1] - time[0]) * rate + 1e-9) + 1
    columns = values.size // len(time)
    check_memory(f"resampling to {rate:g} Hz ({count:.3g} samples)", 2 * 8 * count * (1 + columns))
    count = int(count)
    grid = time[0] + np.arange(count) / rate
    return grid, interpolate(grid, time, values)


def detrend(values: np.ndarray, mode: str | None) -> np.ndarray:
    """None/"none": unchanged; "constant": minus the mean; "linear": minus the least-squares
    line."""
    if mode not in DETRENDS:
        raise ValueError(f"detrend must be one of {DETRENDS}, got {mode!r}")
    if mode in (None, "none"):
        return values
    return scipy.signal.detrend(values, axis=0, type=mode)


def condition(
    time,
    values,
    where: Where,
    *,
    sample_rate,
    lowpass_hz,
    detrend_mode,
    max_gap_s,
    column: str,
    before_resample=None,
):
    """Uniform grid -> low-pass -> (``before_resample`` hook) -> resample -> detrend.

    Returns ``(time, values, info)``; ``info`` records what was done (for ``Trace.metadata``).
    ``before_resample(time, values) -> (time, values, extra_info)`` lets the force-plate reader
    integrate on the filtered native grid."""
    if sample_rate is not None and not sample_rate > 0:
        raise ValueError(f"sample_rate must be positive or None, got {sample_rate!r}")
    recording_s = float(time[-1] - time[0])
    time, values, irregular = uniform_grid(time, values, where, column, max_gap_s)
    native = (len(time) - 1) / (time[-1] - time[0])
    cutoff = lowpass_hz
    anti_alias = (
        sample_rate is not None
        and sample_rate < native * (1 - 1e-9)
        and (cutoff is None or cutoff > 0.4 * sample_rate)
    )
    if anti_alias:
        cutoff = 0.4 * sample_rate
    with np.errstate(all="ignore"):
        values = lowpass(values, native, cutoff, where.source)
    info = {
        "native_sample_rate_hz": float(native),
        "irregular_time_interpolated": bool(irregular),
        "lowpass_hz": None if cutoff is None else float(cutoff),
        "lowpass": (
            None
            if cutoff is None
            else f"Butterworth order {LOWPASS_ORDER}, zero-phase (sosfiltfilt)"
        ),
        "anti_alias": bool(anti_alias),
    }
    if before_resample is not None:
        time, values, extra = before_resample(time, values)
        info.update(extra)
    kept_s = float(time[-1] - time[0])
    info.update(
        recording_duration_s=recording_s, kept_duration_s=kept_s, kept_fraction=kept_s / recording_s
    )
    resampled = sample_rate is not None and abs(sample_rate - native) > 1e-9 * native
    if resampled:
        time, values = resample(time, values, sample_rate)
    info["resampled"] = bool(resampled)
    info["detrend"] = None if detrend_mode in (None, "none") else detrend_mode
    return time, detrend(values, detrend_mode), info


def check_kept(metadata: dict, source: str, min_kept_fraction: float) -> None:
    """Refuse a trace that keeps less than ``min_kept_fraction`` of the recording's duration; warn
    when it keeps less than ``MIN_KEPT_FRACTION`` (the caller lowered the limit)."""
    fraction = metadata["kept_fraction"]
    if fraction >= max(min_kept_fraction, MIN_KEPT_FRACTION):
        return
    what = (
        f"{source}: only {metadata['kept_duration_s']:.4g} s of the "
        f"{metadata['recording_duration_s']:.4g} s recording ({100 * fraction:.3g} %) can be used: "
        f"{metadata.get('kept_reason', 'trimmed')}"
    )
    if fraction < min_kept_fraction:
        raise TraceError(
            f"{what}; pass min_kept_fraction={np.floor(100 * fraction) / 100:.2f} or less "
            "to accept it"
        )
    warnings.warn(f"{what}; less than {MIN_KEPT_FRACTION:.0%} is kept", stacklevel=3)


def records_warnings(reader):
    """Wrap a reader so that the warnings it gives are also listed in ``metadata["warnings"]``."""

    @functools.wraps(reader)
    def read(*args, **kwargs):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            trace = reader(*args, **kwargs)
        for warning in caught:
            warnings.warn_explicit(
                warning.message, warning.category, warning.filename, warning.lineno
            )
        trace.metadata["warnings"] = [
            str(w.message) for w in caught if issubclass(w.category, UserWarning)
        ]
        return trace

    return read


def finish(
    time,
    angle,
    source: str,
    metadata: dict,
    limit: float,
    min_kept_fraction: float = MIN_KEPT_FRACTION,
) -> Trace:
    """The Trace, after the checks every reader's output must pass."""
    time = np.ascontiguousarray(time, dtype=float)
    angle = np.ascontiguousarray(angle, dtype=float)
    if len(time) < MIN_SAMPLES:
        raise TraceError(
            f"{source}: only {len(time)} samples remain after conditioning "
            f"({metadata.get('format')}); at least {MIN_SAMPLES} are needed"
        )
    check_kept(metadata, source, min_kept_fraction)
    bad = np.flatnonzero(~np.isfinite(angle))
    if bad.size or not np.all(np.isfinite(time)):
        raise TraceError(
            f"{source}: the computed angle is not finite at {bad.size} sample(s), first at "
            f"t = {time[bad[0]] if bad.size else float('nan'):.4g} s (values too large?)"
        )
    if not np.all(np.abs(angle) <= limit):
        i = int(np.argmax(np.abs(angle)))
        raise TraceError(
            f"{source}: the computed angle reaches {angle[i]:.4g} rad at t = {time[i]:.4g} s, "
            f"beyond the plausible sway limit {limit} rad"
        )
    metadata = {
        "removed": {},
        **metadata,
        "sample_rate_hz": float((len(time) - 1) / (time[-1] - time[0])),
        "samples": int(len(time)),
    }
    return Trace(time, angle, source, metadata)
