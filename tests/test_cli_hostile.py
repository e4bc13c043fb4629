"""Hostile numeric input to ``stance simulate``, ``linearise`` and ``fit`` (a first pass and
what a second pass found): every number outside its option's range is bad input, exit 2 and one
line naming the option and the range, before anything is computed; a failed computation's error is
the one line of stderr that begins ``stance ``, progress or not."""

import json
import re

import pytest

from stance_jax.cli import main
from stance_jax.cli._controller import DAMPING_LIMIT, GAIN_LIMIT
from stance_jax.model.params import data_file

SAMPLE = str(data_file("sample_release.csv"))
PD = ["--controller", "pd"]


def _status(capsys, argv):
    """(exit status, stdout, stderr lines) of ``stance argv`` in this process."""
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's refusals
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err.splitlines()


@pytest.mark.parametrize(
    "argv, line",
    [
        (
            ["simulate", "--max-steps", "99999999999999999999"],
            "argument --max-steps: '99999999999999999999' is outside 1..2147483647",
        ),
        (["simulate", "--max-steps", "0"], "argument --max-steps: '0' is outside 1..2147483647"),
        (["simulate", "--rtol", "1e300"], "argument --rtol: '1e300' is outside 1e-12..0.1"),
        (["simulate", "--rtol", "0"], "argument --rtol: '0' is outside 1e-12..0.1"),
        (
            ["simulate", "--noise-torque", "1e300"],
            "argument --noise-torque: '1e300' is outside 0..1000 N m s^0.5 (at 1000 the body "
            "falls within 0.1 s)",
        ),
        (
            ["simulate", "--fall-angle", "10", "--alpha0", "3"],
            "argument --fall-angle: '10' is not below pi/2 = 1.5708 rad (the body horizontal: a "
            "start beyond it is upside down)",
        ),
        (
            ["simulate", *PD, "--control-stiffness", "1e300"],
            "argument --control-stiffness: '1e300' is outside 0..100000 N m/rad",
        ),
        (
            ["linearise", *PD, "--control-stiffness", "1e300"],
            "argument --control-stiffness: '1e300' is outside 0..100000 N m/rad",
        ),
        (
            ["fit", SAMPLE, *PD, "--control-stiffness", "1e300"],
            "argument --control-stiffness: '1e300' is outside 0..100000 N m/rad",
        ),
        (
            ["linearise", *PD, "--control-damping", "1e5"],
            "argument --control-damping: '1e5' is outside 0..10000 N m s/rad",
        ),
        (
            ["simulate", *PD, "--control-damping=-1"],
            "argument --control-damping: '-1' is outside 0..10000 N m s/rad",
        ),
        (
            ["simulate", *PD, "--control-integral", "1e6"],
            "argument --control-integral: '1e6' is outside 0..100000 N m/(rad s)",
        ),
        (
            ["linearise", *PD, "--control-delay", "1e300"],
            "argument --control-delay: '1e300' is outside 0..10 s",
        ),
        (
            ["simulate", "--noise-torque", "1", "--noise-corner-hz", "1e300"],
            "--noise-corner-hz 1e+300: expected at most half --sample-rate (50 Hz); above it the "
            "noise is white at the output's sampling (leave --noise-corner-hz out)",
        ),
        (
            ["linearise", "--d-pole=-1e300"],
            "--d-pole: -1e+300 is outside -10000..-0.001 rad/s (a stable root of D - d)",
        ),
    ],
)
def test_numbers_outside_their_range_are_bad_input(capsys, argv, line):
    """Before: --max-steps 1e20 ended 'internal error: OverflowError', --noise-corner-hz 1e300
    'internal error: TypeError' (both exit 1); --rtol 1e300 reported a 5-step run, --fall-angle 10
    simulated a body started upside down (exit 0); K_p 1e300 ran 57 s to the step limit; K_d 1e5
    was called stable by an exact-delay analysis that did not see its crossover; --d-pole -1e300
    overflowed (3.21)'s factors into margins of 0 dB and 0 deg."""
    command = argv[0]
    duration = ["--duration", "1"] if command == "simulate" else []
    code, out, err = _status(capsys, [*argv, *duration, "--quiet"])
    assert (code, out) == (2, "")
    assert err == [f"stance {command}: error: {line}"]


@pytest.mark.parametrize("stiffness", [0.0, GAIN_LIMIT])
def test_the_largest_damping_gain_keeps_its_crossover_in_the_exact_analysis(thesis, stiffness):
    """At K_d = DAMPING_LIMIT (and tau = 0.15 s) the exact-delay count over 1e-2..1e3 rad/s, the
    band ``exact_unstable_roots`` searches, is the count over a band a thousand times wider; at
    K_d = 1e5 the default band saw none of the 82 roots."""
    import jax

    from stance_jax.analysis import closed_loop as cl
    from stance_jax.model.control import DelayedPD

    plant = jax.jit(cl.linear_plant)(thesis)
    count = jax.jit(cl.exact_unstable_roots, static_argnums=(2, 3, 4))
    controller = DelayedPD(stiffness, DAMPING_LIMIT, 0.15)
    default = float(count(plant, controller, 1e-2, 1e3, 6000))
    assert default == float(count(plant, controller, 1e-2, 1e6, 12000)) and default > 0


def test_a_failed_linearise_ends_in_its_one_error_line(capsys, tmp_path):
    """Without --quiet: progress lines never begin ``stance ``; the error is the one line that does,
    the last (``grep '^stance [a-z]*: error:'`` finds it)."""
    document = json.loads(data_file("thesis_parameters.json").read_text())
    for name, entry in document["parameters"].items():
        entry["value"] *= 1e300 if name.startswith("k_") else 1
    path = tmp_path / "stiff.json"
    path.write_text(json.dumps(document))
    code, out, err = _status(capsys, ["linearise", "--params", str(path), "--json"])
    assert (code, out) == (1, "")
    assert err[0].startswith("linearising (damped-100, stiffness x1, damping x1) ...")
    assert [line for line in err if line.startswith("stance ")] == err[-1:]
    assert err[-1].startswith("stance linearise: error: the linearisation cannot resolve")


def test_the_step_limit_names_the_option_to_change(capsys):
    """A run that reaches its step limit says which option raises it, in the command line's words
    (the library's ``max_steps``, "Try increasing `max_steps`", is ``--max-steps`` here)."""
    argv = ["simulate", "--duration", "5", "--noise-torque", "1", "--max-steps", "50", "--quiet"]
    code, out, err = _status(capsys, argv)
    assert (code, out) == (1, "") and len(err) == 1
    assert err[0].startswith(
        "stance simulate: error: solver exprk4 failed after 50 steps (--max-steps 50): "
    )
    assert "Try increasing --max-steps." in err[0] and "max_steps" not in err[0]


def test_a_reduction_beyond_the_resolved_states_says_which_order_to_choose(capsys):
    """``--order 16`` (1..17 accepted): only 13-14 of the thesis set's 18 Hankel singular values
    are above 0 (the count at rounding level varies), and balancing divides by the rest; the failure
    (exit 1) says to lower ``--order``, not only "the reduced model is not finite"."""
    code, out, err = _status(capsys, ["linearise", "--order", "16", "--quiet"])
    assert (code, out, len(err)) == (1, "", 1)
    match = re.fullmatch(
        r"stance linearise: error: the balanced reduction to order 16 is not finite: (\d+) of the "
        r"18 Hankel singular values are above 0 \(balancing divides by their square roots\); "
        r"choose a lower --order",
        err[0],
    )
    assert match and 2 <= int(match.group(1)) < 16, err
