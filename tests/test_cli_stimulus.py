"""``stance simulate --stimulus ...`` and ``stance fit`` of what it writes: the trajectory file
carries the generator's signal beside the angle, a perturbed trial fits back with its stimulus as
the known input, a toppling tilt is a fall, and bad input exits 2 with one line."""

import json
import math

import numpy as np
import pytest

from stance_jax.cli import main
from stance_jax.io import read_trace
from stance_jax.stimulus import PRTS, Multisine

PD = [
    "--stiffness-scale",
    "0.15",
    "--controller",
    "pd",
    "--control-stiffness",
    "400",
    "--control-damping",
    "250",
    "--control-delay",
    "0.12",
]
FREE = "stiffness_scale,control_stiffness,control_damping,control_delay"
RAMP_TIMES = np.linspace(0.0, 4.0, 201)
"""The time stamps of the recorded surface tilts below (one program serves both)."""


def _simulate(capsys, argv, out=None):
    """``stance simulate ... --json`` in-process: its JSON and its stderr."""
    files = [] if out is None else ["--out", str(out)]
    assert main(["simulate", *argv, *files, "--json"]) == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def _table(out):
    return np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)


def _tilt_file(path, degrees):
    """A stimulus file: ``surface_tilt_deg`` at :data:`RAMP_TIMES`."""
    table = np.column_stack([RAMP_TIMES, degrees])
    np.savetxt(path, table, delimiter=",", header="time_s,surface_tilt_deg", comments="")
    return path


