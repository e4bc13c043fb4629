"""``stance simulate --controller ... --noise-torque ...``: the closed loop and the
noise the command simulates are the library's, stability is reported, and bad input exits 2."""

import json

import jax
import numpy as np
import pytest

from stance_jax.analysis.linear import max_real_part, state_space
from stance_jax.cli import main
from stance_jax.model import FullModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.params import thesis_parameters
from stance_jax.model.perturbation import lowpass_torque_noise, white_torque_noise
from stance_jax.simulate import simulate

PARAMS = thesis_parameters().scaled(
    0.15, 1.0
)  # passive elastic 0.73 m g h: unstable without control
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


def _run(capsys, argv):
    assert main(["simulate", "--duration", "2", *argv, "--json"]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def test_pd_closed_loop_is_the_librarys_and_reported_stable(capsys):
    out, err = _run(capsys, PD + ["--pade-order", "3"])
    model = ClosedLoop(FullModel(), DelayedPD(400.0, 250.0, 0.12, pade_order=3))
    reference = simulate(PARAMS, 0.01, 2.0, model=model)
    assert out["alpha_final_rad"] == pytest.approx(float(reference.alpha[-1]), rel=1e-9, abs=1e-15)
    assert out["alpha_min_rad"] == pytest.approx(float(reference.alpha.min()), rel=1e-9, abs=1e-15)
    growth = float(max_real_part(state_space(PARAMS, model=model)))
    assert out["closed_loop_stable"] is True and out[
        "closed_loop_max_real_part_per_s"
    ] == pytest.approx(growth, rel=1e-9)
    assert growth < 0 and "warning" not in err
    assert out["controller"] == {
        "name": "pd",
        "control_stiffness_Nm_per_rad": 400.0,
        "control_damping_Nms_per_rad": 250.0,
        "control_delay_s": 0.12,
        "control_integral_Nm_per_rad_s": None,
        "proprioceptive_weight": 0.0,
        "visual_weight": 0.0,
        "pade_order": 3,
        "mgh_Nm_per_rad": pytest.approx(640.1, abs=0.1),
        "control_stiffness_per_mgh": pytest.approx(400 / 640.1, rel=1e-4),
    }
    assert (
        out["noise"]["kind"] == "none"
        and out["stiffness_scale"] == 0.15
        and "internal_torque_max_Nm" in out
    )


@pytest.mark.parametrize(
    "corner", [0.5, pytest.param(None, marks=pytest.mark.slow)], ids=["lowpass", "white"]
)
def test_noise_driven_sway_is_the_seeded_noise_through_the_closed_loop(capsys, corner):
    extra = [] if corner is None else ["--noise-corner-hz", str(corner)]
    out, _ = _run(capsys, PD + ["--alpha0", "0", "--noise-torque", "3", "--seed", "7", *extra])
    key = jax.random.key(7)
    noise = (
        white_torque_noise(key, 2.0, intensity=3.0, sample_rate=100.0)
        if corner is None
        else lowpass_torque_noise(key, 2.0, intensity=3.0, corner_hz=corner)
    )
    reference = simulate(
        PARAMS, 0.0, 2.0, model=ClosedLoop(FullModel(), DelayedPD(400.0, 250.0, 0.12)), torque=noise
    )
    assert np.max(np.abs(reference.alpha)) > 1e-4  # the noise moves the body
    assert out["alpha_max_rad"] == pytest.approx(float(reference.alpha.max()), rel=1e-6)
    assert out["alpha_min_rad"] == pytest.approx(float(reference.alpha.min()), rel=1e-6)
    assert out["noise"] == {
        "noise_torque_Nm_s05": 3.0,
        "noise_corner_hz": corner,
        "kind": "white" if corner is None else "lowpass",
        "seed": 7,
    }


def test_an_unstable_closed_loop_is_reported(capsys):
    argv = [
        "--stiffness-scale",
        "0.15",
        "--controller",
        "pd",
        "--control-stiffness",
        "100",
        "--control-damping",
        "50",
    ]
    out, err = _run(capsys, argv)
    growth = float(
        max_real_part(
            state_space(PARAMS, model=ClosedLoop(FullModel(), DelayedPD(100.0, 50.0, 0.15)))
        )
    )
    assert growth > 0.5 and out["closed_loop_max_real_part_per_s"] == pytest.approx(
        growth, rel=1e-9
    )
    # K_p = 100 N m/rad lies below the static divergence's 170.7: one real root, at any delay
    assert out["closed_loop_stable"] is False and out["closed_loop_unstable_roots_exact"] == 1
    assert len(out["warnings"]) == 1
    assert "unstable" in out["warnings"][0] and f"{growth:.4g}" in out["warnings"][0]
    assert _warning_lines(err) == [f"stance simulate: warning: {out['warnings'][0]}"]


def test_a_long_delay_is_unstable_whatever_the_pade_loop_says(capsys):
    """tau = 5 s: the order-4 Pade loop is stable (-0.2845 1/s) and was reported so; with the exact
    delay 10 roots lie in the right half-plane (the critical delay is 0.143 s)."""
    out, err = _run(capsys, ["--controller", "pd", "--control-delay", "5"])
    assert out["closed_loop_stable"] is False and out["closed_loop_unstable_roots_exact"] == 10
    assert out["closed_loop_max_real_part_per_s"] == pytest.approx(-0.2845, abs=1e-4)
    assert len(out["warnings"]) == 1 and "order-4 Pade closed loop is stable" in out["warnings"][0]
    assert _warning_lines(err) == [f"stance simulate: warning: {out['warnings'][0]}"]


def test_a_failed_run_ends_in_its_one_error_line(capsys):
    """Without --quiet: progress lines never begin ``stance ``; the error is the one line that does,
    the last (the unstable loop's warning does not print as a bare ``warning: ...`` line first)."""
    argv = [
        "simulate",
        "--duration",
        "2",
        "--max-steps",
        "20",
        "--stiffness-scale",
        "0.15",
        "--controller",
        "pd",
        "--control-stiffness",
        "100",
        "--control-damping",
        "50",
    ]
    assert main(argv) == 1
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == ""
    assert [line for line in lines if line.startswith("stance ")] == lines[-1:]
    assert lines[-1].startswith("stance simulate: error: solver rodas5-lu failed after 20 steps")
    assert lines[:-1], lines
    assert not any(line.startswith(("warning", "error")) for line in lines[:-1]), lines


def _warning_lines(err):
    return [line for line in err.splitlines() if "warning" in line]


def test_passive_run_keeps_its_keys_and_says_so(capsys):
    out, _ = _run(capsys, ["--duration", "1"])
    assert out["controller"] == {"name": "passive"} and out["closed_loop_stable"] is None
    assert out["solver"]["name"] == "exprk4"


@pytest.mark.parametrize(
    "argv, words",
    [
        (PD + ["--control-delay", "-0.1"], "--control-delay"),
        (PD + ["--control-delay", "0"], "--control-delay"),
        (["--controller", "pd", "--control-stiffness", "nan"], "--control-stiffness"),
        (["--controller", "pd", "--control-damping", "inf"], "--control-damping"),
        (["--controller", "pd", "--control-integral", "-inf"], "--control-integral"),
        (["--controller", "pid"], "invalid choice: 'pid'"),
        (["--control-stiffness", "400"], "--controller pd"),
        (["--controller", "pd", "--pade-order", "0"], "--pade-order: '0' is outside 1..12"),
        (["--controller", "pd", "--pade-order", "50"], "--pade-order: '50' is outside 1..12"),
        (["--noise-torque", "-1"], "--noise-torque"),
        (["--noise-corner-hz", "1"], "--noise-torque"),
    ],
)
def test_bad_controller_input_exits_2_with_one_line(capsys, argv, words):
    try:
        status = main(["simulate", "--duration", "1", *argv, "--json"])
    except SystemExit as exit_:
        status = exit_.code
    captured = capsys.readouterr()
    assert status == 2 and captured.out == ""
    lines = [line for line in captured.err.splitlines() if not line.startswith("simulating")]
    assert len(lines) == 1 and words in lines[0]
