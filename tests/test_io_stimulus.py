"""Traces that carry their stimulus (stance_jax.io.stimulus_columns): stimulus columns of a CSV
trace, separate stimulus files for every reader, their conditioning beside the angle, and each
refusal with its message."""

import numpy as np
import pytest

from stance_jax import io
from stance_jax.io import StimulusRecord, TraceError
from test_io import FORCEPLATE_HEADER, MOCAP_HEADER, forceplate_rows, mocap_rows, sway, write_c3d

RATE = 100.0
T = np.arange(2000) / RATE  # 20 s
ANGLE = 0.01 * np.sin(2 * np.pi * 0.3 * T) + 0.002 * np.sin(2 * np.pi * 0.07 * T)


def table(path, header, *columns):
    """A comma-separated table with 17 significant digits, so values read back exactly."""
    np.savetxt(
        path,
        np.column_stack(columns),
        delimiter=",",
        header=",".join(header),
        comments="",
        fmt="%.17g",
    )
    return path


def stimulus_signal(t, seed=0):
    """A stimulus of a few sines (values, in the file's unit), not constant anywhere."""
    rng = np.random.default_rng(seed)
    return 1.5 * np.sin(2 * np.pi * 0.21 * t + rng.uniform(0, 6)) + 0.4 * np.sin(2 * np.pi * t)


def one_line_refusal(call, pattern):
    with pytest.raises(TraceError, match=pattern) as caught:
        call()
    assert "\n" not in str(caught.value)


# ------------------------------------------------------------- columns of the CSV trace


@pytest.mark.parametrize(
    "column, kind",
    [
        ("torque_Nm", "torque"),
        ("surface_tilt_rad", "surface"),
        ("surface_tilt_deg", "surface"),
        ("visual_tilt_rad", "visual"),
        ("visual_tilt_deg", "visual"),
    ],
)
def test_csv_stimulus_column_round_trips(tmp_path, column, kind):
    raw = stimulus_signal(T) * (0.02 if column.endswith("_rad") else 1.0)
    path = table(tmp_path / "p.csv", ("time_s", "angle_rad", column), T, ANGLE, raw)
    trace = io.read_trace(path)
    si = np.radians(raw) if column.endswith("_deg") else raw
    assert trace.stimulus.kind == kind and trace.stimulus.column == column
    np.testing.assert_array_equal(trace.stimulus.values, si)
    np.testing.assert_array_equal(trace.angle_rad, ANGLE)
    info = trace.metadata["stimulus"]
    assert (info["kind"], info["column"], info["lowpass_hz"], info["detrend"]) == (
        kind,
        column,
        None,
        None,
    )
    assert info["unit_in_file"] == {"torque": "N m"}.get(kind, column[-3:])
    assert trace.stimulus.unit == ("N m" if kind == "torque" else "rad")
    again = io.read_trace(io.write_csv_trace(trace, tmp_path / "written.csv"))
    np.testing.assert_array_equal(again.stimulus.values, si)
    assert again.stimulus.kind == kind
    assert again.stimulus.column == {"torque": "torque_Nm"}.get(kind, f"{kind}_tilt_rad")


def test_a_trace_without_stimulus_has_none(tmp_path):
    trace = io.read_trace(table(tmp_path / "q.csv", ("time_s", "angle_deg"), T, np.degrees(ANGLE)))
    assert trace.stimulus is None and "stimulus" not in trace.metadata


def test_stimulus_follows_upsampling_as_numpy_interpolates(tmp_path):
    raw = stimulus_signal(T)
    path = table(tmp_path / "u.csv", ("time_s", "angle_rad", "torque_Nm"), T, ANGLE, raw)
    trace = io.read_trace(path, sample_rate=160.0)
    assert trace.metadata["resampled"] and trace.metadata["stimulus"]["lowpass_hz"] is None
    np.testing.assert_allclose(
        trace.stimulus.values, np.interp(trace.time_s, T, raw), rtol=0, atol=1e-12
    )


