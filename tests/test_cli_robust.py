"""No traceback reaches a user: one input per test that a command must refuse or flag.

Each input ends in one line on stderr and exit 2 (bad input) or 1 (a computation that cannot be
done), or in a flagged result.
"""

import json

import numpy as np
import pytest

from stance_jax.cli import main
from stance_jax.model.params import data_file

THESIS = data_file("thesis_parameters.json")
SAMPLE = data_file("sample_release.csv")


def run(capsys, *argv):
    """(exit status, stdout, stderr lines) of ``stance argv`` run in this process."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse's refusals
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, [line for line in err.splitlines() if line.strip()]


def refused(capsys, *argv, status=2):
    """The one error line of a refused command (asserting the status and that nothing else was
    said)."""
    code, out, err = run(capsys, *argv, "--quiet")
    assert code == status, (code, err)
    errors = [line for line in err if "error:" in line]
    assert len(errors) == 1 and errors == err[-1:], err
    assert "Traceback" not in "\n".join(err) and out == ""
    return errors[0]


@pytest.fixture
def bad_parameter_files(tmp_path):
    """A folder, a binary file, JSON nested 100,000 deep, a value of 10**400: parameter files each
    command must refuse in one line."""
    document = json.loads(THESIS.read_text())
    first = next(iter(document["parameters"]))
    document["parameters"][first]["value"] = 12345.678
    binary, deep, big = tmp_path / "params.bin", tmp_path / "deep.json", tmp_path / "big.json"
    binary.write_bytes(bytes(range(256)) * 8)
    deep.write_text("[" * 100_000)
    big.write_text(json.dumps(document).replace("12345.678", "1" + "0" * 400))
    return {
        tmp_path: "is a folder",
        binary: "not valid JSON",
        deep: "nested too deeply",
        big: f"parameter '{first}' has value 1000",
    }


COMMANDS = [
    ["simulate", "--duration", "1"],
    ["linearise"],
    ["sweep", "--stiffness-scale", "1:1:1"],
    ["sensitivity", "--metric", "static_stiffness"],
    ["fit", SAMPLE],
]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0])
def test_params_that_are_no_parameter_file(capsys, bad_parameter_files, command):
    for path, expected in bad_parameter_files.items():
        line = refused(capsys, *command, "--params", path)
        assert line.startswith(f"stance {command[0]}: error: {path}:") and expected in line, line


def test_from_fit_that_is_no_fit_report(capsys, tmp_path):
    strings = tmp_path / "strings.json"
    strings.write_text(
        json.dumps(
            {"estimates": {"stiffness_scale": 1.0}, "curves": {"time_s": "abc", "measured_rad": 3}}
        )
    )  # was a ValueError traceback
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000)  # was a RecursionError
    binary = tmp_path / "report.bin"
    binary.write_bytes(b"\xff\xfe\x00" * 100)
    cases = {
        tmp_path: "is a folder",
        binary: "not valid JSON",
        deep: "nested too deeply",
        strings: "its curves: reference trace: expected a (time, angle) pair of number sequences",
    }
    for path, expected in cases.items():
        line = refused(
            capsys,
            "sensitivity",
            "--metric",
            "fit_objective",
            "--duration",
            "1",
            "--from-fit",
            path,
        )
        assert "--from-fit" in line and str(path) in line and expected in line, line


@pytest.mark.parametrize("rate", ["1e9", "0.001"])
def test_fit_sample_rate_outside_recording_rates(capsys, rate):
    """1e9 Hz would resample the 10 s trace to 1e10 samples and 0.001 Hz leave one sample: both are
    refused, naming the accepted range."""
    line = refused(capsys, "fit", SAMPLE, "--sample-rate", rate)
    assert f"--sample-rate {float(rate):g} Hz: expected 2 to 10000 Hz" in line, line


def test_resampling_that_could_not_fit_in_memory_is_refused_before_allocating(monkeypatch):
    """The Python reader has no rate range: its resampling is held to the memory limit instead."""
    from stance_jax.io import read_trace
    from stance_jax.memory import MemoryLimitError

    with pytest.raises(
        MemoryLimitError, match=r"resampling to 1e\+09 Hz \(1e\+10 samples\) needs about 320 GB"
    ):
        read_trace(SAMPLE, sample_rate=1e9)
    monkeypatch.setenv("STANCE_JAX_MEMORY_LIMIT", "1e5")
    with pytest.raises(MemoryLimitError, match="more than the limit of 100000 bytes"):
        read_trace(SAMPLE, sample_rate=1000.0)
    assert read_trace(SAMPLE, sample_rate=50.0).angle_rad.size == 501


@pytest.mark.parametrize("objective", ["trajectory", "stochastic"])
def test_fit_of_a_constant_angle_is_refused_before_fitting(capsys, tmp_path, objective):
    """An all-zero trace is refused before any fitting."""
    trace = tmp_path / "zero.csv"
    t = np.arange(1000) / 100
    np.savetxt(trace, np.c_[t, 0 * t], delimiter=",", header="time_s,angle_rad", comments="")
    line = refused(capsys, "fit", trace, "--objective", objective)
    assert (
        line == f"stance fit: error: {trace}: the angle is constant (0 rad at all 1000 samples): "
        "there is no sway to fit"
    )


@pytest.mark.parametrize("command", ["simulate", "linearise", "sensitivity"])
@pytest.mark.parametrize(
    "option, value",
    [("--stiffness-scale", "1e300"), ("--stiffness-scale", "-1"), ("--damping-scale", "100.5")],
)
def test_scales_outside_their_range_are_bad_input(capsys, command, option, value):
    """Stiffness x1e300 is bad input (exit 2), not a failed computation: the range is 0..100."""
    line = refused(capsys, command, f"{option}={value}", "--json")
    assert line == (
        f"stance {command}: error: argument {option}: '{value}' is outside 0..100 "
        "(a multiple of the parameter file's tissue values)"
    )


def test_linearise_refuses_a_sway_mode_below_rounding(capsys, tmp_path):
    """Stiffness x1e300 in a parameter file puts the tendon modes at 1e150 rad/s and the sway mode
    below rounding: refused, not reported as a sway 'frequency'."""
    document = json.loads(THESIS.read_text())
    for name, entry in document["parameters"].items():
        entry["value"] *= 1e300 if name.startswith("k_") else 1
    path = tmp_path / "stiff.json"
    path.write_text(json.dumps(document))
    line = refused(capsys, "linearise", "--params", path, "--json", status=1)
    assert "cannot resolve the sway mode at stiffness x1," in line, line
    assert "rounding error" in line, line


@pytest.mark.parametrize("command", ["simulate", "sensitivity", "sweep", "fit"])
@pytest.mark.parametrize("value", ["99999999999999999999999", "-1", "4294967296"])
def test_seeds_outside_their_range_are_bad_input(capsys, command, value):
    """``--seed 99999999999999999999999`` is bad input (exit 2), not an internal error."""
    extra = {
        "simulate": ["--noise-torque", "1", "--duration", "0.1"],
        "sensitivity": [],
        "sweep": ["--perturbation", "noise"],
        "fit": ["data/sample_release.csv"],
    }[command]
    line = refused(capsys, command, f"--seed={value}", *extra)
    assert line == f"stance {command}: error: argument --seed: '{value}' is outside 0..2**32-1"


def test_linearise_flags_a_frequency_outside_quiet_stance(capsys):
    """Stiffness x100, the largest scale accepted: the sway damping -0.01373 1/s is that of scale 1
    (stiffness does not enter it) and omega^2 = (s K - mgh)/I: with omega = 6.51395 rad/s and
    mgh/K = 0.204559 at s = 1 (docs/sensitivity.md), omega = 6.51395 sqrt((100 - 0.204559) /
    (1 - 0.204559)), 11.6 Hz."""
    code, out, err = run(capsys, "linearise", "--stiffness-scale", "100", "--json", "--quiet")
    assert code == 0, err
    result = json.loads(out)
    expected_hz = 6.51395 * np.sqrt((100 - 0.204559) / (1 - 0.204559)) / (2 * np.pi)
    assert result["natural_frequency_hz"] == pytest.approx(expected_hz, rel=1e-4)
    assert result["slowest_pair"][0] == pytest.approx(-0.013727, rel=1e-3)
    assert len(result["warnings"]) == 1 and "outside 0.01-10 Hz" in result["warnings"][0]
    assert err == [f"stance linearise: warning: {result['warnings'][0]}"]


def test_sensitivity_of_an_unstable_set_says_so(capsys):
    """Stiffness x0.1 (below the critical 0.2046): the sway eigenvalue is real and positive, so the
    result is flagged unstable and its modulus is not reported as `sway_frequency`."""
    code, out, err = run(
        capsys,
        "sensitivity",
        "--stiffness-scale",
        "0.1",
        "--metric",
        "sway_frequency",
        "--json",
        "--quiet",
    )
    assert code == 0, err
    result = json.loads(out)
    assert result["stable"] is False
    re, im = result["sway_eigenvalue"]
    assert (
        re == pytest.approx(2.348, rel=1e-3) and im == 0
    )  # as stance linearise --stiffness-scale 0.1
    assert result["metrics"]["sway_frequency"]["unit"] == "1/s"
    assert "divergence rate" in result["metrics"]["sway_frequency"]["description"]
    assert len(result["warnings"]) == 1 and "unstable" in result["warnings"][0]
    assert err == [f"stance sensitivity: warning: {result['warnings'][0]}"]


class _Boom:
    def __init__(self, error):
        self.error = error

    def __call__(self, args):
        raise self.error


@pytest.mark.parametrize(
    "error, status, line",
    [
        (
            RuntimeError("boom\nsecond line"),
            1,
            "internal error: RuntimeError: boom (set STANCE_DEBUG=1 for the traceback)",
        ),
        (MemoryError(), 1, "out of memory: the request needs more memory than this machine has"),
        (
            FileNotFoundError(2, "No such file or directory", "/no/such/trace.csv"),
            2,
            "/no/such/trace.csv: No such file or directory",
        ),
    ],
)
def test_an_unexpected_exception_is_one_line(capsys, monkeypatch, error, status, line):
    import stance_jax.cli.linearise as command

    monkeypatch.setattr(command, "run", _Boom(error))
    code, out, err = run(capsys, "linearise")
    assert (
        code == status and len(err) == 1 and err[0].startswith(f"stance linearise: error: {line}")
    ), err
    monkeypatch.setenv("STANCE_DEBUG", "1")
    with pytest.raises(type(error)):
        main(["linearise"])
