"""Property-based test of the command line's contract, with hypothesis.

Every command's parser is driven with random option values: numbers from 1e-300 to 1e300 of both
signs, ``nan``/``inf`` spellings, garbage text, and paths to a folder, a binary file and a missing
file. Whatever the input: the exit status is 0, 1 or 2; a refusal (1 or 2) is at most one line on
stderr (``--quiet`` silences progress) and leaves no ``--out`` folder behind; a success with
``--json`` prints one JSON object with no ``NaN`` or ``Infinity``.  The commands run in this process
(``stance_jax.cli.main``).

Cost is bounded by the strategies: linearise, sensitivity, sweep and fit always get an unusable
``--params`` (so they stop before any compilation, after every check that precedes it); simulate
also gets cheap valid runs (<= 2 s at 20-200 Hz), and sweep two 1 s points (marked slow).
"""

import contextlib
import io
import json
import pathlib
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stance_jax.cli import main
from stance_jax.model.params import data_file

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    """A folder, a binary file, a missing file and JSON nested too deeply to parse."""
    root = tmp_path_factory.mktemp("fuzz")
    binary = root / "binary.json"
    binary.write_bytes(bytes(range(256)) * 4)
    deep = root / "deep.json"
    deep.write_text("[" * 100_000)
    return {"folder": root, "binary": binary, "missing": root / "missing.json", "deep": deep}


NUMBERS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e300, 5e-324]),
    st.integers(min_value=-(10**30), max_value=10**30),
).map(repr)
NONFINITE = st.sampled_from(["nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e999"])
GARBAGE = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=12)
SPECS = st.sampled_from(
    [
        "1:1:1",
        "0:1:2",
        "1:0:2",
        "1:2:0",
        "1:2:-3",
        "a:b:c",
        "1:2",
        "nan:1:2",
        "1e300:1e301:2",
        "1:2:1e9",
        "-1:2:2",
    ]
)


def values(paths):
    """Any value an option may be given: mostly numbers, also non-finite spellings, text and
    paths."""
    return st.one_of(
        NUMBERS, NUMBERS, NONFINITE, GARBAGE, st.sampled_from([str(p) for p in paths.values()])
    )


OPTIONS = {
    "simulate": [
        "--alpha0",
        "--duration",
        "--sample-rate",
        "--rtol",
        "--max-steps",
        "--fall-angle",
        "--noise-torque",
        "--noise-corner-hz",
        "--seed",
        "--stiffness-scale",
        "--damping-scale",
        "--condition",
        "--params",
    ],
    "linearise": [
        "--order",
        "--d-pole",
        "--stiffness-scale",
        "--damping-scale",
        "--control-stiffness",
        "--control-delay",
        "--pade-order",
        "--condition",
    ],
    "sensitivity": [
        "--metric",
        "--duration",
        "--seed",
        "--from-fit",
        "--trace",
        "--stiffness-scale",
        "--damping-scale",
    ],
    "sweep": [
        "--stiffness-scale",
        "--damping-scale",
        "--param",
        "--duration",
        "--alpha0",
        "--seed",
        "--chunk-size",
        "--perturbation",
        "--model",
    ],
    "fit": [
        "--sample-rate",
        "--height",
        "--mass",
        "--restarts",
        "--seed",
        "--objective",
        "--free",
        "--start",
        "--bounds",
        "--prior",
        "--likelihood-rate",
        "--controller",
        "--format",
    ],
}
"""The options drawn for each command (those that take a value)."""


def check_contract(argv, out_folder: pathlib.Path):
    """Run ``stance argv`` and assert the contract; returns the exit status."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            code = main(argv)
        except SystemExit as exit_:  # argparse
            code = exit_.code
    lines = [line for line in stderr.getvalue().splitlines() if line.strip()]
    assert code in (0, 1, 2), (argv, code, lines)
    if code != 0:
        assert len(lines) <= 1, (argv, lines)
        assert not out_folder.exists() or not any(out_folder.iterdir()), (
            argv,
            list(out_folder.iterdir()),
        )
    elif "--json" in argv:
        document = json.loads(stdout.getvalue(), parse_constant=_no_constant)
        assert isinstance(document, dict), argv
    return code


def _no_constant(name):
    raise AssertionError(f"stdout has the non-JSON constant {name}")


def drawn_options(draw, command, paths):
    names = draw(st.lists(st.sampled_from(OPTIONS[command]), min_size=1, max_size=3, unique=True))
    argv = []
    for name in names:
        value = draw(SPECS if command == "sweep" and name.endswith("scale") else values(paths))
        argv += [name, value] if not value.startswith("-") else [f"{name}={value}"]
    return argv


@st.composite
def refused_before_computing(draw, command, paths):
    """Random options and an unusable --params: the command must stop before compiling anything."""
    argv = (
        [command]
        if command != "fit"
        else [
            command,
            draw(
                st.sampled_from(
                    [str(data_file("sample_release.csv"))] + [str(p) for p in paths.values()]
                )
            ),
        ]
    )
    argv += drawn_options(draw, command, paths)
    argv += [
        "--params",
        draw(st.sampled_from([str(p) for p in paths.values()])),
        "--json",
        "--quiet",
    ]
    return argv


@pytest.mark.parametrize("command", ["linearise", "sensitivity", "sweep", "fit", "simulate"])
def test_random_options_with_an_unusable_parameter_file(command, paths, tmp_path):
    @SETTINGS
    @given(argv=refused_before_computing(command, paths))
    def check(argv):
        out = tmp_path / "out"
        assert check_contract(argv + ["--out", str(out)], out) in (1, 2)

    check()


@st.composite
def cheap_simulations(draw, paths):
    """simulate runs that may compute (<= 2 s at 20-200 Hz), with one random option besides."""
    duration = draw(st.floats(min_value=0.05, max_value=2.0))
    rate = draw(st.floats(min_value=20.0, max_value=200.0))
    argv = ["simulate", "--duration", repr(duration), "--sample-rate", repr(rate)]
    name = draw(
        st.sampled_from(
            [
                "--alpha0",
                "--stiffness-scale",
                "--damping-scale",
                "--noise-torque",
                "--fall-angle",
                "--max-steps",
                "--rtol",
                "--seed",
            ]
        )
    )
    value = draw(st.one_of(NUMBERS, NONFINITE, st.sampled_from(["0.02", "0.5", "1", "2", "1e-3"])))
    return argv + [f"{name}={value}", "--json", "--quiet"]


@pytest.mark.slow
def test_random_cheap_simulations(paths, tmp_path):
    @settings(SETTINGS, max_examples=8)
    @given(argv=cheap_simulations(paths))
    def check(argv):
        out = tmp_path / "out"
        code = check_contract(argv + ["--out", str(out)], out)
        if code == 0:
            shutil.rmtree(out)  # the next example starts without the folder

    check()


@pytest.mark.slow
def test_random_two_point_sweeps(paths, tmp_path):
    @settings(SETTINGS, max_examples=5)
    @given(
        alpha0=st.one_of(NUMBERS, st.sampled_from(["0.01", "0.02"])),
        spec=st.sampled_from(["0.9:1:2", "1:1.1:2", "0.5:1:2"]),
    )
    def check(alpha0, spec):
        out = tmp_path / "sweep.nc"
        argv = [
            "sweep",
            "--stiffness-scale",
            spec,
            "--duration",
            "1",
            f"--alpha0={alpha0}",
            "--json",
            "--quiet",
        ]
        code = check_contract(argv, out)
        assert code in (0, 1, 2)

    check()
