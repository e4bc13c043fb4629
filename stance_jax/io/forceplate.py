"""Force-plate tables: centre-of-mass sway by zero-point-to-zero-point double integration of
the horizontal force (Zatsiorsky & King 1998), then the sway angle about the ankles."""

from __future__ import annotations

import dataclasses
import pathlib
import re
import warnings

import numpy as np
import scipy.integrate
from jaxtyping import Float

from ..model.anthropometry import (  # the body's proportions, the model's (importable here too)
    ANKLE_FRACTION,
    COM_FRACTION,
    HEIGHT_RANGE_M,
    HEIGHTS_FILE,
    MASS_RANGE_KG,
)
from . import preprocess, stimulus_columns
from .preprocess import MAX_ABS_ANGLE_RAD
from .table import TraceError, Where, read_table, shown
from .trace import LegRecord, Trace

G = 9.81
FORCE_OFFSETS = ("auto", "mean", "linear", None)
QUIET_SPEED_M_S = 0.05
"""Bound on the CoM speed in quiet stance (mean speeds are a few mm/s, peaks about 1-2 cm/s)."""
QUIET_SHIFT_M = 0.05
"""Bound on the net CoM shift over a quiet-stance recording (the whole range is about 1-2 cm)."""
COM_DRIFT_TOLERANCE_M = 1e-3
"""Largest trend of CoM minus CoP left in place (what the 30 recordings show: docs/io.md)."""
DEAD_PLATE_FRACTION = 0.05
"""A plate carrying less than this share of the median total vertical force is dead or unloaded
(on the 30 recordings each plate carries at least 0.33 of it in every sample)."""
LIFTED_LIMIT = 0.5
"""A plate unloaded in more of the standing samples than this is dead (refused); in fewer, the leg
was lifted for a while (a warning naming its samples; docs/legs.md)."""
_PLATE = re.compile(r"^(.*?)\s*Fap \(N\)$")


def zero_point_com(
    time: Float[np.ndarray, "n"], acceleration: Float[np.ndarray, "n"], cop: Float[np.ndarray, "n"]
):
    """Horizontal CoM position by zero-point-to-zero-point integration.

    Between consecutive instants ``t_i`` where the horizontal acceleration ``a = F / m``
    crosses zero (found by linear interpolation; there the CoM lies above the CoP), integrate
    twice, ``x(t) = cop(t_i) + v_i (t - t_i) + int_{t_i}^t int_{t_i}^s a``, with ``v_i`` chosen so
    that ``x(t_{i+1}) = cop(t_{i+1})``. Returns ``(keep, x, zero_times)``: ``x`` on the samples
    ``time[keep]`` between the first and last zero point (outside them nothing fixes the
    constants), or raises ``TraceError`` with fewer than two zero points.
    """
    sign = np.sign(acceleration)
    i = np.flatnonzero(sign[:-1] * sign[1:] < 0)
    exact = np.flatnonzero(sign == 0)
    with np.errstate(all="ignore"):
        crossing = time[i] - acceleration[i] * (time[i + 1] - time[i]) / (
            acceleration[i + 1] - acceleration[i]
        )
    zeros = np.unique(np.concatenate([crossing, time[exact]]))
    if zeros.size < 2:
        raise TraceError(
            f"the horizontal force crosses zero {zeros.size} time(s); the zero-point-to-"
            "zero-point integration needs at least two crossings"
        )
    velocity = scipy.integrate.cumulative_trapezoid(acceleration, time, initial=0.0)
    position = scipy.integrate.cumulative_trapezoid(velocity, time, initial=0.0)
    v_zero, p_zero, cop_zero = (np.interp(zeros, time, y) for y in (velocity, position, cop))

    def double_integral(t, k):  # int_{zeros[k]}^t int_{zeros[k]}^s a, from the running integrals
        return np.interp(t, time, position) - p_zero[k] - v_zero[k] * (t - zeros[k])

    segment = np.arange(zeros.size - 1)
    v = (cop_zero[1:] - cop_zero[:-1] - double_integral(zeros[1:], segment)) / np.diff(zeros)
    keep = (time >= zeros[0]) & (time <= zeros[-1])
    t = time[keep]
    k = np.clip(np.searchsorted(zeros, t, side="right") - 1, 0, zeros.size - 2)
    return keep, cop_zero[k] + v[k] * (t - zeros[k]) + double_integral(t, k), zeros


