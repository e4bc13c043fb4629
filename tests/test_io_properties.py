"""Property-based tests: malformed tables and C3D files thrown at every reader. Each reader
either returns a valid Trace (uniform time, finite plausible angle, enough samples) or raises
TraceError naming the file; never another exception, never NaN output."""

import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from stance_jax import io
from stance_jax.io import TraceError
from test_io import FORCEPLATE_HEADER, MOCAP_HEADER, forceplate_rows, mocap_rows, sway, write_c3d

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CELLS = ["nan", "", "inf", "-inf", "1e300", "-1e300", "0", "abc", "1e-300", "NA"]


def base_table(kind: str, rows: int, seed: int):
    """(header, numeric rows, reader) of a valid recording of the given kind."""
    t = np.arange(rows) / 100.0
    angle = 0.03 + 0.01 * np.sin(2 * np.pi * 0.4 * t + seed)
    if kind == "csv":
        return ["time_s", "angle_rad"], np.column_stack([t, angle]), io.read_csv_trace
    if kind == "csv_deg":
        return ["time_s", "angle_deg"], np.column_stack([t, np.degrees(angle)]), io.read_csv_trace
    if kind == "mocap":
        return list(MOCAP_HEADER), mocap_rows(t, angle), io.read_mocap
    x, acc = sway(t, seed=seed, amplitude=3e-3)
    return (
        list(FORCEPLATE_HEADER),
        forceplate_rows(t, x, acc),
        lambda path: io.read_forceplate(path, height_m=1.7),
    )


mutation = st.tuples(
    st.sampled_from(
        [
            "drop_column",
            "rename_column",
            "cell",
            "repeat_time",
            "swap_rows",
            "scale_column",
            "short_row",
            "truncate",
            "reverse",
            "extra_line",
        ]
    ),
    st.integers(0, 10**6),
    st.integers(0, 10**6),
    st.sampled_from(CELLS),
    st.sampled_from([180 / np.pi, 1000.0, -1.0, 0.0, 1e6]),
)


def mutate(header, rows, mutations):
    """Apply mutations to a table of strings; returns (header, list of field lists)."""
    header = list(header)
    cells = [[f"{v:.10g}" for v in row] for row in rows]
    for kind, i, j, text, factor in mutations:
        n, k = len(cells), len(header)
        r, c = (i % n if n else 0), j % k
        if kind == "drop_column" and k > 1:
            del header[c]
            for row in cells:
                if c < len(row):
                    del row[c]
        elif kind == "rename_column":
            header[c] = header[c] + "_x"
        elif kind == "cell" and n and c < len(cells[r]):
            cells[r][c] = text
        elif kind == "repeat_time" and n > 1 and cells[r] and cells[(r + 1) % n]:
            cells[r][0] = cells[(r + 1) % n][0]
        elif kind == "swap_rows" and n > 1:
            cells[r], cells[(r + j) % n] = cells[(r + j) % n], cells[r]
        elif kind == "scale_column":
            for row in cells:
                try:
                    row[c] = "%.10g" % (float(row[c]) * factor)
                except (ValueError, IndexError):
                    pass
        elif kind == "short_row" and n:
            cells[r] = cells[r][:-1]
        elif kind == "truncate":
            cells = cells[: i % (n + 1)]
        elif kind == "reverse":
            cells = cells[::-1]
        elif kind == "extra_line" and n:
            cells.insert(r, [text])
    return header, cells


def write(path, header, cells, delimiter):
    path.write_text(
        "\n".join([delimiter.join(header)] + [delimiter.join(row) for row in cells]) + "\n"
    )
    return path


