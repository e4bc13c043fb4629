"""Readers on bad input: truncated C3D files, time units against the sample rate, error messages
that quote at most 200 characters of a line, force-plate offsets and drift, and the fraction of a
recording kept (stance_jax.io; real recordings from ../shared/data, skipped when absent)."""

import json
import pathlib
import re
import warnings

import numpy as np
import pytest

from stance_jax import io
from stance_jax.io import TraceError
from stance_jax.io.preprocess import RATE_RANGE_HZ
from test_io import (
    FORCEPLATE_HEADER,
    MOCAP_HEADER,
    forceplate_rows,
    mocap_rows,
    sway,
    write_c3d,
    write_table,
)

REAL_TRIAL = "control_0_trial_0.tsv"


def quiet_read(read, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return read(*args, **kwargs)


# ---------------------------------------------------------------- C3D: frames promised vs present


@pytest.mark.parametrize("analog", [False, True])
def test_truncated_c3d_is_refused_with_frames_promised_and_present(tmp_path, analog):
    import ezc3d

    channels = {"angle_rad": (0.01 * np.sin(np.arange(4004) / 40.0), "rad")} if analog else None
    full = write_c3d(tmp_path / "full.c3d", frames=1001, analog=channels, analog_rate=400.0)
    assert len(io.read_c3d(full, use="markers").time_s) == 1001  # the whole file is read
    raw = full.read_bytes()
    for fraction in (0.2, 0.9):
        cut = tmp_path / f"cut{fraction}.c3d"
        cut.write_bytes(raw[: int(fraction * len(raw))])
        present = ezc3d.c3d(str(cut))["data"]["points"].shape[
            2
        ]  # ezc3d reads as far as the data go
        assert 0 < present < 1001
        with pytest.raises(
            TraceError,
            match=rf"cut{fraction}\.c3d: truncated C3D file: its header promises "
            rf"1001 frames, its {cut.stat().st_size} bytes hold {present}$",
        ):
            io.read_trace(cut)


# ---------------------------------------------------------------- time units


def _csv(path, t):
    return write_table(
        path,
        ("time_s", "angle_rad"),
        np.column_stack([t, 0.01 * np.sin(np.arange(len(t)) / 9)]),
        fmt="%.17g",
    )


@pytest.mark.parametrize(
    "scale, pattern",
    [
        (
            1e6,
            r"sample rate of 0\.0001 Hz, outside the 2-10000 Hz .*times look like microseconds "
            r"\(that would make "
            r"it a 100 Hz recording\); convert the time column to seconds",
        ),
        (
            1e3,
            r"sample rate of 0\.1 Hz, .*times look like milliseconds "
            r"\(that would make it a 100 Hz recording\)",
        ),
        (1e-3, r"sample rate of 1e\+05 Hz, outside the 2-10000 Hz"),
    ],
)
def test_time_units_are_checked_against_the_sample_rate(tmp_path, scale, pattern):
    t = np.arange(400) / 100.0 * scale  # a 100 Hz recording whose times are not in seconds
    path = _csv(tmp_path / "u.csv", t)
    with pytest.raises(TraceError, match=pattern) as error:
        io.read_trace(path)
    assert str(path) in str(error.value) and "'time_s'" in str(error.value)


def test_the_accepted_rate_range_on_both_sides(tmp_path):
    low, high = RATE_RANGE_HZ
    for rate in (low, high):
        assert io.read_trace(
            _csv(tmp_path / f"ok{rate}.csv", np.arange(64) / rate)
        ).sample_rate == pytest.approx(rate)
    for rate in (0.95 * low, 1.05 * high):
        with pytest.raises(TraceError, match=r"outside the 2-10000 Hz of quiet-stance recordings"):
            io.read_trace(_csv(tmp_path / f"bad{rate}.csv", np.arange(64) / rate))
    with pytest.raises(
        TraceError, match=r"column 'POINT:RATE': the time stamps imply a sample rate of 1e\+06 Hz"
    ):
        io.read_c3d(write_c3d(tmp_path / "fast.c3d", frames=100, rate=1e6))


# ---------------------------------------------------------------- at most 200 characters of a line


def _long_line_files(tmp_path):
    """(path, reader) pairs of files each with a 10,000-character line where an error quotes it."""
    long = "x" * 10_000
    t = np.arange(100) / 100.0
    rows = "\n".join(f"{v:.3f},0.01" for v in t)
    files = {
        "header.csv": f"time_s,{long}\n" + rows,
        "field.csv": "time_s,angle_rad\n" + rows + f"\n1.0,{long}\n",
        "names.csv": f"time_s,{','.join([long[:50]] * 40)}\n" + rows,
        "infer.csv": f"{long}\n" + "\n".join(f"{v:.3f}" for v in t),
    }
    cases = [(tmp_path / name, io.read_trace) for name in files]
    for name, text in files.items():
        (tmp_path / name).write_text(text + "\n")
    plate = write_table(
        tmp_path / "plate.tsv",
        (FORCEPLATE_HEADER[0], f"{long} Fap (N)", *FORCEPLATE_HEADER[2:]),
        np.zeros((40, 7)),
        "\t",
    )
    cases.append((plate, lambda p: io.read_forceplate(p, height_m=1.7)))
    mocap = (
        write_table(tmp_path / "m.csv", MOCAP_HEADER, mocap_rows(t, 0 * t)).read_text().splitlines()
    )
    mocap[5] = mocap[5].replace(",", f",{long}", 1)  # a 10,000-character coordinate
    (tmp_path / "m.csv").write_text("\n".join(mocap) + "\n")
    cases.append((tmp_path / "m.csv", io.read_mocap))
    return cases


def test_error_messages_quote_at_most_200_characters_of_a_line(tmp_path):
    for path, read in _long_line_files(tmp_path):
        with pytest.raises(TraceError) as error:
            read(path)
        message = str(error.value)
        assert str(path) in message, message[:300]
        assert "x" * 201 not in message and len(message) < 800, (path.name, len(message))


# ---------------------------------------------------------------- force plates: offset and drift


def _real_rows(shared_data, rows=None):
    path = shared_data / "forceplate" / REAL_TRIAL
    return path, np.loadtxt(path, skiprows=1)[:rows], path.read_text().split("\n", 1)[0].split("\t")


def _write(path, header, rows):
    np.savetxt(path, rows, delimiter="\t", header="\t".join(header), comments="", fmt="%.6f")
    return path


@pytest.mark.parametrize("offset_n", [4.0, -5.0])
def test_a_plate_offset_is_removed_and_the_angle_is_unchanged(shared_data, tmp_path, offset_n):
    source, rows, header = _real_rows(shared_data)
    rows[:, 1] += offset_n  # one plate's shear carries an offset of a few newtons
    path = _write(tmp_path / "offset.tsv", header, rows)
    with pytest.raises(TraceError, match=r"crosses zero 0 time"):  # the reader of today
        io.read_forceplate(path, height_m=1.7, force_offset=None)
    original = io.read_forceplate(source, height_m=1.7)
    trace = io.read_forceplate(path, height_m=1.7)
    # the file's own summed force has zero mean, so removing the mean restores it:
    # measured 4e-16 rad
    assert len(trace.time_s) == len(original.time_s)
    assert np.abs(trace.angle_rad - original.angle_rad).max() < 1e-9
    removed = trace.metadata["removed"]
    assert removed["force_offset_n"] == pytest.approx(-offset_n, abs=1e-4)  # F = -sum(Fap)
    assert removed["force_trend_n_per_s"] == 0.0 and removed["com_drift_m"] == 0.0
    assert trace.metadata["warnings"] == [] and trace.metadata["kept_fraction"] > 0.98


def test_a_drifting_plate_is_detrended_and_reported(shared_data, tmp_path):
    source, rows, header = _real_rows(shared_data)
    rows[:, 1] += 4.0 * rows[:, 0] / 60.0  # a plate drifting by 4 N over the minute
    path = _write(tmp_path / "drift.tsv", header, rows)
    with pytest.raises(TraceError, match=r"only 21\.\d+ s of the 59\.99 s recording \(36\.\d+ %\)"):
        io.read_forceplate(path, height_m=1.7, force_offset=None)
    original = io.read_forceplate(source, height_m=1.7)
    assert original.metadata["removed"] == {
        "force_offset_n": pytest.approx(0.0, abs=1e-5),
        "force_trend_n_per_s": 0.0,
        "com_drift_m": 0.0,
    }
    assert original.metadata["com_drift_m"] < 1e-3  # measured 0.16 mm
    trace = io.read_forceplate(path, height_m=1.7)
    meta = trace.metadata
    expected = -4.0 / 60.0 + original.metadata["force_trend_found_n_per_s"]
    assert meta["removed"]["force_trend_n_per_s"] == pytest.approx(expected, rel=1e-6)
    assert abs(meta["removed"]["force_trend_n_per_s"]) > meta["force_trend_limit_n_per_s"]
    angle = np.interp(original.time_s, trace.time_s, trace.angle_rad)
    error = (angle - original.angle_rad) / original.angle_rad.std()
    # the file's own slope (-0.004 N/s) goes too: measured max 0.16 SD, RMS 0.023 SD
    assert np.abs(error).max() < 0.25 and np.sqrt(np.mean(error**2)) < 0.05
    with pytest.warns(
        UserWarning,
        match=r"drift\.tsv: the integrated CoM drifts up to \d+(\.\d+)? mm from the CoP; "
        r"its linear trend was removed",
    ):
        mean_only = io.read_forceplate(path, height_m=1.7, force_offset="mean")
    assert (
        mean_only.metadata["removed"]["com_drift_m"] > 1e-2
        and mean_only.metadata["com_drift_removed"]
    )


def test_synthetic_offset_and_drift_on_a_known_trajectory(tmp_path):
    t = np.arange(6001) / 100.0
    x, acc = sway(t)
    h = 0.55 * 1.70 - 0.039 * 1.70
    rows = forceplate_rows(t, x, acc)
    rows[:, 1] += 1.5 + 4.0 * t / 60.0
    path = write_table(tmp_path / "s.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")
    trace = io.read_forceplate(path, height_m=1.7, ankle_ap_m=0.0)
    truth = np.arctan2(np.interp(trace.time_s, t, x), h)
    # what is removed beyond the added drift is the trajectory's own mean force and slope: measured
    # 0.016 SD
    assert np.abs(trace.angle_rad - truth).max() < 0.03 * truth.std()
    removed = trace.metadata["removed"]
    assert removed["force_offset_n"] == pytest.approx(-(1.5 + 2.0), abs=0.01)
    assert removed["force_trend_n_per_s"] == pytest.approx(-4.0 / 60.0, rel=0.02)
    with pytest.raises(ValueError, match=r"force_offset must be one of"):
        io.read_forceplate(path, height_m=1.7, force_offset="quadratic")


# ---------------------------------------------------------------- a dead plate

PLATE_COLUMNS = "['non-dominant Fap (N)', 'non-dominant Fvert (N)', 'non-dominant CPap (m)']"


def _dead_plate_message(path, rows, count, first):
    median = np.median(rows[:, 2] + rows[:, 5])
    return (
        f"{path}: plate 'non-dominant' (columns {PLATE_COLUMNS}) carries under 5% of the "
        f"median total vertical force ({median:.4g} N) in {count} of {len(rows)} samples, the "
        f"first at line {first + 2} (t = {rows[first, 0]:.4g} s): a dead or unloaded plate; if "
        f"the subject stood on the other plate(s) alone, remove its columns"
    )


@pytest.mark.parametrize("dead_from", [0, 3000])
def test_a_plate_carrying_no_load_is_refused_naming_it_and_its_samples(tmp_path, capsys, dead_from):
    """One plate's three columns zeroed (a dead or unplugged plate), from the start or from 30 s on:
    read before, as a body of half the mass, with warnings about the force sign and CoM drift."""
    from stance_jax.cli import main

    t = np.arange(6001) / 100.0
    rows = forceplate_rows(t, *sway(t))
    rows[dead_from:, 4:7] = 0.0
    path = write_table(tmp_path / "dead.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")
    message = _dead_plate_message(path, np.loadtxt(path, skiprows=1), 6001 - dead_from, dead_from)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused, not warned about
        with pytest.raises(TraceError) as error:
            io.read_forceplate(path, height_m=1.7)
    assert str(error.value) == message
    assert main(["fit", str(path), "--height", "1.7", "--objective", "stochastic", "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.splitlines() == [f"stance fit: error: {message}"]


def test_a_real_recording_with_a_dead_plate_is_refused(shared_data, tmp_path):
    source, rows, header = _real_rows(shared_data)
    rows[:, 4:7] = 0.0
    path = _write(tmp_path / "dead.tsv", header, rows)
    with pytest.raises(TraceError) as error:
        io.read_forceplate(path, height_m=1.7)
    assert str(error.value) == _dead_plate_message(path, rows, len(rows), 0)
    both = quiet_read(io.read_forceplate, source, height_m=1.7)  # the original: read
    assert both.metadata["warnings"] == []


# ---------------------------------------------------------------- the fraction kept


def _issue_case(shared_data, tmp_path):
    """15 s of a real recording; one plate with a 5 N offset and a settling swing in the first 2 s,
    so that the summed force crosses zero only then."""
    _, rows, header = _real_rows(shared_data, 1501)
    t = rows[:, 0]
    rows[:, 1] += 5.0 + 12.0 * np.exp(-t / 2.3) * np.sin(2 * np.pi * t)
    return _write(tmp_path / "settling.tsv", header, rows)


def test_keeping_less_than_half_is_refused_or_warned(shared_data, tmp_path):
    path = _issue_case(shared_data, tmp_path)
    pattern = (
        r"settling\.tsv: only 1\.\d+ s of the 15 s recording \(\d %\) can be used: "
        r"the horizontal force "
        r"crosses zero only between t = 0\.\d+ and 1\.\d+ s"
    )
    with pytest.raises(
        TraceError, match=pattern + r".*; pass min_kept_fraction=0\.0\d or less to accept it"
    ):
        io.read_forceplate(path, height_m=1.7, force_offset=None)
    with pytest.warns(UserWarning, match=pattern + r".*; less than 50% is kept"):
        accepted = io.read_forceplate(path, height_m=1.7, force_offset=None, min_kept_fraction=0.05)
    meta = accepted.metadata
    assert meta["kept_fraction"] == pytest.approx((accepted.time_s[-1] - accepted.time_s[0]) / 15.0)
    assert meta["kept_fraction"] < 0.5
    assert any("less than 50% is kept" in w for w in meta["warnings"])
    fixed = io.read_forceplate(
        path, height_m=1.7
    )  # the offset removed: zero points over the whole record
    assert (
        fixed.metadata["kept_fraction"] > 0.9 and fixed.metadata["removed"]["force_offset_n"] < -4.0
    )


def test_kept_fraction_of_every_reader(shared_data, tmp_path):
    t = np.arange(300) / 100.0
    assert io.read_trace(_csv(tmp_path / "a.csv", t)).metadata["kept_fraction"] == 1.0
    meta = quiet_read(io.read_trace, shared_data / "forceplate" / REAL_TRIAL).metadata
    duration = meta["recording_duration_s"]
    assert duration == pytest.approx(59.99)
    assert meta["kept_fraction"] == pytest.approx(
        1 - (meta["trimmed_start_s"] + meta["trimmed_end_s"]) / duration
    )
    mocap = io.read_trace(shared_data / "mocap" / "bmc_posture_quiet_standing.csv")
    assert mocap.metadata["kept_fraction"] == 1.0 and mocap.metadata["removed"] == {}


# ---------------------------------------------------------------- the command line


def _no_fit(monkeypatch):
    """Stop ``stance fit`` after reading (its FitError is status 2, one line)."""
    import fit

    def stop(trace, *args, **kwargs):
        raise fit.FitError(f"read {len(trace.time_s)} samples")

    monkeypatch.setattr(fit, "fit_trace", stop)


def test_cli_force_offset_and_min_kept_fraction_reach_the_reader(
    shared_data, tmp_path, capsys, monkeypatch
):
    from stance_jax.cli import main

    _no_fit(monkeypatch)
    path = str(_issue_case(shared_data, tmp_path))
    argv = ["fit", path, "--format", "forceplate", "--height", "1.7", "--objective", "stochastic"]

    def lines(trace):  # what stance fit prints on stderr for a trace it read
        return [f"stance fit: warning: {w}" for w in trace.metadata["warnings"]] + [
            f"stance fit: error: read {len(trace.time_s)} samples"
        ]

    assert main(argv) == 2  # the offset removed (the default): read
    default = quiet_read(io.read_forceplate, path, height_m=1.7)
    assert capsys.readouterr().err.splitlines() == lines(default)
    assert main(argv + ["--force-offset", "none"]) == 2  # as the reader of before: refused
    err = capsys.readouterr().err.splitlines()
    pattern = (
        r"stance fit: error: .*settling\.tsv: only 1\.\d+ s of the 15 s recording .*; "
        r"pass --min-kept-fraction 0\.0\d or less to accept it"
    )
    assert len(err) == 1 and re.fullmatch(pattern, err[0]), err
    kept = quiet_read(
        io.read_forceplate, path, height_m=1.7, force_offset=None, min_kept_fraction=0.05
    )
    assert main(argv + ["--force-offset", "none", "--min-kept-fraction", "0.05"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == lines(kept) and any("less than 50% is kept" in line for line in err), err


@pytest.mark.parametrize(
    "options, message",
    [
        (
            ["--force-offset", "mean"],
            "--force-offset: options of the force-plate reader, but {path} is read as csv",
        ),
        (
            ["--min-kept-fraction", "0.2", "--format", "csv"],
            "--min-kept-fraction: options of the force-plate reader, but {path} is read as csv",
        ),
        (
            ["--min-kept-fraction", "1.5"],
            "argument --min-kept-fraction: '1.5': expected a fraction from 0 to 1",
        ),
        (
            ["--force-offset", "median"],
            "argument --force-offset: invalid choice: 'median' (choose from "
            "'auto', 'mean', 'linear', 'none')",
        ),
    ],
)
def test_cli_force_plate_options_are_refused_elsewhere_and_checked(
    tmp_path, capsys, options, message
):
    from stance_jax.cli import main

    path = _csv(tmp_path / "a.csv", np.arange(400) / 100.0)
    try:
        status = main(["fit", str(path), *options])
    except SystemExit as exit:  # refused by argparse
        status = exit.code
    assert status == 2
    expected = f"stance fit: error: {message.format(path=path)}"
    assert capsys.readouterr().err.splitlines() == [expected]


def test_cli_refuses_a_recording_it_cannot_use_with_one_line(tmp_path, capsys):
    from stance_jax.cli import main

    path = _csv(tmp_path / "us.csv", np.arange(400) / 100.0 * 1e6)
    assert main(["fit", str(path), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1 and err[0].startswith("stance fit: error: ") and "microseconds" in err[0]
    ), err


@pytest.mark.slow
def test_cli_fit_reports_kept_fraction_removed_offset_and_reader_warnings(
    shared_data, tmp_path, capsys
):
    """About 40 s (one stochastic fit of 15 s, and the active check if it does not converge)."""
    from stance_jax.cli import main

    _, rows, header = _real_rows(shared_data, 1501)
    rows[:, 1] += 3.0
    path = _write(tmp_path / "short.tsv", header, rows)
    trace = quiet_read(io.read_forceplate, path, height_m=1.7, mass_kg=90.0)
    code = main(
        [
            "fit",
            str(path),
            "--height",
            "1.7",
            "--mass",
            "90",
            "--objective",
            "stochastic",
            "--free",
            "stiffness_scale",
            "--json",
            "--quiet",
        ]
    )
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    wrong_model = out.get("model_check", {}).get("verdict") == "wrong model"  # fit.model_check
    assert code == (0 if out["converged"] or wrong_model else 1)
    assert (
        out["kept_fraction"] == pytest.approx(trace.metadata["kept_fraction"])
        and 0.9 < out["kept_fraction"] < 1
    )
    assert out["reader_removed"]["force_offset_n"] == pytest.approx(-3.0, abs=0.2)
    assert len(out["warnings"]) == 1 and "differs by more than 10 %" in out["warnings"][0]
    warning_lines = [
        line for line in captured.err.splitlines() if line.startswith("stance fit: warning: ")
    ]
    assert warning_lines == [f"stance fit: warning: {out['warnings'][0]}"]
    assert pathlib.Path(path).exists()