def remove_force_offset(
    time: Float[np.ndarray, "n"], force: Float[np.ndarray, "n"], mass: float, mode: str | None
):
    """``(force, info)``: the total horizontal force less its mean (``"mean"``, ``"auto"``) and
    less its least-squares slope (``"linear"``; ``"auto"`` when the slope exceeds what a
    quiet-standing body can produce, ``quiet_force_trend_limit``); ``None`` removes nothing.

    Over a recording the body's momentum barely changes, so the mean of the true force is
    ``m (v_end - v_start) / T`` (below 0.05 N for 60 s): any larger mean is a plate offset."""
    if mode not in FORCE_OFFSETS:
        raise ValueError(f"force_offset must be one of {FORCE_OFFSETS}, got {mode!r}")
    limit = quiet_force_trend_limit(float(time[-1] - time[0]), mass)
    centred = time - time.mean()
    slope = float(np.dot(centred, force - force.mean()) / np.dot(centred, centred))
    offset = float(force.mean()) if mode is not None else 0.0
    trend = slope if mode == "linear" or (mode == "auto" and abs(slope) > limit) else 0.0
    info = {
        "force_offset_removal": mode,
        "force_offset_n": offset,
        "force_trend_n_per_s": trend,
        "force_trend_found_n_per_s": slope,
        "force_trend_limit_n_per_s": limit,
    }
    return force - offset - trend * centred, info


def quiet_force_trend_limit(duration_s: float, mass: float) -> float:
    """The largest least-squares slope (N/s) of ``m x''`` over ``duration_s`` of quiet stance:
    ``12 m (T |v| + |dx|) / T^3`` with ``|v| <= QUIET_SPEED_M_S`` at both ends and the net shift
    ``|dx| <= QUIET_SHIFT_M`` (from ``int (t - T/2) x'' dt = T (v_0 + v_T) / 2 - dx``)."""
    return 12 * mass * (duration_s * QUIET_SPEED_M_S + QUIET_SHIFT_M) / duration_s**3


def remove_com_drift(
    time: Float[np.ndarray, "n"], com: Float[np.ndarray, "n"], cop: Float[np.ndarray, "n"]
):
    """``(com, drift_m, removed)``: the CoM oscillates about the CoP (their difference is
    ``h F / (m g)``, zero-mean), so a least-squares line through ``com - cop`` larger than
    ``COM_DRIFT_TOLERANCE_M`` anywhere is integration drift, and is removed."""
    line = np.polyval(np.polyfit(time - time.mean(), com - cop, 1), time - time.mean())
    drift = float(np.abs(line).max())
    removed = drift > COM_DRIFT_TOLERANCE_M
    return (com - line if removed else com), drift, removed


def check_plates(
    vertical: Float[np.ndarray, "n plates"],
    plates: list[str],
    names: list[str],
    time: Float[np.ndarray, "n"],
    where: Where,
) -> None:
    """``TraceError`` naming the first plate that carries less than :data:`DEAD_PLATE_FRACTION` of
    the median total vertical force in more than :data:`LIFTED_LIMIT` of the samples where the
    total is at least a fifth of it (lighter totals are stepping off, refused later), with its
    samples; a warning naming them where it does so in fewer (a leg lifted for a while)."""
    total = vertical.sum(axis=1)
    median = np.median(total)
    with np.errstate(invalid="ignore"):
        standing = total >= 0.2 * median
        light = standing[:, None] & ~(vertical >= DEAD_PLATE_FRACTION * median)
    for k in np.flatnonzero(light.any(axis=0)):
        i = np.flatnonzero(light[:, k])
        what = (
            f"{where.source}: plate {plates[k]!r} (columns {shown(names[3 * k : 3 * k + 3])}) "
            f"carries under {DEAD_PLATE_FRACTION:.0%} of the median total vertical force "
            f"({median:.4g} N) in {i.size} of {int(standing.sum())} samples"
        )
        if i.size > LIFTED_LIMIT * standing.sum():
            raise TraceError(
                f"{what}, the first at {where.at(i[0])} (t = {time[i[0]]:.4g} s): a dead or "
                "unloaded plate; if the subject stood on the other plate(s) alone, remove its "
                "columns"
            )
        warnings.warn(
            f"{what}, from {where.at(i[0])} to {where.at(i[-1])} (t = {time[i[0]]:.4g} to "
            f"{time[i[-1]]:.4g} s): the leg was lifted; the angle uses the summed plates, and "
            "this leg's CoP is undefined there",
            stacklevel=4,
        )


