"""Readers of recorded sway (stance_jax.io): synthetic files with known angles, bad files, and
the real recordings in ../shared/data (skipped when absent)."""

import pathlib
import warnings

import numpy as np
import pytest

from stance_jax import io
from stance_jax.io import TraceError

G = 9.81
FORCEPLATE_HEADER = (
    "time (s)",
    "dominant Fap (N)",
    "dominant Fvert (N)",
    "dominant CPap (m)",
    "non-dominant Fap (N)",
    "non-dominant Fvert (N)",
    "non-dominant CPap (m)",
)
MOCAP_HEADER = (
    "Time",
    "COG_X",
    "COG_Y",
    "COG_Z",
    "R.Ankle_X",
    "R.Ankle_Y",
    "R.Ankle_Z",
    "L.Ankle_X",
    "L.Ankle_Y",
    "L.Ankle_Z",
)


# ------------------------------------------------------- builders (also used by the property tests)


def write_table(path, header, rows, delimiter=",", fmt="%.10g"):
    path = pathlib.Path(path)
    lines = [delimiter.join(header)] + [
        delimiter.join(fmt % v for v in row) for row in np.atleast_2d(rows)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def sway(t, seed=0, amplitude=3e-3):
    """A known smooth CoM AP trajectory (m) and its exact second derivative: five sines
    below 1 Hz."""
    rng = np.random.default_rng(seed)
    f = np.array([0.05, 0.13, 0.31, 0.55, 0.9])
    a = amplitude * np.array([1.0, 0.7, 0.4, 0.17, 0.07])
    phase = rng.uniform(0, 2 * np.pi, 5)
    s = np.sin(2 * np.pi * f * t[:, None] + phase)
    return 0.04 + s @ a, -(s * (2 * np.pi * f) ** 2) @ a


def forceplate_rows(t, x, acc, mass=72.0, height=1.70, force_sign=-1.0):
    """Dual-plate table of an inverted pendulum following x(t): m x'' = F, CoP = x - (h/g) x''."""
    h = 0.55 * height - 0.039 * height
    force = mass * acc
    cop = x - h / G * acc
    share = 0.56 + 0.02 * np.sin(0.3 * t)
    fv1, fv2 = share * mass * G, (1 - share) * mass * G
    cp1 = cop + 0.012
    cp2 = (cop * mass * G - cp1 * fv1) / fv2
    shear = force_sign * force
    return np.column_stack([t, 0.6 * shear, fv1, cp1, 0.4 * shear, fv2, cp2])


def mocap_rows(t, angle, length=0.88, ankle_x=0.155, scale=1.0):
    """Marker table whose sagittal angle is exactly ``angle`` (COG at ``length`` from the mean
    ankle)."""
    n = len(t)
    ankle_r = np.column_stack([np.full(n, ankle_x - 0.005), np.full(n, 0.0705), np.full(n, 0.115)])
    ankle_l = np.column_stack([np.full(n, ankle_x + 0.005), np.full(n, 0.0685), np.full(n, -0.114)])
    mid = (ankle_r + ankle_l) / 2
    cog = np.column_stack(
        [mid[:, 0] + length * np.sin(angle), mid[:, 1] + length * np.cos(angle), np.full(n, 0.002)]
    )
    return np.column_stack([t, scale * cog, scale * ankle_r, scale * ankle_l])


def write_c3d(
    path,
    frames=400,
    rate=100.0,
    unit="mm",
    angle=None,
    analog=None,
    analog_rate=None,
    labels=("COG", "R.Ankle", "L.Ankle"),
    invalid=(),
):
    """A C3D file (ezc3d) with COG and ankle points (X forward, Z up) whose sagittal angle is
    ``angle`` (frames,), and optional analog channels ``analog = {label: (values, unit)}``."""
    import ezc3d

    scale = {"m": 1.0, "mm": 1000.0}[unit]
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [unit]
    angle = np.zeros(frames) if angle is None else angle
    points = np.zeros((4, len(labels), frames))
    points[3] = 1.0
    points[0, 1], points[2, 1], points[1, 1] = 0.150, 0.070, 0.11
    points[0, 2], points[2, 2], points[1, 2] = 0.160, 0.068, -0.11
    points[0, 0] = 0.155 + 0.9 * np.sin(angle)
    points[2, 0] = 0.069 + 0.9 * np.cos(angle)
    points[:3] *= scale
    for marker, frame in invalid:
        points[:3, marker, frame] = np.nan
    c3d["data"]["points"] = points
    if analog:
        c3d["parameters"]["ANALOG"]["RATE"]["value"] = [analog_rate]
        c3d["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(analog)
        c3d["parameters"]["ANALOG"]["UNITS"]["value"] = tuple(u for _, u in analog.values())
        c3d["data"]["analogs"] = np.array([v for v, _ in analog.values()])[None]
    c3d.write(str(path))
    return pathlib.Path(path)


# ---------------------------------------------------------------- CSV


def test_csv_round_trip_and_degrees(tmp_path):
    t = np.arange(500) / 100.0
    angle = 0.01 * np.exp(-0.05 * t) * np.cos(6.5 * t)
    trace = io.read_csv_trace(io.write_csv_trace(io.Trace(t, angle, "made"), tmp_path / "a.csv"))
    np.testing.assert_array_equal(trace.angle_rad, angle)
    np.testing.assert_allclose(trace.time_s, t, rtol=0, atol=1e-12)
    assert trace.sample_rate == pytest.approx(100.0) and trace.metadata["lowpass_hz"] is None
    with pytest.raises(FileExistsError):
        io.write_csv_trace(trace, tmp_path / "a.csv")
    write_table(
        tmp_path / "d.tsv",
        ("angle_deg", "time_s"),
        np.column_stack([np.degrees(angle), t]),
        "\t",
        "%.15g",
    )
    np.testing.assert_allclose(
        io.read_trace(tmp_path / "d.tsv").angle_rad, angle, rtol=0, atol=1e-15
    )


def test_csv_irregular_time_is_interpolated_to_the_median_step(tmp_path):
    k = np.arange(400)
    t = k / 100.0 + 0.003 * np.sin(0.7 * k)  # jitter 30 % of a step
    write_table(
        tmp_path / "j.csv",
        ("time_s", "angle_rad"),
        np.column_stack([t, 0.02 * np.sin(1.3 * t)]),
        fmt="%.15g",
    )
    trace = io.read_csv_trace(tmp_path / "j.csv")
    step = np.diff(trace.time_s)
    assert trace.metadata["irregular_time_interpolated"]
    np.testing.assert_allclose(step, np.median(np.diff(t)), rtol=1e-9)
    np.testing.assert_allclose(
        trace.angle_rad, 0.02 * np.sin(1.3 * trace.time_s), rtol=0, atol=2e-6
    )


def test_lowpass_is_zero_phase_and_resampling_anti_aliases(tmp_path):
    t = np.arange(4000) / 200.0
    slow, fast = 0.01 * np.sin(2 * np.pi * 0.2 * t), 0.002 * np.sin(2 * np.pi * 30 * t)
    write_table(
        tmp_path / "f.csv", ("time_s", "angle_rad"), np.column_stack([t, slow + fast]), fmt="%.15g"
    )
    filtered = io.read_csv_trace(tmp_path / "f.csv", lowpass_hz=5.0)
    inner = slice(200, -200)  # away from the filter's end transients
    assert (
        np.abs(filtered.angle_rad - slow)[inner].max() < 1e-3 * 0.002 * 10
    )  # 30 Hz gone, 0.2 Hz unshifted
    down = io.read_csv_trace(tmp_path / "f.csv", sample_rate=50.0)
    assert down.sample_rate == pytest.approx(50.0) and down.metadata["anti_alias"]
    assert down.metadata["lowpass_hz"] == pytest.approx(20.0)
    # 30 Hz would alias to 20 Hz at 50 Hz sampling; the 20 Hz anti-alias filter (order 4) removes
    # most of it
    alias = down.angle_rad - 0.01 * np.sin(2 * np.pi * 0.2 * down.time_s)
    assert np.abs(alias[50:-50]).max() < 0.6 * 0.002


@pytest.mark.parametrize("mode", ["constant", "linear"])
def test_detrend(tmp_path, mode):
    t = np.arange(1000) / 100.0
    angle = 0.03 + 0.002 * t + 0.004 * np.sin(2 * np.pi * 0.5 * t)
    write_table(
        tmp_path / "t.csv", ("time_s", "angle_rad"), np.column_stack([t, angle]), fmt="%.15g"
    )
    trace = io.read_trace(tmp_path / "t.csv", detrend=mode)
    slope, mean = np.polyfit(trace.time_s - trace.time_s.mean(), trace.angle_rad, 1)
    assert abs(mean) < 1e-12
    original = np.polyfit(t - t.mean(), angle, 1)[0]
    assert abs(slope) < 1e-12 if mode == "linear" else slope == pytest.approx(original, rel=1e-9)
    assert trace.metadata["detrend"] == mode


def _csv(tmp_path, t, angle, column="angle_rad", name="bad.csv"):
    return write_table(tmp_path / name, ("time_s", column), np.column_stack([t, angle]))


@pytest.mark.parametrize(
    "case, pattern",
    [
        ("repeated", r"'time_s', line 12: time repeats"),
        ("backwards", r"'time_s', line 12: time goes backwards"),
        (
            "nan",
            r"column 'angle_rad' has 2 missing .*; line 22: a gap of 0\.03 s "
            r"\(pass max_gap_s >= 0\.03",
        ),
        (
            "nan_at_end",
            r"'angle_rad' has 2 missing .*; line 101: a gap at the start or end .* "
            r"cannot be bridged",
        ),
        (
            "degrees",
            r"column 'angle_rad', line 13: angle 0\.5.* labelled radians but looks like degrees",
        ),
        ("short", r"10 samples; at least 32"),
        ("gap", r"time jumps from 0\.49 to 0\.8 s between line 51 and line 52"),
        ("nyquist", r"lowpass_hz=60 is not below the Nyquist frequency 50 Hz"),
    ],
)
def test_csv_bad_files_name_file_column_and_line(tmp_path, case, pattern):
    t, angle = np.arange(100) / 100.0, 0.01 * np.sin(np.arange(100) / 10)
    options = {}
    if case == "repeated":
        t[10] = t[9]
    elif case == "backwards":
        t[10] = t[9] - 0.005
    elif case == "nan":
        angle[[20, 21, 60]] = np.nan
        angle[60] = 0.0
    elif case == "nan_at_end":
        angle[[50, 99]] = np.nan
    elif case == "degrees":
        angle = np.degrees(angle)  # first |value| > 0.5 at row 11, line 13
    elif case == "short":
        t, angle = t[:10], angle[:10]
    elif case == "gap":
        t[50:] += 0.3
    elif case == "nyquist":
        options = {"lowpass_hz": 60.0}
    path = _csv(tmp_path, t, angle)
    with pytest.raises(TraceError, match=pattern) as error:
        io.read_csv_trace(path, **options)
    assert str(path) in str(error.value)


def test_csv_nan_gap_bridged_when_allowed(tmp_path):
    t = np.arange(100) / 100.0
    angle = 0.01 + 0.001 * t
    angle[40:43] = np.nan
    path = _csv(tmp_path, t, angle)
    with pytest.warns(
        UserWarning, match=r"'angle_rad': bridged 3 missing value\(s\) \(first at line 42\)"
    ):
        trace = io.read_csv_trace(path, max_gap_s=0.05)
    np.testing.assert_allclose(trace.angle_rad, 0.01 + 0.001 * t, atol=1e-12)


@pytest.mark.parametrize(
    "header, body, pattern",
    [
        (
            "time_s,angle",
            "0,1\n",
            r"needs exactly one of the columns \['angle_rad', 'angle_deg'\], found neither "
            r"\(units are never guessed",
        ),
        ("time_s,angle_rad,angle_deg", "0,1,2\n", r"found both"),
        ("t,angle_rad", "0,1\n", r"missing column\(s\) \['time_s'\]"),
        (
            "time_s,angle_rad",
            "0,0.1\n0.01,abc\n",
            r"line 3, column 'angle_rad': 'abc' is not a number",
        ),
        ("time_s,angle_rad", "0,0.1\n0.01\n", r"line 3 has 1 fields, the header has 2"),
        ("time_s,time_s", "0,0\n", r"\['time_s'\] appear more than once"),
        ("", "", r"empty file"),
    ],
)
def test_csv_malformed_tables(tmp_path, header, body, pattern):
    path = tmp_path / "m.csv"
    path.write_text(header + "\n" + body)
    with pytest.raises(TraceError, match=pattern):
        io.read_csv_trace(path)


# ---------------------------------------------------------------- motion capture


def test_mocap_synthetic_markers_give_the_known_angle(tmp_path):
    t = np.arange(3000) / 100.0
    angle = 0.07 + 0.005 * np.sin(2 * np.pi * 0.1 * t)
    path = write_table(tmp_path / "m.csv", MOCAP_HEADER, mocap_rows(t, angle), fmt="%.12g")
    trace = io.read_trace(path, lowpass_hz=None)
    assert trace.metadata["format"] == "mocap"
    assert trace.metadata["com_height_m"] == pytest.approx(0.88 * np.cos(angle).mean())
    np.testing.assert_allclose(trace.angle_rad, angle, rtol=0, atol=1e-10)
    in_mm = write_table(
        tmp_path / "mm.csv", MOCAP_HEADER, mocap_rows(t, angle, scale=1000.0), fmt="%.12g"
    )
    with pytest.raises(TraceError, match=r"877\.8 m above the ankles .* check length_unit='m'"):
        io.read_mocap(in_mm)
    np.testing.assert_allclose(
        io.read_mocap(in_mm, length_unit="mm", lowpass_hz=None).angle_rad, angle, atol=1e-10
    )
    with pytest.raises(TraceError, match=r"0\.06155 m above the ankles .* and the vertical axis"):
        io.read_mocap(path, forward_axis="Y", vertical_axis="X")
    fallen = write_table(tmp_path / "f.csv", MOCAP_HEADER, mocap_rows(t, angle + 0.6 * (t > 10)))
    with pytest.raises(
        TraceError, match=r"angle from COG and R.Ankle\+L.Ankle, line 1003: angle 0\.67 rad"
    ):
        io.read_mocap(fallen)
    with pytest.raises(TraceError, match=r"missing column\(s\) \['L.Ankle_X', 'L.Ankle_Y'\]"):
        io.read_mocap(
            write_table(tmp_path / "r.csv", MOCAP_HEADER[:7], mocap_rows(t, angle)[:, :7])
        )


def test_mocap_real_recording(shared_data):
    trace = io.read_trace(shared_data / "mocap" / "bmc_posture_quiet_standing.csv")
    degrees = np.degrees(trace.angle_rad)
    assert trace.metadata["format"] == "mocap" and trace.sample_rate == pytest.approx(100.0)
    assert len(trace.time_s) == 6000
    assert degrees.mean() == pytest.approx(4.2, abs=0.05)  # data README: mean about 4.2 deg
    assert degrees.std() == pytest.approx(0.27, abs=0.01)  # data README: SD about 0.27 deg
    assert trace.metadata["com_height_m"] == pytest.approx(0.88, abs=0.01)


# ---------------------------------------------------------------- force plates


@pytest.fixture(scope="module")
def synthetic_forceplate(tmp_path_factory):
    folder = tmp_path_factory.mktemp("forceplate")
    t = np.arange(6001) / 100.0
    x, acc = sway(t)
    path = write_table(
        folder / "control_3_trial_1.tsv",
        FORCEPLATE_HEADER,
        forceplate_rows(t, x, acc),
        "\t",
        "%.9f",
    )
    (folder / "heights_m.tsv").write_text("control_3\t1.700000\ncontrol_30\t1.200000\n")
    return path, t, x


def test_forceplate_recovers_a_known_com_trajectory(synthetic_forceplate):
    path, t, x = synthetic_forceplate
    h = 0.55 * 1.70 - 0.039 * 1.70
    trace = io.read_trace(
        path, ankle_ap_m=0.0
    )  # height from heights_m.tsv: control_3, not control_30
    meta = trace.metadata
    assert meta["format"] == "forceplate" and meta["height_source"] == "heights_m.tsv"
    assert meta["height_m"] == 1.70 and meta["com_height_m"] == pytest.approx(h)
    assert meta["mass_kg"] == pytest.approx(72.0, rel=1e-6)  # mean vertical force / g
    truth = np.arctan2(np.interp(trace.time_s, t, x), h)
    # the default removes the force's mean, here the body's own m (v_end - v_start) / T: 2e-3 SD of
    # error
    velocity = np.gradient(x, t)
    assert meta["force_offset_n"] == pytest.approx(
        72.0 * (velocity[-1] - velocity[0]) / 60.0, rel=0.1
    )
    assert np.abs(trace.angle_rad - truth).max() < 3e-3 * truth.std()
    exact = io.read_trace(path, ankle_ap_m=0.0, force_offset=None)  # the integration alone
    assert (
        np.abs(exact.angle_rad - np.arctan2(np.interp(exact.time_s, t, x), h)).max()
        < 1e-3 * truth.std()
    )
    assert meta["trimmed_start_s"] < 1.0 and meta["trimmed_end_s"] < 1.0
    assert meta["force_cop_com_correlation"] > 0.99


def test_forceplate_zero_point_com_function():
    t = np.linspace(0, 20, 2001)
    x, acc = sway(t, seed=3)
    cop = x - 0.85 / G * acc
    keep, com, zeros = io.zero_point_com(t, acc, cop)
    assert zeros.size > 10 and np.all(np.abs(np.interp(zeros, t, acc)) < 1e-4)
    np.testing.assert_allclose(
        com, x[keep], rtol=0, atol=1e-3 * x.std()
    )  # trapezoid error ~ (w dt)^2 / 12
    with pytest.raises(TraceError, match="crosses zero 0 time"):
        io.zero_point_com(t, np.ones_like(t), cop)


def test_forceplate_defaults_and_options(synthetic_forceplate, tmp_path):
    path, t, x = synthetic_forceplate
    centred = io.read_forceplate(path)
    assert (
        centred.metadata["ankle_reference"] == "mean CoM" and abs(centred.angle_rad.mean()) < 1e-4
    )
    given = io.read_forceplate(path, height_m=1.9, ankle_ap_m=0.0)
    assert given.metadata["height_source"] == "height_m"
    assert given.metadata["com_height_m"] == pytest.approx(0.511 * 1.9)
    with pytest.warns(UserWarning, match=r"differs by more than 10 %"):
        assert io.read_forceplate(path, mass_kg=90.0).metadata[
            "mass_from_force_kg"
        ] == pytest.approx(72.0)
    with pytest.warns(UserWarning, match=r"pulls the CoM away from the CoP .* force_sign=1.0"):
        io.read_forceplate(path, force_sign=1.0)
    rows = np.loadtxt(path, skiprows=1)
    lonely = write_table(tmp_path / "subject_9.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")
    with pytest.raises(
        TraceError, match=r"subject_9.tsv: the subject's height is needed .* pass height_m"
    ):
        io.read_forceplate(lonely)
    rows[3000:3100, [2, 5]] = 1.0  # steps off
    off = write_table(tmp_path / "off.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")
    with pytest.raises(TraceError, match=r"below a fifth of its median .*stepping off"):
        io.read_forceplate(off, height_m=1.7)
    with pytest.raises(TraceError, match=r"missing column\(s\) \['non-dominant CPap \(m\)'\]"):
        io.read_forceplate(
            write_table(tmp_path / "c.tsv", FORCEPLATE_HEADER[:6], rows[:, :6], "\t"), height_m=1.7
        )


@pytest.fixture(scope="module")
def real_forceplate(shared_data):
    files = sorted((shared_data / "forceplate").glob("control_*_trial_*.tsv"))
    assert len(files) == 30
    return {f.stem: io.read_trace(f) for f in files}


def test_forceplate_real_recordings_are_plausible(real_forceplate):
    for name, trace in real_forceplate.items():
        meta = trace.metadata
        sd_deg = np.degrees(trace.angle_rad.std())
        assert 0.05 < sd_deg < 1.5, name  # tenths of a degree (measured 0.11-0.72)
        assert 40 < meta["mass_kg"] < 110, name
        assert meta["sd_com_m"] < meta["sd_cop_m"], name  # the CoP oscillates about the CoM
        assert abs(meta["mean_cop_minus_com_m"]) < 1e-3, (
            name
        )  # on average the CoM lies over the CoP
        assert meta["force_cop_com_correlation"] > 0.8, (
            name
        )  # inverted pendulum: F = m g (x - cop) / h
        assert trace.time_s[-1] - trace.time_s[0] > 55, name
    # the three trials of a subject share one body mass (same person, same day)
    masses = {
        s: [real_forceplate[f"{s}_trial_{k}"].metadata["mass_kg"] for k in range(3)]
        for s in {n.rsplit("_trial_", 1)[0] for n in real_forceplate}
    }
    for subject, values in masses.items():
        assert np.ptp(values) < 0.01 * np.mean(values), subject  # measured: within 0.07 kg


# ---------------------------------------------------------------- C3D


def test_c3d_markers_and_analog_channels(tmp_path):
    frames = 500
    t = np.arange(frames) / 100.0
    angle = 0.05 + 0.01 * np.sin(2 * np.pi * 0.3 * t)
    markers = io.read_trace(write_c3d(tmp_path / "m.c3d", frames, angle=angle), lowpass_hz=None)
    assert markers.metadata["from"] == "markers"
    assert markers.metadata["com_height_m"] == pytest.approx(0.9 * np.cos(angle).mean(), rel=1e-6)
    np.testing.assert_allclose(markers.angle_rad, angle, rtol=0, atol=1e-6)  # float32 points in mm
    np.testing.assert_allclose(markers.time_s, t, atol=1e-12)
    t_analog = np.arange(frames * 10) / 1000.0
    in_degrees = np.degrees(0.02 * np.sin(2 * np.pi * 0.3 * t_analog))
    path = write_c3d(
        tmp_path / "a.c3d",
        frames,
        angle=angle,
        analog={"angle_deg": (in_degrees, "deg")},
        analog_rate=1000.0,
    )
    analog = io.read_c3d(path, lowpass_hz=None)
    assert analog.metadata["from"] == "analog" and analog.sample_rate == pytest.approx(1000.0)
    np.testing.assert_allclose(analog.angle_rad, np.radians(in_degrees), atol=1e-7)
    assert io.read_c3d(path, use="markers").metadata["from"] == "markers"
    labelled = write_c3d(
        tmp_path / "u.c3d",
        frames,
        analog={"sway": (in_degrees, "deg"), "emg": (in_degrees, "V")},
        analog_rate=1000.0,
    )
    np.testing.assert_allclose(
        io.read_c3d(labelled, angle_channel="sway", lowpass_hz=None).angle_rad,
        np.radians(in_degrees),
        atol=1e-7,
    )
    with pytest.raises(TraceError, match=r"channel 'emg' has unit 'v'.* never guessed"):
        io.read_c3d(labelled, angle_channel="emg")
    mislabelled = write_c3d(
        tmp_path / "r.c3d", frames, analog={"angle_rad": (in_degrees, "rad")}, analog_rate=1000.0
    )
    with pytest.raises(
        TraceError,
        match=r"analog channel 'angle_rad', analog sample 241: .*degrees labelled radians",
    ):
        io.read_c3d(mislabelled)


def test_c3d_bad_files(tmp_path):
    with pytest.raises(TraceError, match=r"no point\(s\) \['L.Ankle'\]"):
        io.read_c3d(write_c3d(tmp_path / "a.c3d", labels=("COG", "R.Ankle", "LANK")))
    with pytest.raises(
        TraceError, match=r"column 'COG_X' has 1 missing .*; frame 101: a gap of 0\.02 s"
    ):
        io.read_c3d(write_c3d(tmp_path / "b.c3d", invalid=[(0, 100)]))
    with pytest.raises(TraceError, match=r"20 samples; at least 32"):
        io.read_c3d(write_c3d(tmp_path / "c.c3d", frames=20))
    good = (tmp_path / "b.c3d").read_bytes()
    (tmp_path / "d.c3d").write_bytes(good[:512])
    with pytest.raises(TraceError, match=r"d.c3d: not a readable C3D file"):
        io.read_c3d(tmp_path / "d.c3d")
    (tmp_path / "e.c3d").write_bytes(b"")
    with pytest.raises(TraceError, match="not a readable C3D"):
        io.read_trace(tmp_path / "e.c3d")


# ---------------------------------------------------------------- read_trace


def test_read_trace_infers_the_format_or_says_why_not(tmp_path, synthetic_forceplate):
    t = np.arange(100) / 100.0
    assert io.infer_format(_csv(tmp_path, t, 0 * t, name="a.txt")) == "csv"
    assert (
        io.infer_format(write_table(tmp_path / "m.csv", MOCAP_HEADER, mocap_rows(t, 0 * t)))
        == "mocap"
    )
    assert io.infer_format(synthetic_forceplate[0]) == "forceplate"
    assert io.infer_format(tmp_path / "anything.C3D") == "c3d"
    both = write_table(
        tmp_path / "both.csv",
        ("time_s", "angle_rad") + MOCAP_HEADER,
        np.column_stack([t, 0 * t, mocap_rows(t, 0 * t)]),
    )
    with pytest.raises(
        TraceError, match=r"matches several formats \['csv', 'mocap'\]; pass format="
    ):
        io.read_trace(both)
    assert io.read_trace(both, format="csv").metadata["format"] == "csv"
    with pytest.raises(TraceError, match="matches no format"):
        io.read_trace(write_table(tmp_path / "x.csv", ("a", "b"), np.zeros((40, 2))))
    with pytest.raises(ValueError, match="format must be one of"):
        io.read_trace(both, format="xlsx")
    with pytest.raises(TraceError, match="cannot read file"):
        io.read_trace(tmp_path / "absent.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert io.read_trace(both, format="mocap", lowpass_hz=5.0).metadata["lowpass_hz"] == 5.0