def test_stimulus_gets_the_angles_filter_so_their_ratio_is_undistorted(tmp_path):
    """Downsampling to 25 Hz low-passes both at 10 Hz (anti-alias): content at 8 Hz is attenuated
    alike in both, so angle / stimulus keeps its value at every frequency."""
    shape = np.sin(2 * np.pi * 0.2 * T) + 0.5 * np.sin(2 * np.pi * 8.0 * T)
    path = table(
        tmp_path / "d.csv", ("time_s", "angle_rad", "surface_tilt_rad"), T, 0.01 * shape, shape
    )
    trace = io.read_trace(path, sample_rate=25.0)
    info = trace.metadata["stimulus"]
    assert trace.metadata["lowpass_hz"] == info["lowpass_hz"] == pytest.approx(10.0)
    assert "zero-phase" in info["treatment"] and "not detrended" in info["treatment"]
    np.testing.assert_allclose(trace.angle_rad, 0.01 * trace.stimulus.values, rtol=0, atol=1e-15)
    slow = np.sin(2 * np.pi * 0.2 * trace.time_s)
    left = np.abs(trace.stimulus.values - slow)[25:-25]  # 8 Hz at 10 Hz cut-off: |H|^2 = 0.85
    assert 0.2 < left.max() < 0.5


def test_tilt_is_not_detrended_with_the_angle(tmp_path):
    tilt = 0.03 + 0.001 * T + 0.01 * np.sin(2 * np.pi * 0.4 * T)
    path = table(tmp_path / "l.csv", ("time_s", "angle_rad", "surface_tilt_rad"), T, ANGLE, tilt)
    for mode in ("constant", "linear"):
        trace = io.read_trace(path, detrend=mode)
        assert trace.metadata["detrend"] == mode and trace.metadata["stimulus"]["detrend"] is None
        assert abs(trace.angle_rad.mean()) < 1e-15
        np.testing.assert_array_equal(trace.stimulus.values, tilt)


def test_stimulus_kind_picks_one_of_several_kinds(tmp_path):
    path = table(
        tmp_path / "k.csv",
        ("time_s", "angle_rad", "torque_Nm", "visual_tilt_deg"),
        T,
        ANGLE,
        stimulus_signal(T, 1),
        stimulus_signal(T, 2),
    )
    trace = io.read_trace(path, stimulus_kind="visual")
    np.testing.assert_array_equal(trace.stimulus.values, np.radians(stimulus_signal(T, 2)))


# ------------------------------------------------------------- separate stimulus files


def test_pass_band_sinusoid_keeps_amplitude_and_phase(tmp_path):
    """Motion capture (10 Hz low-pass by default) with a 1 Hz surface tilt in a separate file:
    the zero-phase filter passes it with gain 1 / (1 + (1/10)^8) and no phase."""
    trace_path = tmp_path / "m.csv"
    trace_path.write_text(
        ",".join(MOCAP_HEADER)
        + "\n"
        + "\n".join(",".join(f"{v:.12g}" for v in row) for row in mocap_rows(T, ANGLE))
        + "\n"
    )
    tilt = 0.02 * np.sin(2 * np.pi * 1.0 * T + 0.3)
    stimulus = table(tmp_path / "s.csv", ("time_s", "surface_tilt_rad"), T, tilt)
    trace = io.read_trace(trace_path, stimulus=stimulus)
    assert trace.metadata["format"] == "mocap"
    assert trace.metadata["stimulus"]["lowpass_hz"] == trace.metadata["lowpass_hz"] == 10.0
    inner = slice(200, -200)  # away from the filter's end transients
    t = trace.time_s[inner]
    basis = np.column_stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)])
    (s, c), *_ = np.linalg.lstsq(basis, trace.stimulus.values[inner], rcond=None)
    assert np.hypot(s, c) == pytest.approx(0.02 / (1 + 0.1**8), rel=1e-6)
    assert np.arctan2(c, s) == pytest.approx(0.3, abs=1e-6)


def test_separate_file_is_interpolated_onto_the_trace_grid(tmp_path):
    trace_path = table(tmp_path / "t.csv", ("time_s", "angle_rad"), T, ANGLE)
    coarse = np.arange(-1.0, 21.0, 1 / 40)
    raw = stimulus_signal(coarse)
    stimulus = table(tmp_path / "s.csv", ("time_s", "torque_Nm"), coarse, raw)
    trace = io.read_trace(trace_path, format="csv", stimulus=stimulus, stimulus_kind="torque")
    np.testing.assert_allclose(
        trace.stimulus.values, np.interp(trace.time_s, coarse, raw), rtol=0, atol=1e-12
    )
    assert trace.metadata["stimulus"]["source"] == str(stimulus)
    fine = np.arange(0, 20.0, 1 / 1000)  # faster than the trace: anti-aliased at 0.4 x 100 Hz
    fast = table(tmp_path / "f.csv", ("time_s", "torque_Nm"), fine, stimulus_signal(fine))
    info = io.read_trace(trace_path, stimulus=fast).metadata["stimulus"]
    assert info["anti_alias"] and info["lowpass_hz"] == pytest.approx(40.0)


