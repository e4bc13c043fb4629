"""A recorded trace as the fits read it: checked, and subsampled for a likelihood."""

import numpy as np

from .free import FitError

CONSTANT_ANGLE_RAD = 1e-12
"""A trace whose angle varies by no more than this (rad; far below any sensor's resolution) is
constant: it carries no sway, and its Fisher information is singular (refused before the fit)."""
MIN_SAMPLES = 20
"""The fewest samples a fit takes."""


def as_arrays(trace) -> tuple[np.ndarray, np.ndarray]:
    """``(t - t[0], angle)`` of ``trace`` (``time_s``, ``angle_rad``, ``source``), or
    :class:`~fit.FitError` naming the trace and what is wrong."""
    src = getattr(trace, "source", "trace")
    t = np.asarray(trace.time_s, dtype=float)
    y = np.asarray(trace.angle_rad, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise FitError(f"{src}: time_s and angle_rad must be 1-D and of equal length")
    if len(t) < MIN_SAMPLES:
        raise FitError(f"{src}: {len(t)} samples; a fit needs at least {MIN_SAMPLES}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise FitError(f"{src}: non-finite time or angle values")
    if np.ptp(y) <= CONSTANT_ANGLE_RAD:
        raise FitError(
            f"{src}: the angle is constant ({float(y[0]):.6g} rad at all {len(y)} samples): "
            "there is no sway to fit"
        )
    dt = np.diff(t)
    if not np.all(dt > 0) or np.ptp(dt) > 1e-6 * np.mean(dt):
        raise FitError(f"{src}: time_s must be increasing and uniformly sampled")
    return t - t[0], y


def subsample(t, y, rate, source):
    """Every k-th sample, ``k = round(fs / rate)`` (None: every sample)."""
    if rate is None:
        return t, y
    rate = float(rate)
    fs = 1.0 / (t[1] - t[0])
    if not (np.isfinite(rate) and rate > 0):
        raise FitError(f"sample_rate = {rate!r} Hz; expected a positive number or None")
    k = max(1, int(round(fs / rate)))
    if len(y[::k]) < MIN_SAMPLES:
        raise FitError(
            f"{source}: {len(y[::k])} samples at {fs / k:.3g} Hz; a fit needs at least "
            f"{MIN_SAMPLES}"
        )
    return t[::k], y[::k]
