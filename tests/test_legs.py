"""Both legs of a dual-force-plate recording (docs/legs.md): the reader's per-leg records against
the formulas of a synthetic table and the raw columns of a real one, the torque sum identity, the
shares of a synthetic trace with known shares (and the honesty of their standard errors), a lifted
leg, and the ``legs`` of ``stance fit``'s JSON and summary."""

import dataclasses
import warnings

import numpy as np
import pytest
import scipy.signal

from stance_jax import io
from stance_jax.analysis.legs import PER_LEG_STIFFNESS, leg_shares
from stance_jax.io.trace import LegRecord, Trace
from test_io import FORCEPLATE_HEADER, G, forceplate_rows, sway, write_table

MASS, HEIGHT = 72.0, 1.70
ANKLE_HEIGHT = 0.039 * HEIGHT


def _quiet(reader, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return reader(*args, **kwargs)


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    """``forceplate_rows``' table (plates sharing the shear 0.6/0.4 and the weight
    0.56 + 0.02 sin(0.3 t)) and the per-leg torques its generating formulas give about x = 0."""
    t = np.arange(6001) / 100.0
    x, acc = sway(t)
    rows = forceplate_rows(t, x, acc, MASS, HEIGHT)
    folder = tmp_path_factory.mktemp("legs")
    path = write_table(folder / "s.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")
    force = MASS * acc  # on the body, shared 0.6 / 0.4
    torque = [
        -(rows[:, 3 * k + 2] * rows[:, 3 * k + 3] + ANKLE_HEIGHT * w * force)
        for k, w in enumerate((0.6, 0.4))
    ]
    total = -(MASS * G * (x - HEIGHT * 0.511 / G * acc) + ANKLE_HEIGHT * force)
    return path, rows, torque, total


def test_the_reader_keeps_each_plate_on_the_angle_grid(table):
    path, rows, torque, total = table
    trace = _quiet(io.read_forceplate, path, height_m=HEIGHT, ankle_ap_m=0.0, lowpass_hz=None)
    assert list(trace.legs) == ["dominant", "non-dominant"]
    t = rows[:, 0]
    for k, leg in enumerate(trace.legs.values()):
        assert leg.columns == FORCEPLATE_HEADER[1 + 3 * k : 4 + 3 * k]
        assert leg.vertical_force_n == pytest.approx(np.interp(trace.time_s, t, rows[:, 3 * k + 2]))
        assert leg.cop_m == pytest.approx(np.interp(trace.time_s, t, rows[:, 3 * k + 3]), abs=1e-8)
        # the removed force offset (the sway's own mean, -0.002 N) moves the torque by < 1e-3 N m
        assert np.abs(leg.ankle_torque_nm - np.interp(trace.time_s, t, torque[k])).max() < 1e-3
    # the torque identity: the legs add up to the summed plates' torque, -(m g cop + h_a F)
    summed = sum(leg.ankle_torque_nm for leg in trace.legs.values())
    assert np.abs(summed - np.interp(trace.time_s, t, total)).max() < 1e-3
    # filtered (10 Hz) and resampled (20 Hz) as the angle: the same samples, the sub-Hz sway intact
    filtered = _quiet(io.read_forceplate, path, height_m=HEIGHT, ankle_ap_m=0.0, sample_rate=20.0)
    summed = sum(leg.ankle_torque_nm for leg in filtered.legs.values())
    assert len(summed) == len(filtered.angle_rad) == len(filtered.time_s)
    assert np.abs(summed - np.interp(filtered.time_s, t, total)).max() < 1e-2 * total.std()


def test_the_legs_torques_add_up_on_a_real_recording(shared_data):
    path = shared_data / "forceplate" / "control_0_trial_0.tsv"
    trace = _quiet(io.read_forceplate, path, lowpass_hz=None)
    raw = np.loadtxt(path, skiprows=1)
    i = np.searchsorted(raw[:, 0], trace.time_s - 1e-9)
    assert raw[i, 0] == pytest.approx(trace.time_s)  # native rate: the file's own samples
    fap, fvert = raw[i, 1] + raw[i, 4], raw[i, 2] + raw[i, 5]
    cop = (raw[i, 2] * raw[i, 3] + raw[i, 5] * raw[i, 6]) / fvert
    meta = trace.metadata
    total = -(fvert * (cop - meta["ankle_ap_m"]) - meta["ankle_height_m"] * fap)  # F = -sum(Fap)
    summed = sum(leg.ankle_torque_nm for leg in trace.legs.values())
    assert np.abs(summed - total).max() < 1e-9 * np.abs(total).max()
    # the inverted pendulum: tau = I alpha'' - m g h alpha, so the slope on the angle is -m g h
    # less a little inertia at the sway frequencies (measured 1.05 m g h)
    slope = np.polyfit(trace.angle_rad, summed, 1)[0]
    assert 1.0 < -slope / (meta["mass_kg"] * 9.81 * meta["com_height_m"]) < 1.15
    shares = leg_shares(trace)
    weight = raw[:, 2].mean() / (raw[:, 2] + raw[:, 5]).mean()  # the whole file, untrimmed
    assert shares["dominant"]["weight_share"] == pytest.approx(weight, abs=2e-3)


def _synthetic(seed, share=0.4, noise=0.5, rate=100.0, duration=60.0):
    """Legs with the torques ``share T + e`` and ``(1 - share) T - e``: T a sway-like torque
    (white noise low-passed at 0.3 Hz), e independent noise low-passed at 1 Hz (the feet working
    against each other), weights 350 and 300 N with a slow shift."""
    rng = np.random.default_rng(seed)
    n = int(duration * rate) + 1
    t = np.arange(n) / rate

    def coloured(corner, scale):
        sos = scipy.signal.butter(2, corner, fs=rate, output="sos")
        return scale * scipy.signal.sosfilt(sos, rng.standard_normal(n + 2000))[2000:]

    total, e = coloured(0.3, 20.0), coloured(1.0, 20.0 * noise)
    shift = 5.0 * np.sin(0.1 * t)
    legs = {
        "a": LegRecord("a", 350.0 + shift, 0 * t, share * total + e, ()),
        "b": LegRecord("b", 300.0 - shift, 0 * t, (1 - share) * total - e, ()),
    }
    return Trace(t, 1e-3 * total, "synthetic", {"lowpass_hz": 10.0}, legs=legs)


def test_known_torque_shares_are_recovered_with_honest_standard_errors():
    runs = [leg_shares(_synthetic(seed)) for seed in range(200)]
    share = np.array([r["a"]["torque_share"] for r in runs])
    se = np.array([r["a"]["torque_share_std_error"] for r in runs])
    for r in runs[:5]:  # the legs' shares sum to 1, with one standard error
        assert r["a"]["torque_share"] + r["b"]["torque_share"] == pytest.approx(1.0, abs=1e-12)
        assert r["a"]["torque_share_std_error"] == pytest.approx(r["b"]["torque_share_std_error"])
        assert r["a"]["weight_share"] + r["b"]["weight_share"] == pytest.approx(1.0, abs=1e-12)
        assert r["a"]["weight_share"] == pytest.approx(350 / 650, abs=2e-3)
    assert abs(share.mean() - 0.4) < 3 * share.std() / np.sqrt(share.size)
    # the reported SE against the scatter over seeds (measured 0.88 of it)
    ratio = np.sqrt(np.mean(se**2)) / share.std(ddof=1)
    assert 0.75 < ratio < 1.25, ratio
    assert runs[0]["a"]["band_hz"] == [0.05, 2.0]
    still = _synthetic(0)
    still = Trace(
        still.time_s,
        still.angle_rad,
        "still",
        still.metadata,
        legs={
            n: dataclasses.replace(leg, ankle_torque_nm=0 * leg.ankle_torque_nm)
            for n, leg in still.legs.items()
        },
    )
    with pytest.raises(ValueError, match=r"still: the legs' shares are not finite"):
        leg_shares(still)
    for band in ("low", "high"):  # below and above 0.5 Hz: SE ratios measured 0.86 and 0.99
        share = np.array([r["a"]["by_band"][band]["torque_share"] for r in runs])
        se = np.array([r["a"]["by_band"][band]["torque_share_std_error"] for r in runs])
        assert abs(share.mean() - 0.4) < 3 * share.std() / np.sqrt(share.size), band
        assert 0.75 < np.sqrt(np.mean(se**2)) / share.std(ddof=1) < 1.25, band


def test_a_lifted_leg_warns_naming_its_samples(tmp_path):
    t = np.arange(6001) / 100.0
    rows = forceplate_rows(t, *sway(t), MASS, HEIGHT)
    lifted = slice(3000, 3100)  # 1 s on the dominant plate alone
    rows[lifted, 1] += rows[lifted, 4]
    rows[lifted, 3] = (rows[lifted, 2] * rows[lifted, 3] + rows[lifted, 5] * rows[lifted, 6]) / (
        rows[lifted, 2] + rows[lifted, 5]
    )
    rows[lifted, 2] += rows[lifted, 5]
    rows[lifted, 4:7] = 0.0
    path = write_table(tmp_path / "lifted.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")
    with pytest.warns(
        UserWarning,
        match=r"plate 'non-dominant' .* in 100 of 6001 samples, from "
        r"line 3002 to line 3101 .* the leg was lifted",
    ):
        trace = io.read_forceplate(path, height_m=HEIGHT, lowpass_hz=None)
    with pytest.warns(UserWarning, match=r"leg 'non-dominant' carries no load in 100 of"):
        shares = leg_shares(trace)
    assert shares["non-dominant"]["unloaded_samples"] == 100
    filtered = _quiet(io.read_forceplate, path, height_m=HEIGHT)  # 10 Hz: smeared by the filter
    assert 90 <= _quiet(leg_shares, filtered)["non-dominant"]["unloaded_samples"] <= 110


def test_the_fit_report_names_the_legs_after_the_columns(shared_data):
    from stance_jax.analysis.legs import leg_lines, leg_report
    from stance_jax.io.files import json_ready

    path = shared_data / "forceplate" / "control_2_trial_1.tsv"
    trace = _quiet(io.read_forceplate, path)
    header = path.read_text().splitlines()[0].split("\t")
    legs = json_ready(leg_report(trace), nonfinite="string")
    names = [c.removesuffix(" Fap (N)") for c in header if c.endswith(" Fap (N)")]
    assert list(legs) == [*names, "per_leg_stiffness"]
    assert legs["per_leg_stiffness"] == PER_LEG_STIFFNESS
    assert legs["per_leg_stiffness"]["identifiable"] is False
    shares = [legs[n]["torque_share"] for n in names]
    assert sum(shares) == pytest.approx(1.0, abs=1e-12)
    for n in names:
        assert 0.2 < legs[n]["weight_share"] < 0.8 and 0 < legs[n]["torque_share_std_error"] < 0.1
    lines = leg_lines(legs).splitlines()[1:]
    assert len(lines) == 2 and lines[0].startswith(f"leg {names[0]}: weight share ")
    assert f"torque share {legs[names[1]]['torque_share']:.3f} +/- " in lines[1]
    short = Trace(
        trace.time_s[:1000],
        trace.angle_rad[:1000],
        "short",
        trace.metadata,
        legs={
            n: LegRecord(
                n,
                *(getattr(leg, f)[:1000] for f in ("vertical_force_n", "cop_m", "ankle_torque_nm")),
                leg.columns,
            )
            for n, leg in trace.legs.items()
        },
    )
    assert "Fourier frequencies; expected at least 20" in leg_report(short)["unavailable"]
