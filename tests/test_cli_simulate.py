"""``stance simulate``: the JSON contract, files written, and bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from stance_jax.cli import main
from stance_jax.model.params import save


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_json_contract(capsys):
    out = _json(
        capsys,
        ["simulate", "--condition", "damped-100", "--alpha0", "0.01", "--duration", "2", "--json"],
    )
    for key in (
        "alpha_final_rad",
        "internal_torque_max_Nm",
        "internal_torque_min_Nm",
        "internal_torque_mean_Nm",
        "gravity_torque_max_Nm",
        "gravity_torque_min_Nm",
        "unit_torque_max_Nm",
        "solver",
    ):
        assert key in out
    assert set(out["unit_torque_max_Nm"]) == {"AB", "CD", "EF", "GH"}
    assert out["solver"]["steps"] > 0 and out["solver"]["name"] == "exprk4"
    assert out["internal_torque_min_Nm"] == pytest.approx(-15.57, abs=5e-3)  # Table 5.1
    assert out["gravity_torque_max_Nm"] == pytest.approx(320.04 * np.sin(0.01), rel=1e-4)


def test_scales_multiply_the_condition(capsys):
    half = _json(capsys, ["simulate", "--condition", "damped-50", "--duration", "1", "--json"])
    same = _json(capsys, ["simulate", "--stiffness-scale", "0.5", "--duration", "1", "--json"])
    assert half["alpha_final_rad"] == pytest.approx(same["alpha_final_rad"], rel=1e-9)
    full = _json(capsys, ["simulate", "--duration", "1", "--json"])
    assert half["alpha_final_rad"] != pytest.approx(full["alpha_final_rad"], rel=1e-3)


def test_out_writes_csv_and_png_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    result = _json(capsys, ["simulate", "--duration", "1", "--out", str(out), "--json"])
    table = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert table["alpha_rad"][0] == pytest.approx(0.01)
    assert table["alpha_rad"][-1] == pytest.approx(result["alpha_final_rad"])
    assert len(table) == 101 and (out / "simulation.png").stat().st_size > 10_000
    before = (out / "trajectory.csv").read_bytes()
    assert main(["simulate", "--duration", "0.5", "--out", str(out)]) == 2
    assert "exist" in capsys.readouterr().err
    assert (out / "trajectory.csv").read_bytes() == before
    assert main(["simulate", "--duration", "0.5", "--out", str(out), "--overwrite", "--json"]) == 0
    assert len(np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)) == 51


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--condition", "damped-10"], "--condition: invalid choice: 'damped-10'"),
        (["--duration", "0"], "--duration: '0' must be positive"),
        (["--duration", "-3"], "--duration: '-3' must be positive"),
        (["--alpha0", "nan"], "--alpha0: 'nan' is not finite"),
        (["--alpha0", "inf"], "--alpha0: 'inf' is not finite"),
        (["--stiffness-scale", "-1"], "--stiffness-scale: '-1' is outside 0..100"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(capsys, argv, fragment):
    with pytest.raises(SystemExit) as info:
        main(["simulate", *argv])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and len(err.splitlines()) == 1


def test_bad_parameter_file_exit_2(tmp_path, capsys, thesis):
    path = tmp_path / "p.json"
    save(thesis, path)
    document = json.loads(path.read_text())
    del document["parameters"]["c_b_EF"]
    document["parameters"]["k_q_AB"] = {"value": 1.0, "unit": "N/m"}
    path.write_text(json.dumps(document))
    assert main(["simulate", "--params", str(path), "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert str(path) in err and "k_q_AB" in err and len(err.splitlines()) == 1


def test_step_limit_is_a_failure_not_a_result(capsys):
    assert main(["simulate", "--duration", "5", "--max-steps", "50", "--json"]) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and "(--max-steps 50)" in captured.err


@pytest.mark.parametrize("alpha0", ["3", "3.14159", "-3.14159", "6.3", "0.1483", "-0.0919"])
def test_a_start_outside_the_base_of_support_is_bad_input(capsys, alpha0):
    """alpha0 = 3 rad (upside down: sin(3) h lies inside the foot) is bad input, not a fall."""
    assert main(["simulate", "--duration", "2", f"--alpha0={alpha0}", "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.splitlines() == [
        f"stance simulate: error: alpha0 = {float(alpha0)!r} rad starts the body fallen; "
        "expected a lean between -0.09181 and 0.1482 rad (base of support)"
    ]


def test_zero_stiffness_is_a_fall(capsys):
    """No tissue stiffness is a fall, not the step limit ("no upright equilibrium"): its tendon
    balance is 0/0 and ExpRK4's one linearisation has no equilibrium.  The fall is the limit of
    small scales."""
    fell = _json(capsys, ["simulate", "--stiffness-scale", "0", "--duration", "5", "--json"])
    assert fell["fell"] is True and fell["fall_direction"] == "forward"
    assert fell["solver"]["name"] == "rodas5"
    small = _json(capsys, ["simulate", "--stiffness-scale", "1e-3", "--duration", "5", "--json"])
    assert small["solver"]["name"] == "rodas5"
    assert small["fall_time_s"] == pytest.approx(1.0312, abs=1e-4)
    assert fell["fall_time_s"] == pytest.approx(1.0287, abs=1e-4)


def test_noise_sets_the_step_limit(capsys):
    """3 s of white noise sampled at 2 kHz takes ~115,000 steps, beyond a fixed limit of 100,000:
    the limit grows with the noise samples (50 steps per noise sample)."""
    out = _json(
        capsys,
        [
            "simulate",
            "--duration",
            "3",
            "--sample-rate",
            "2000",
            "--noise-torque",
            "1",
            "--json",
            "--quiet",
        ],
    )
    assert out["fell"] is False and 100_000 < out["solver"]["steps"] < 50 * 6001


def test_console_script_entry_point():
    result = subprocess.run(
        [sys.executable, "-m", "stance_jax", "simulate", "--duration", "0.2", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1])["alpha0_rad"] == 0.01


def test_console_script_ends_with_the_commands_status_and_its_whole_output(tmp_path):
    """The script ends with os._exit after flushing (cli._exit): the status, the output and the
    files survive it."""
    bad = subprocess.run(
        [sys.executable, "-m", "stance_jax", "simulate", "--duration", "-1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and bad.stdout == "" and "--duration" in bad.stderr
    out = tmp_path / "run"
    good = subprocess.run(
        [
            sys.executable,
            "-m",
            "stance_jax",
            "simulate",
            "--duration",
            "0.5",
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert good.returncode == 0, good.stderr
    summary = json.loads(good.stdout.strip().splitlines()[-1])
    trajectory = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert trajectory.shape[0] == 51 and trajectory[-1, 1] == pytest.approx(
        summary["alpha_final_rad"], abs=1e-12
    )
    assert (out / "simulation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