def test_forceplate_cropping_keeps_the_stimulus_aligned(tmp_path):
    t = np.arange(6001) / RATE
    x, acc = sway(t)
    rows = forceplate_rows(t, x, acc)
    plates = tmp_path / "plates.tsv"
    plates.write_text(
        "\t".join(FORCEPLATE_HEADER)
        + "\n"
        + "\n".join("\t".join(f"{v:.9f}" for v in row) for row in rows)
        + "\n"
    )
    raw = np.random.default_rng(3).normal(size=t.size)  # any sample out of place shows
    stimulus = table(tmp_path / "push.csv", ("time_s", "torque_Nm"), t, raw)
    trace = io.read_trace(plates, height_m=1.70, lowpass_hz=None, stimulus=stimulus)
    assert trace.metadata["trimmed_start_s"] > 0 and trace.metadata["trimmed_end_s"] > 0
    first = int(round(trace.time_s[0] * RATE))
    np.testing.assert_allclose(trace.stimulus.values, raw[first : first + len(trace.time_s)])
    np.testing.assert_allclose(trace.time_s, t[first : first + len(trace.time_s)], atol=1e-12)


def test_c3d_with_a_stimulus_file(tmp_path):
    frames = 400
    t = np.arange(frames) / RATE
    path = write_c3d(tmp_path / "m.c3d", frames, angle=0.02 * np.sin(2 * np.pi * 0.3 * t))
    raw = stimulus_signal(t)
    stimulus = table(tmp_path / "v.csv", ("time_s", "visual_tilt_deg"), t, raw)
    trace = io.read_c3d(path, lowpass_hz=None, stimulus=stimulus)
    assert trace.stimulus.kind == "visual"
    np.testing.assert_allclose(trace.stimulus.values, np.radians(raw), rtol=0, atol=1e-12)


# ------------------------------------------------------------- refusals


def test_constant_stimulus_is_refused(tmp_path):
    flat = table(tmp_path / "flat.csv", ("time_s", "angle_rad", "torque_Nm"), T, ANGLE, 0 * T)
    one_line_refusal(
        lambda: io.read_trace(flat),
        r"flat.csv: column 'torque_Nm' is constant \(0 N m\) from t = 0 to 19.99 s: "
        r"no perturbation; expected a varying stimulus",
    )
    trace_path = table(tmp_path / "t.csv", ("time_s", "angle_rad"), T, ANGLE)
    longer = np.arange(-5.0, 20.0, 0.01)
    outside = table(  # it varies only before the trace starts
        tmp_path / "s.csv", ("time_s", "surface_tilt_deg"), longer, 2.0 + np.minimum(longer, 0)
    )
    one_line_refusal(
        lambda: io.read_trace(trace_path, stimulus=outside),
        r"s.csv: column 'surface_tilt_deg' is constant \(0.0349066 rad\) from t = 0",
    )


@pytest.mark.parametrize("cell", ["nan", "", "inf"])
def test_non_finite_stimulus_is_refused(tmp_path, cell):
    path = table(
        tmp_path / "n.csv", ("time_s", "angle_rad", "surface_tilt_rad"), T, ANGLE, 0.01 * T
    )
    lines = path.read_text().split("\n")
    lines[10] = lines[10].rsplit(",", 1)[0] + "," + cell  # file line 11
    path.write_text("\n".join(lines))
    shown = "inf" if cell == "inf" else "nan"
    one_line_refusal(
        lambda: io.read_trace(path, max_gap_s=1.0),
        rf"n.csv: column 'surface_tilt_rad', line 11: {shown} \(1 such value\(s\)\); "
        "expected a finite number",
    )


def test_stimulus_of_another_length_is_refused():
    one_line_refusal(
        lambda: io.Trace(T, ANGLE, "made.csv", {}, StimulusRecord("torque", np.ones(5), "push")),
        r"made.csv: stimulus column 'push' has 5 samples, the angle 2000; expected one",
    )


def test_stimulus_file_that_does_not_cover_the_trace_is_refused(tmp_path):
    trace_path = table(tmp_path / "t.csv", ("time_s", "angle_rad"), T, ANGLE)
    short = np.arange(0.5, 10.0, 0.01)
    stimulus = table(tmp_path / "short.csv", ("time_s", "torque_Nm"), short, stimulus_signal(short))
    one_line_refusal(
        lambda: io.read_trace(trace_path, stimulus=stimulus),
        r"short.csv: column 'time_s' spans 0.5 to 9.99 s, the trace 0 to 19.99 s; expected a "
        r"stimulus that covers the whole trace",
    )


