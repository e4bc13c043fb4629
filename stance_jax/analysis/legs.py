"""How the legs share the load and the corrective ankle torque, from a dual-force-plate trace's
per-leg records (``Trace.legs``; docs/legs.md).

* ``weight_share``: mean vertical force of the leg over the mean total (Adegoke et al. 2012: ~60 %
  on the non-paretic leg after a stroke), its standard error from the scatter between
  :data:`WINDOW_S` windows;
* ``torque_share``: the least-squares slope of the leg's ankle torque on the total ankle torque,
  both band-passed to :data:`SWAY_BAND_HZ` (van Asseldonk et al. 2006: the paretic leg's share of
  the corrective torque is below its share of the weight). Computed on the Fourier coefficients
  in the band (by Parseval, the time-domain slope of the ideally band-passed signals), with a
  sandwich standard error over the frequencies, whose coefficients are nearly independent however
  autocorrelated the signals are (Brillinger, *Time Series*, 1981, 4.4 and 6.2). The legs'
  torques add up to the total, so their shares sum to 1.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.signal

from ..io.forceplate import DEAD_PLATE_FRACTION

SWAY_BAND_HZ = (0.05, 2.0)
"""The sway band of the torque shares: quiet-stance sway and its corrective torque lie below 2 Hz
(the sway mode near 1 Hz); below 0.05 Hz a 60 s trial holds fewer than 3 cycles."""
SPLIT_HZ = 0.5
"""The torque shares are also given below and above 0.5 Hz (``by_band``): the passive torque acts
at once, the neural after a delay of 0.1-0.2 s, whose phase lag grows with frequency."""
WINDOW_S = 5.0
"""Windows of the weight share's standard error (12 in a 60 s trial)."""
PER_LEG_STIFFNESS = {
    "identifiable": False,
    "reason": "both shanks share the one sway angle (thesis 3.15), which sees only the sum of the "
    "legs' ankle torques: exchanging stiffness between the legs leaves it unchanged to first order "
    "(at equal legs the angle's derivatives with respect to each leg's stiffness are equal, so the "
    "Fisher information is singular); the per-leg torques tell the legs apart, as torque_share "
    "(by_band: below and above 0.5 Hz, where passive and delayed neural torque differ in phase)",
}
"""What the data determine of a per-leg stiffness (docs/legs.md, "What is identifiable")."""
MIN_FREQUENCIES = 20
"""Fewest Fourier frequencies a band needs for a torque share and its standard error."""


def _coefficients(values: np.ndarray, rate: float, band: tuple[float, float]) -> np.ndarray:
    """Fourier coefficients (rows: frequencies in ``band``) of the linearly detrended columns."""
    spectrum = np.fft.rfft(scipy.signal.detrend(values, axis=0), axis=0)
    f = np.fft.rfftfreq(len(values), 1 / rate)
    return spectrum[(f >= band[0]) & (f <= band[1])]


def regression_share(leg: np.ndarray, total: np.ndarray) -> tuple[float, float]:
    """``(slope, standard error)`` of the least-squares regression of the coefficients ``leg`` on
    ``total`` (complex, one per frequency): ``b = sum Re(T* L) / sum |T|^2``, with the HC2
    sandwich variance ``sum_f Re(T_f* e_f)^2 / (1 - h_f) / (sum |T|^2)^2``, ``e = L - b T``,
    ``h_f = |T_f|^2 / sum |T|^2`` (MacKinnon & White 1985; the leverage correction matters here,
    where a few low frequencies hold most of the sway's power)."""
    power = np.sum(np.abs(total) ** 2)
    slope = float(np.sum(np.real(np.conj(total) * leg)) / power)
    score = np.real(np.conj(total) * (leg - slope * total))
    leverage = np.abs(total) ** 2 / power
    return slope, float(np.sqrt(np.sum(score**2 / (1 - leverage))) / power)


def _band(trace, band_hz) -> tuple[float, float]:
    """``band_hz`` below the trace's low-pass cut-off and Nyquist frequency, with enough
    frequencies for a standard error; else ``ValueError``."""
    top = min(band_hz[1], 0.5 * trace.sample_rate, trace.metadata.get("lowpass_hz") or np.inf)
    duration = trace.time_s[-1] - trace.time_s[0]
    count = (top - band_hz[0]) * duration
    if not 0 < band_hz[0] < top or count < MIN_FREQUENCIES:
        raise ValueError(
            f"{trace.source}: the torque shares' band {band_hz[0]:g}-{top:g} Hz of a "
            f"{duration:.3g} s trace at {trace.sample_rate:.3g} Hz holds {max(count, 0):.3g} "
            f"Fourier frequencies; expected at least {MIN_FREQUENCIES} (a longer trace or a "
            "wider band)"
        )
    return float(band_hz[0]), float(top)