@pytest.mark.parametrize(
    "argv, column, signal",
    [
        (
            ["--stimulus", "prts", "--stimulus-amplitude", "8"],
            "torque_Nm",
            PRTS(peak_to_peak=8.0),
        ),
        (
            ["--stimulus", "multisine", "--stimulus-kind", "surface", "--stimulus-amplitude", "0.5"]
            + ["--stimulus-band", "0.1", "1.5", "--stimulus-slope", "1", "--stimulus-period", "10"],
            "surface_tilt_rad",
            Multisine.design(10.0, 0.1, 1.5, slope=1.0, rms=math.radians(0.5)),
        ),
        (
            ["--stimulus", "prts", "--stimulus-kind", "visual", "--stimulus-amplitude", "3"]
            + PD
            + ["--visual-weight", "0.4"],
            "visual_tilt_rad",
            PRTS(peak_to_peak=math.radians(3.0)),
        ),
    ],
    ids=["torque-prts", "surface-multisine", "visual-prts"],
)
def test_each_kind_writes_its_generators_signal_beside_the_angle(
    tmp_path, capsys, argv, column, signal
):
    out, _ = _simulate(capsys, ["--duration", "2", *argv], tmp_path)
    table = _table(tmp_path)
    expected = np.asarray(signal(table["time_s"]))
    assert np.ptp(expected) > 0
    np.testing.assert_allclose(table[column], expected, rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(table["angle_rad"], table["alpha_rad"])
    assert out["stimulus"]["kind"] == read_trace(tmp_path / "trajectory.csv").stimulus.kind
    assert out["stimulus"]["signal"]["rms"] == pytest.approx(signal.rms(), rel=1e-12)
    assert out["stimulus"]["signal"]["crest_factor"] == pytest.approx(signal.crest_factor())
    if "--visual-weight" in argv:
        assert out["controller"]["visual_weight"] == 0.4


def test_a_recorded_tilt_is_the_input_at_the_sample_times(tmp_path, capsys):
    path = _tilt_file(tmp_path / "tilt.csv", 0.5 * np.sin(2 * np.pi * 0.5 * RAMP_TIMES))
    out, _ = _simulate(capsys, ["--duration", "4", "--stimulus", str(path)], tmp_path / "run")
    table = _table(tmp_path / "run")
    expected = np.radians(
        np.interp(table["time_s"], RAMP_TIMES, np.loadtxt(path, delimiter=",", skiprows=1)[:, 1])
    )
    np.testing.assert_allclose(table["surface_tilt_rad"], expected, rtol=1e-10, atol=1e-14)
    assert out["stimulus"]["kind"] == "surface" and out["fell"] is False
    assert out["stimulus"]["signal"]["type"] == "RecordedSignal"


def test_a_toppling_surface_tilt_is_reported_as_a_fall(tmp_path, capsys):
    """The surface tilts toes-down to 20 deg in 2 s: the passive body follows it past the toe."""
    path = _tilt_file(tmp_path / "tilt.csv", np.clip(10.0 * RAMP_TIMES, 0.0, 20.0))
    out, _ = _simulate(capsys, ["--duration", "4", "--stimulus", str(path)], tmp_path / "run")
    assert out["fell"] is True and out["fall_direction"] == "forward"
    assert 0 < out["fall_time_s"] < 4
    limit = out["falls"]["forward_limit_rad"]
    assert 0.95 * limit < out["alpha_final_rad"] <= limit  # the last sample before the fall
    assert _table(tmp_path / "run")["time_s"][-1] <= out["fall_time_s"]


@pytest.mark.slow
def test_a_perturbed_trial_fits_back_with_its_known_stimulus(tmp_path, capsys):
    stimulus = ["--stimulus", "prts", "--stimulus-kind", "surface", "--stimulus-amplitude", "2"]
    noise = ["--noise-torque", "2", "--seed", "3", "--alpha0", "0"]
    _simulate(capsys, ["--duration", "60", *PD, *noise, *stimulus], tmp_path)
    trace = tmp_path / "trajectory.csv"
    argv = ["fit", str(trace), "--objective", "stochastic", "--controller", "pd", "--free", FREE]
    argv += ["--bounds", "measurement_noise=1e-7:1e-2", "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    tilt = _table(tmp_path)["surface_tilt_rad"]
    assert out["stimulus"]["kind"] == "surface" and out["stimulus"]["column"] == "surface_tilt_rad"
    assert out["stimulus"]["rms"] == pytest.approx(np.sqrt(np.mean(tilt**2)), rel=0.05)
    assert out["converged"] is True
    for name in FREE.split(","):
        assert math.isfinite(out["estimates"][name]) and 0 < out["std_errors"][name] < math.inf
    lines = [line for line in captured.err.splitlines() if line.startswith("known stimulus:")]
    assert lines == [
        f"known stimulus: surface tilt, {math.degrees(np.sqrt(np.mean(tilt**2))):.3g} deg rms "
        "(column surface_tilt_rad); likelihood at 10 Hz"
    ]


def _status(argv) -> int:
    """``main(argv)``'s exit status, argparse's refusals (SystemExit) included."""
    try:
        return main(argv)
    except SystemExit as exit_:
        return exit_.code


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1, captured.err
    return lines[0]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--stimulus", "prts", "--stimulus-kind", "pressure"], ["--stimulus-kind", "'pressure'"]),
        (["--stimulus", "missing.csv"], ["--stimulus missing.csv", "no such file"]),
        (["--stimulus", "prts"], ["--stimulus prts needs --stimulus-amplitude"]),
        (["--stimulus", "prts", "--stimulus-amplitude", "0"], ["--stimulus-amplitude", "'0'"]),
        (["--stimulus", "prts", "--stimulus-amplitude", "inf"], ["--stimulus-amplitude", "'inf'"]),
        (["--stimulus-amplitude", "1"], ["--stimulus-amplitude needs --stimulus"]),
        (
            ["--stimulus", "prts", "--stimulus-amplitude", "1", "--stimulus-period", "9"],
            ["--stimulus-period applies to --stimulus multisine"],
        ),
        (
            ["--stimulus", "multisine", "--stimulus-amplitude", "1", "--stimulus-band", "2", "1"],
            ["--stimulus multisine", "f_min = 2.0 Hz"],
        ),
        (PD + ["--proprioceptive-weight", "1.5"], ["--proprioceptive-weight 1.5", "from 0 to 1"]),
        (PD + ["--visual-weight", "-0.1"], ["--visual-weight -0.1", "from 0 to 1"]),
        (
            PD + ["--proprioceptive-weight", "0.7", "--visual-weight", "0.4"],
            ["--proprioceptive-weight + --visual-weight = 1.1"],
        ),
        (["--proprioceptive-weight", "0.5"], ["--proprioceptive-weight need(s) --controller pd"]),
    ],
)
def test_bad_stimulus_input_exits_2_with_one_line(capsys, argv, words):
    assert _status(["simulate", "--duration", "1", *argv, "--json"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("stance simulate: error: ")
    for word in words:
        assert word in line, line


def test_stimulus_files_without_a_stimulus_or_too_short_are_refused(tmp_path, capsys):
    plain = tmp_path / "plain.csv"
    plain.write_text("time_s,angle_rad\n" + "".join(f"{t:g},0\n" for t in RAMP_TIMES))
    assert main(["simulate", "--duration", "1", "--stimulus", str(plain)]) == 2
    line = _one_error_line(capsys)
    assert f"--stimulus {plain}" in line and "surface_tilt_deg" in line
    tilt = _tilt_file(tmp_path / "tilt.csv", np.sin(RAMP_TIMES))
    assert main(["simulate", "--duration", "5", "--stimulus", str(tilt)]) == 2
    line = _one_error_line(capsys)
    assert "spans 0 to 4 s" in line and "0 to 5 s" in line
    assert (
        main(["simulate", "--duration", "1", "--stimulus", str(tilt), "--stimulus-kind", "torque"])
        == 2
    )
    assert "--stimulus-kind 'torque'" in _one_error_line(capsys)


def test_fit_reads_a_separate_stimulus_file_and_refuses_two(tmp_path, capsys):
    """``stance fit --stimulus FILE`` reaches the reader: a trace with its own column and a file
    too is refused, and so is a kind the file does not have."""
    trace = tmp_path / "trace.csv"
    t = np.arange(0, 20, 0.01)
    table = np.column_stack([t, 1e-3 * np.sin(t), 1e-2 * np.sin(2 * t)])
    np.savetxt(trace, table, delimiter=",", header="time_s,angle_rad,torque_Nm", comments="")
    tilt = _tilt_file(tmp_path / "tilt.csv", np.sin(RAMP_TIMES))
    argv = ["fit", str(trace), "--objective", "stochastic", "--json"]
    assert main([*argv, "--stimulus", str(tilt)]) == 2
    line = _one_error_line(capsys)
    assert "'torque_Nm'" in line and f"--stimulus '{tilt}'" in line
    assert main([*argv, "--stimulus-kind", "visual"]) == 2
    assert "--stimulus-kind 'visual'" in _one_error_line(capsys)