def ankle_torque(
    vertical: Float[np.ndarray, "*n"],
    cop: Float[np.ndarray, "*n"],
    shear: Float[np.ndarray, "*n"],
    ankle_ap: float,
    ankle_height: float,
) -> Float[np.ndarray, "*n"]:
    """Torque of a plate's ground reaction on the shank about the ankle, positive toward forward
    lean (``shared/DESIGN.md``): ``-(Fvert (cop - ankle_ap) + ankle_height F)``, ``F`` the AP force
    on the body. The foot's own mass and acceleration are neglected (the foot passes the ground
    reaction's moment to the shank), so it is linear in the plates: the legs' torques add up to
    the summed plates' (docs/legs.md)."""
    return -(vertical * (cop - ankle_ap) + ankle_height * shear)


def height_from_file(path: pathlib.Path) -> float | None:
    """Subject height from ``heights_m.tsv`` beside the recording (``<subject>\\t<metres>``
    lines), the subject being the longest name ``s`` with ``stem == s`` or ``stem`` starting
    with ``s + "_"``; None when there is no such file."""
    heights = path.parent / HEIGHTS_FILE
    if not heights.is_file():
        return None
    table = {}
    for number, line in enumerate(heights.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            table[fields[0]] = float(fields[1])
        except (IndexError, ValueError):
            raise TraceError(
                f"{heights}: line {number}: expected '<subject> <height in m>'"
            ) from None
    matches = [s for s in table if path.stem == s or path.stem.startswith(s + "_")]
    if not matches:
        raise TraceError(f"{path}: no subject in {heights} matches the file name; pass height_m")
    return table[max(matches, key=len)]


@preprocess.records_warnings
def read_forceplate(
    path,
    *,
    height_m: float | None = None,
    mass_kg: float | None = None,
    ankle_height_m: float | None = None,
    ankle_ap_m: float | None = None,
    com_fraction: float = COM_FRACTION,
    force_sign: float = -1.0,
    g: float = G,
    time_column: str = "time (s)",
    sample_rate: float | None = None,
    lowpass_hz: float | None = 10.0,
    detrend: str | None = None,
    max_gap_s: float = 0.0,
    force_offset: str | None = "auto",
    min_kept_fraction: float = preprocess.MIN_KEPT_FRACTION,
    max_abs_angle_rad: float = MAX_ABS_ANGLE_RAD,
    stimulus=None,
    stimulus_kind: str | None = None,
) -> Trace:
    """Read a force-plate table (the format of ``shared/data/forceplate``: one ``<plate> Fap (N)``,
    ``<plate> Fvert (N)``, ``<plate> CPap (m)`` triple per plate, e.g.
    ``dominant``/``non-dominant``) as the sagittal sway angle of the centre of mass about the
    ankles.

    1. Total AP force ``F = force_sign * sum(Fap)`` (the default -1: this format's Fap is the
       shear the feet apply to the plates, so the force on the body is its negative), total
       vertical force, total CoP ``sum(CPap * Fvert) / sum(Fvert)``.
    2. Body mass ``mean(sum(Fvert)) / g`` (``mass_kg`` overrides it; a >10 % disagreement warns).
    3. The plates' offset: ``F`` less its mean, and less its linear trend where that is larger
       than a quiet-standing body can produce (``force_offset="auto"``; or ``"mean"``,
       ``"linear"``, ``None``: :func:`remove_force_offset`).
    4. CoM by zero-point-to-zero-point double integration of ``F / m`` (:func:`zero_point_com`);
       the trace is trimmed to the first and last zero crossing (recorded in ``metadata``); less
       than ``min_kept_fraction`` (0.5) of the recording kept is an error. A linear drift of the
       CoM from the CoP beyond 1 mm is removed, with a warning (:func:`remove_com_drift`).
    5. ``angle = atan2(x_com - ankle_ap_m, h)``, ``h = com_fraction * height - ankle height``
       (defaults 0.55 x height and 0.039 x height). Without ``ankle_ap_m`` (the ankle's position
       on the plates' AP axis) the ankle is put under the mean CoM: the angle then has zero mean.
       Height: ``height_m``, else ``heights_m.tsv`` beside the file, else ``TraceError``.
    6. ``Trace.legs``: each plate's vertical force, CoP and ankle torque (:func:`ankle_torque`,
       about ``ankle_ap_m``, both ankles there) filtered, trimmed and resampled as the angle
       (``detrend`` applies to the angle only); a plate unloaded in some samples warns, in most
       of them is refused (:func:`check_plates`; docs/legs.md).

    Defaults: ``lowpass_hz=10`` (4th-order zero-phase Butterworth on forces and CoPs before
    integration), ``sample_rate=None`` (the file's rate), ``detrend=None``, ``max_gap_s=0``.
    A warning is given when the force does not push the CoM towards the CoP
    (``corr(F, x_com - cop) < 0``: ``force_sign`` is probably wrong).

    Stimulus: ``stimulus=PATH``, a separate file with ``time_s`` (the trace's clock) and one of
    ``torque_Nm``, ``surface_tilt_rad|deg``, ``visual_tilt_rad|deg`` (``stimulus_kind`` picks a
    kind), becomes ``Trace.stimulus`` on the trace's grid (docs/io.md, "Stimulus columns").
    """
    path = pathlib.Path(path)
    if not 0 <= min_kept_fraction <= 1:
        raise ValueError(
            f"min_kept_fraction = {min_kept_fraction!r}; expected a fraction from 0 to 1"
        )
    table = read_table(path)
    plates = [m.group(1) for m in map(_PLATE.match, table.names) if m]
    if not plates:
        raise TraceError(
            f"{table.source}: no '<plate> Fap (N)' column; the header has "
            f"{shown(list(table.names))}"
        )
    names = [f"{p} {q}".strip() for p in plates for q in ("Fap (N)", "Fvert (N)", "CPap (m)")]
    columns = table.require([time_column, *names])
    time, signals = columns[:, 0], columns[:, 1:]
    preprocess.check_time(time, table.where, time_column)
    signals = preprocess.bridge_gaps(time, signals, names, table.where, max_gap_s)
    check_plates(signals[:, 1::3], plates, names, time, table.where)
    if height_m is None:
        height_m, height_source = height_from_file(path), HEIGHTS_FILE
        if height_m is None:
            raise TraceError(
                f"{table.source}: the subject's height is needed for the CoM height; "
                f"pass height_m (no {HEIGHTS_FILE} beside the file)"
            )
    else:
        height_source = "height_m"
    if not HEIGHT_RANGE_M[0] <= height_m <= HEIGHT_RANGE_M[1]:
        raise TraceError(
            f"{table.source}: height {height_m!r} m ({height_source}) is outside "
            f"{HEIGHT_RANGE_M} m for a standing adult"
        )
    ankle_height = ANKLE_FRACTION * height_m if ankle_height_m is None else ankle_height_m
    com_height = com_fraction * height_m - ankle_height
    if not com_height > 0:
        raise ValueError(f"CoM height above the ankle {com_height!r} m must be positive")

    def integrate(t, filtered):
        shear, vertical, pressure = (
            filtered.reshape(len(t), len(plates), 3)[..., j] for j in range(3)
        )
        load = vertical.sum(axis=1)
        with np.errstate(all="ignore"):
            light = np.flatnonzero(~(load > 0.2 * np.median(load)))
            if light.size or not np.median(load) > 0:
                i = light[0] if light.size else 0
                raise TraceError(
                    f"{table.source}: total vertical force {load[i]:.4g} N at t = {t[i]:.4g} s "
                    f"is below a fifth of its median {np.median(load):.4g} N "
                    "(stepping off the plates?)"
                )
            cop = (pressure * vertical).sum(axis=1) / load
            mass_force = float(np.mean(load) / g)
            if not MASS_RANGE_KG[0] <= mass_force <= MASS_RANGE_KG[1]:
                raise TraceError(
                    f"{table.source}: mean vertical force {np.mean(load):.4g} N gives a body mass "
                    f"of {mass_force:.4g} kg, outside {MASS_RANGE_KG} kg"
                )
            mass = mass_force if mass_kg is None else float(mass_kg)
            if abs(mass - mass_force) > 0.1 * mass_force:
                warnings.warn(
                    f"{table.source}: mass_kg={mass_kg} differs by more than 10 % from the "
                    f"{mass_force:.4g} kg implied by the vertical force",
                    stacklevel=4,
                )
            force, offset_info = remove_force_offset(
                t, force_sign * shear.sum(axis=1), mass, force_offset
            )
            try:
                keep, com, zeros = zero_point_com(t, force / mass, cop)
            except TraceError as error:
                raise TraceError(f"{table.source}: columns {shown(names[0::3])}: {error}") from None
            if keep.sum() < preprocess.MIN_SAMPLES:
                raise TraceError(
                    f"{table.source}: only {keep.sum()} samples lie between the first and last "
                    f"zero crossing of the AP force; at least {preprocess.MIN_SAMPLES} are needed"
                )
            com, drift, drift_removed = remove_com_drift(t[keep], com, cop[keep])
            ankle = float(np.mean(com)) if ankle_ap_m is None else float(ankle_ap_m)
            angle = np.arctan2(com - ankle, com_height)
            agreement = float(np.corrcoef(force[keep], com - cop[keep])[0, 1])
        if agreement < 0:
            warnings.warn(
                f"{table.source}: the AP force pulls the CoM away from the CoP "
                f"(correlation {agreement:.2f}); is force_sign={force_sign} right?",
                stacklevel=4,
            )
        if drift_removed:
            warnings.warn(
                f"{table.source}: the integrated CoM drifts up to {1e3 * drift:.3g} mm from the "
                "CoP; its linear trend was removed",
                stacklevel=4,
            )
        extra = dict(
            offset_info | {"com_drift_m": drift, "com_drift_removed": drift_removed},
            kept_reason=f"the horizontal force crosses zero only between t = {zeros[0]:.4g} and "
            f"{zeros[-1]:.4g} s, and the zero-point integration fixes the CoM only there",
            longest_zero_interval_s=float(np.diff(zeros).max()),
            mass_kg=mass,
            mass_from_force_kg=mass_force,
            zero_points=int(zeros.size),
            trimmed_start_s=float(t[keep][0] - t[0]),
            trimmed_end_s=float(t[-1] - t[keep][-1]),
            ankle_ap_m=ankle,
            ankle_reference="ankle_ap_m" if ankle_ap_m is not None else "mean CoM",
            mean_cop_minus_com_m=float(np.mean(cop[keep] - com)),
            sd_com_m=float(np.std(com)),
            sd_cop_m=float(np.std(cop[keep])),
            force_cop_com_correlation=agreement if np.isfinite(agreement) else None,
        )
        torque = ankle_torque(vertical, pressure, force_sign * shear, ankle, ankle_height)
        return (
            t[keep],
            np.column_stack([angle, vertical[keep], pressure[keep], torque[keep]]),
            extra,
        )

    time, values, info = preprocess.condition(
        time,
        signals,
        table.where,
        sample_rate=sample_rate,
        lowpass_hz=lowpass_hz,
        detrend_mode=None,  # the angle's alone, below: the legs' forces keep their means
        max_gap_s=max_gap_s,
        column=time_column,
        before_resample=integrate,
    )
    angle = preprocess.detrend(values[:, 0], detrend)
    info["detrend"] = None if detrend in (None, "none") else detrend
    legs = {
        p: LegRecord(
            p,
            *(np.ascontiguousarray(values[:, 1 + j * len(plates) + k]) for j in range(3)),
            columns=tuple(names[3 * k : 3 * k + 3]),
        )
        for k, p in enumerate(plates)
    }
    metadata = {
        "format": "forceplate",
        "plates": plates,
        "height_m": float(height_m),
        "height_source": height_source,
        "com_height_m": float(com_height),
        "ankle_height_m": float(ankle_height),
        "force_sign": force_sign,
        **info,
    }
    metadata["removed"] = {
        "force_offset_n": info["force_offset_n"],
        "force_trend_n_per_s": info["force_trend_n_per_s"],
        "com_drift_m": info["com_drift_m"] if info["com_drift_removed"] else 0.0,
    }
    trace = preprocess.finish(
        time, angle, table.source, metadata, max_abs_angle_rad, min_kept_fraction
    )
    trace = dataclasses.replace(trace, legs=legs)
    samples = stimulus_columns.file_samples(stimulus, stimulus_kind, table.source)
    return stimulus_columns.attach(trace, samples, max_gap_s)