def _weight_shares(vertical: np.ndarray, rate: float, window_s: float, source: str):
    """``(shares, standard errors)``: mean vertical force over the mean total, and the standard
    deviation of the windows' shares over the square root of their number."""
    size = int(round(window_s * rate))
    count = len(vertical) // size if size else 0
    if count < 2:
        raise ValueError(
            f"{source}: {len(vertical) / rate:.3g} s holds {count} window(s) of {window_s:g} s; "
            "the weight shares' standard error needs at least 2"
        )
    windows = vertical[: count * size].reshape(count, size, -1).sum(axis=1)
    scatter = windows / windows.sum(axis=1, keepdims=True)
    shares = vertical.mean(axis=0) / vertical.sum(axis=1).mean()
    return shares, scatter.std(axis=0, ddof=1) / np.sqrt(count)


def _warn_unloaded(trace, vertical: np.ndarray) -> np.ndarray:
    """The count of samples in which each leg carries under ``DEAD_PLATE_FRACTION`` of the median
    total (lifted), with a warning naming them."""
    light = vertical < DEAD_PLATE_FRACTION * np.median(vertical.sum(axis=1))
    for name, rows in zip(trace.legs, light.T, strict=True):
        i = np.flatnonzero(rows)
        if i.size:
            warnings.warn(
                f"{trace.source}: leg {name!r} carries no load in {i.size} of {len(rows)} "
                f"samples (samples {i[0]} to {i[-1]}, t = {trace.time_s[i[0]]:.4g} to "
                f"{trace.time_s[i[-1]]:.4g} s): lifted; its shares count it as carrying nothing "
                "there",
                stacklevel=3,
            )
    return light.sum(axis=0)


def leg_shares(trace, band_hz=SWAY_BAND_HZ, window_s: float = WINDOW_S) -> dict:
    """Each leg's ``weight_share`` and ``torque_share`` (with ``_std_error``s) by name, with the
    ``band_hz`` used and ``by_band``: the torque shares below and above :data:`SPLIT_HZ`.

    ``ValueError`` for a trace without legs or too short for the standard errors."""
    if len(trace.legs) < 2:
        raise ValueError(
            f"{trace.source}: {len(trace.legs)} leg record(s); the shares need a plate per leg "
            "(a force-plate table with two '<plate> Fap (N)' triples)"
        )
    rate = trace.sample_rate
    vertical = np.column_stack([leg.vertical_force_n for leg in trace.legs.values()])
    torque = np.column_stack([leg.ankle_torque_nm for leg in trace.legs.values()])
    unloaded = _warn_unloaded(trace, vertical)
    weight, weight_se = _weight_shares(vertical, rate, window_s, trace.source)
    band = _band(trace, band_hz)
    bands = {"sway": band}
    if band[0] < SPLIT_HZ < band[1]:
        for name, sub in {"low": (band[0], SPLIT_HZ), "high": (SPLIT_HZ, band[1])}.items():
            try:
                bands[name] = _band(trace, sub)
            except ValueError:
                continue
    shares = {}
    with np.errstate(all="ignore"):
        for name, (low, high) in bands.items():
            spectra = _coefficients(
                np.column_stack([torque.sum(axis=1), torque]), rate, (low, high)
            )
            shares[name] = [
                regression_share(spectra[:, 1 + k], spectra[:, 0]) for k in range(len(trace.legs))
            ]
    values = [x for pairs in shares.values() for pair in pairs for x in pair]
    if not np.all(np.isfinite([*values, *weight, *weight_se])):
        raise ValueError(
            f"{trace.source}: the legs' shares are not finite (no variation of the total ankle "
            f"torque in {band[0]:g}-{band[1]:g} Hz, or no vertical force?)"
        )
    out = {}
    for k, name in enumerate(trace.legs):
        share, se = shares["sway"][k]
        out[name] = {
            "weight_share": float(weight[k]),
            "weight_share_std_error": float(weight_se[k]),
            "torque_share": share,
            "torque_share_std_error": se,
            "band_hz": list(band),
            "mean_vertical_force_n": float(vertical[:, k].mean()),
            "unloaded_samples": int(unloaded[k]),
            "by_band": {
                b: {
                    "band_hz": list(bands[b]),
                    "torque_share": s[k][0],
                    "torque_share_std_error": s[k][1],
                }
                for b, s in shares.items()
                if b != "sway"
            },
        }
    return out


def leg_report(trace) -> dict:
    """``stance fit``'s JSON ``legs``: :func:`leg_shares` by leg name (its warnings silenced: the
    reader has given them), or ``unavailable`` saying why not, and ``per_leg_stiffness``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            shares = leg_shares(trace)
        except ValueError as error:
            shares = {"unavailable": str(error)}
    return shares | {"per_leg_stiffness": PER_LEG_STIFFNESS}


def leg_lines(report: dict) -> str:
    """One line per leg of a :func:`leg_report` for a text summary, each after a newline."""
    return "".join(
        f"\nleg {name}: weight share {leg['weight_share']:.3f} +/- "
        f"{leg['weight_share_std_error']:.3f}, torque share {leg['torque_share']:.3f} +/- "
        f"{leg['torque_share_std_error']:.3f} ({leg['band_hz'][0]:g}-{leg['band_hz'][1]:g} Hz)"
        for name, leg in report.items()
        if isinstance(leg, dict) and "weight_share" in leg
    )