def outcome(read, path):
    """The Trace, or None after a TraceError that names the file; any other exception fails."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            trace = read(path)
    except TraceError as error:
        assert str(path) in str(error)
        return None
    assert isinstance(trace, io.Trace) and trace.source == str(path)
    assert trace.time_s.shape == trace.angle_rad.shape and len(trace.time_s) >= io.MIN_SAMPLES
    assert np.all(np.isfinite(trace.time_s)) and np.all(np.isfinite(trace.angle_rad))
    step = np.diff(trace.time_s)
    assert np.all(step > 0)
    np.testing.assert_allclose(step, 1 / trace.sample_rate, rtol=1e-6)
    assert np.abs(trace.angle_rad).max() <= io.MAX_ABS_ANGLE_RAD
    return trace


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("malformed")


@pytest.mark.parametrize("kind", ["csv", "csv_deg", "mocap", "forceplate"])
@SETTINGS
@given(
    rows=st.integers(0, 400),
    seed=st.integers(0, 100),
    mutations=st.lists(mutation, max_size=4),
    delimiter=st.sampled_from([",", "\t", ";"]),
)
def test_malformed_tables_give_a_trace_or_trace_error(
    folder, kind, rows, seed, mutations, delimiter
):
    header, numbers, read = base_table(kind, rows, seed)
    path = write(folder / f"{kind}.txt", *mutate(header, numbers, mutations), delimiter)
    trace = outcome(read, path)
    event("trace" if trace is not None else "TraceError")
    if not mutations and rows >= io.MIN_SAMPLES and kind != "forceplate":
        assert trace is not None  # an untouched table of enough rows is read
        np.testing.assert_allclose(trace.time_s, numbers[:, 0], atol=1e-9)
    inferred = outcome(io.read_trace, path) if kind != "forceplate" else None
    if inferred is not None and trace is not None:
        np.testing.assert_allclose(inferred.angle_rad, trace.angle_rad, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kind", ["csv", "mocap", "forceplate"])
@SETTINGS
@given(
    row=st.integers(0, 10**6),
    column=st.integers(0, 10**6),
    text=st.sampled_from(["nan", "", "inf", "NA"]),
)
def test_a_missing_value_is_reported_with_its_column_and_line(folder, kind, row, column, text):
    header, numbers, read = base_table(kind, 300, 0)
    used = [
        k for k, name in enumerate(header) if not name.endswith("_Z")
    ]  # mocap ignores the medio-lateral axis
    r, c = row % len(numbers), used[column % len(used)]
    header, cells = mutate(header, numbers, [("cell", r, c, text, 1.0)])
    path = write(folder / f"{kind}_missing.csv", header, cells, ",")
    with pytest.raises(TraceError) as error:
        read(path)
    message = str(error.value)
    assert repr(header[c]) in message and f"line {r + 2}" in message


@pytest.mark.parametrize("kind", ["csv", "mocap", "forceplate"])
@SETTINGS
@given(row=st.integers(1, 299), backwards=st.booleans())
def test_non_increasing_time_is_reported_with_its_line(folder, kind, row, backwards):
    header, numbers, read = base_table(kind, 300, 0)
    numbers[row, 0] = numbers[row - 1, 0] - (0.004 if backwards else 0.0)
    path = write(folder / f"{kind}_time.csv", *mutate(header, numbers, []), ",")
    word = "goes backwards" if backwards else "repeats"
    with pytest.raises(TraceError, match=re.escape(f"{header[0]!r}, line {row + 2}: time {word}")):
        read(path)


@SETTINGS
@given(
    rate=st.floats(20, 1000),
    amplitude=st.floats(0, 0.45),
    rows=st.integers(io.MIN_SAMPLES, 300),
    jitter=st.floats(0, 0.009),
)
def test_valid_csv_traces_are_read_exactly(folder, rate, amplitude, rows, jitter):
    """Uniform (within 1 %) time stamps are kept; the angle comes back unchanged."""
    k = np.arange(rows)
    t = (k + jitter * np.sin(k)) / rate
    angle = amplitude * np.sin(0.05 * k)
    header, cells = mutate(["time_s", "angle_rad"], np.column_stack([t, angle]), [])
    trace = outcome(io.read_trace, write(folder / "valid.csv", header, cells, ","))
    assert trace is not None and trace.metadata["format"] == "csv"
    np.testing.assert_allclose(trace.angle_rad, [float(c[1]) for c in cells], rtol=0, atol=0)
    assert trace.sample_rate == pytest.approx((rows - 1) / (t[-1] - t[0]), rel=1e-9)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    frames=st.integers(1, 120),
    rate=st.sampled_from([50.0, 100.0, 250.0]),
    unit=st.sampled_from(["m", "mm"]),
    lean=st.floats(-1.0, 1.0),
    invalid=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 119)), max_size=3),
    labels=st.sampled_from(
        [("COG", "R.Ankle", "L.Ankle"), ("COG", "R.Ankle", "LANK"), ("A", "B", "C")]
    ),
    analog=st.sampled_from(
        [
            None,
            ("angle_rad", "rad", 1.0),
            ("angle_deg", "deg", 57.3),
            ("angle_rad", "rad", 57.3),
            ("sway", "V", 1.0),
        ]
    ),
)
def test_malformed_c3d_files_give_a_trace_or_trace_error(
    folder, frames, rate, unit, lean, invalid, labels, analog
):
    angle = lean + 0.01 * np.sin(np.arange(frames) / 7.0)
    channels = None
    if analog is not None:
        label, channel_unit, scale = analog
        channels = {label: (scale * 0.02 * np.sin(np.arange(frames * 4) / 30.0), channel_unit)}
    path = folder / "random.c3d"
    write_c3d(
        path,
        frames,
        rate=rate,
        unit=unit,
        angle=angle,
        analog=channels,
        analog_rate=4 * rate,
        labels=labels,
        invalid=[(m, f) for m, f in invalid if f < frames],
    )
    trace = outcome(io.read_trace, path)
    event("trace" if trace is not None else "TraceError")
    if trace is not None:
        assert trace.metadata["from"] in ("markers", "analog")