@pytest.mark.parametrize(
    "fault, line, what", [("repeat", 52, "repeats"), ("swap", 53, "goes backwards")]
)
def test_stimulus_file_whose_time_does_not_increase_is_refused(tmp_path, fault, line, what):
    trace_path = table(tmp_path / "t.csv", ("time_s", "angle_rad"), T, ANGLE)
    time = T.copy()
    if fault == "repeat":
        time[50] = time[49]
    else:
        time[[50, 51]] = time[[51, 50]]
    stimulus = table(tmp_path / "s.csv", ("time_s", "torque_Nm"), time, stimulus_signal(T))
    one_line_refusal(
        lambda: io.read_trace(trace_path, stimulus=stimulus),
        rf"s.csv: column 'time_s', line {line}: time {what} .* time must increase strictly",
    )


def test_unknown_stimulus_kinds_are_refused(tmp_path):
    path = table(tmp_path / "t.csv", ("time_s", "angle_rad"), T, ANGLE)
    one_line_refusal(
        lambda: io.read_trace(path, stimulus_kind="push"),
        r"t.csv: stimulus_kind='push' is unknown; expected one of \('torque', 'surface', "
        r"'visual'\) or None",
    )
    for name in ("surface_tilt", "torque_kNm", "visual_tilt_mrad"):
        unlabelled = table(tmp_path / "u.csv", ("time_s", "angle_rad", name), T, ANGLE, T)
        one_line_refusal(
            lambda: io.read_trace(unlabelled),
            rf"u.csv: column '{name}' looks like a stimulus but names no known kind and unit; "
            r"expected one of \['torque_Nm', ",
        )
    with pytest.raises(ValueError, match=r"stimulus column 'x': kind 'push'; expected one of"):
        StimulusRecord("push", np.ones(3), "x")


def test_more_than_one_stimulus_column_is_refused(tmp_path):
    kinds = table(
        tmp_path / "two.csv",
        ("time_s", "angle_rad", "torque_Nm", "surface_tilt_rad"),
        T,
        ANGLE,
        T,
        T,
    )
    one_line_refusal(
        lambda: io.read_trace(kinds),
        r"two.csv: columns \['torque_Nm', 'surface_tilt_rad'\] are each a stimulus; expected one "
        r"\(combined stimuli are not supported yet; stimulus_kind= reads one kind\)",
    )
    units = table(
        tmp_path / "units.csv",
        ("time_s", "angle_rad", "visual_tilt_rad", "visual_tilt_deg"),
        T,
        ANGLE,
        T,
        T,
    )
    one_line_refusal(
        lambda: io.read_trace(units, stimulus_kind="visual"),
        r"units.csv: columns \['visual_tilt_rad', 'visual_tilt_deg'\] are each a stimulus; "
        r"expected one \(combined stimuli are not supported yet\)$",
    )


def test_stimulus_sources_that_conflict_or_are_missing_are_refused(tmp_path):
    own = table(tmp_path / "own.csv", ("time_s", "angle_rad", "torque_Nm"), T, ANGLE, T)
    other = table(tmp_path / "other.csv", ("time_s", "torque_Nm"), T, T)
    one_line_refusal(
        lambda: io.read_trace(own, stimulus=other),
        r"own.csv: has the stimulus column 'torque_Nm' and stimulus='.*other.csv' was given too",
    )
    one_line_refusal(
        lambda: io.read_trace(own, stimulus_kind="visual"),
        r"own.csv: stimulus_kind='visual', but none of the columns \['visual_tilt_rad', "
        r"'visual_tilt_deg'\]; the header has",
    )
    bare = table(tmp_path / "t.csv", ("time_s", "angle_rad"), T, ANGLE)
    no_column = table(tmp_path / "angles.csv", ("time_s", "angle_rad"), T, ANGLE)
    one_line_refusal(
        lambda: io.read_trace(bare, stimulus=no_column),
        r"angles.csv: a stimulus file needs 'time_s' and one of the columns \['torque_Nm', ",
    )
    mocap = tmp_path / "m.csv"
    mocap.write_text(
        ",".join(MOCAP_HEADER)
        + "\n"
        + "\n".join(",".join(f"{v:.12g}" for v in row) for row in mocap_rows(T, ANGLE))
        + "\n"
    )
    one_line_refusal(
        lambda: io.read_mocap(mocap, stimulus_kind="torque"),
        r"m.csv: stimulus_kind='torque' without a stimulus file; expected stimulus=PATH",
    )
