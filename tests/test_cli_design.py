"""``stance design``: its files and JSON, the written stimulus simulated by ``stance simulate
--stimulus FILE`` and fitted back by ``stance fit`` with the standard error it predicted, and bad
input as one line (exit 2)."""

import json

import numpy as np
import pytest

from stance_jax.cli import main
from stance_jax.io import read_trace

DESIGN = ["design", "--kind", "torque", "--max-torque-rms", "30", "--duration", "60"]


def _status(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exit_:
        return exit_.code


@pytest.mark.slow
def test_a_designed_torque_is_simulated_and_fitted_back(tmp_path, capsys):
    design_dir, run_dir = tmp_path / "design", tmp_path / "run"
    assert main([*DESIGN, "--out", str(design_dir), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in design_dir.iterdir()) == sorted(
        ["stimulus.csv", "spectrum.csv", "design.json", "design.png"]
    )
    assert json.loads((design_dir / "design.json").read_text()) == out
    for key in ("predicted_std_errors", "flat_std_errors", "prts_std_errors", "crest_factor"):
        assert key in out
    assert out["sway_rms_deg"] <= 0.5 + 1e-9 and out["stimulus_rms"] <= 30 + 1e-9
    table = np.genfromtxt(design_dir / "stimulus.csv", delimiter=",", names=True)
    assert table.dtype.names == ("time_s", "torque_Nm")
    assert np.diff(table["time_s"]) == pytest.approx(0.01) and table["time_s"][-1] == 60.0
    assert np.sqrt(np.mean(table["torque_Nm"][:-1] ** 2)) == pytest.approx(
        out["stimulus_rms"], 1e-3
    )

    v = out["truth_values"]
    loop = ["--controller", "pd", "--control-stiffness", str(v["control_stiffness"])]
    loop += ["--control-damping", str(v["control_damping"]), "--control-delay"]
    loop += [str(v["control_delay"]), "--stiffness-scale", str(v["stiffness_scale"])]
    simulate = ["simulate", "--duration", "60", *loop, "--noise-torque", str(v["noise_torque"])]
    simulate += ["--seed", "5", "--alpha0", "0", "--stimulus", str(design_dir / "stimulus.csv")]
    assert main([*simulate, "--out", str(run_dir), "--quiet"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    trace = run_dir / "trajectory.csv"
    assert read_trace(trace).stimulus.kind == "torque"
    free = "stiffness_scale,control_stiffness,control_damping,control_delay"
    fit = ["fit", str(trace), "--objective", "stochastic", "--controller", "pd", "--free", free]
    assert main([*fit, "--bounds", "measurement_noise=1e-7:1e-2", "--json", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["converged"] is True
    predicted = out["predicted_std_errors"]["passive_stiffness"] * v["stiffness_scale"] / 0.73
    estimate, se = result["estimates"]["stiffness_scale"], result["std_errors"]["stiffness_scale"]
    assert abs(estimate - v["stiffness_scale"]) < 3 * predicted
    assert 0.7 < se / predicted < 1.4  # the fit's own standard error, as the design predicted


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--max-tilt-rms-deg", "2"], "--max-tilt-rms-deg/--max-tilt-peak-deg apply to --kind"),
        (["--target", "stiffness"], "target(s) ['stiffness']"),
        (["--band", "0.05", "6"], "Nyquist"),
        (["--duration", "50"], "whole number"),
        (["--max-sway-deg", "-1"], "--max-sway-deg"),
    ],
)
def test_bad_design_input_exits_2_with_one_line(tmp_path, capsys, argv, words):
    assert _status([*DESIGN, *argv, "--out", str(tmp_path / "d")]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and words in lines[-1] and lines[-1].startswith("stance design: ")
    assert [ln for ln in lines if ln.startswith("stance ")] == [lines[-1]]
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    "text, words",
    [
        ("not json", "not JSON"),
        ('{"stiffness_scale": 1}', "prior names ['stiffness_scale']"),
        ('{"control_delay": {"mean": 0.15}}', "expected {'mean': m, 'sd': s}"),
        ("[1, 2]", "expected an object"),
    ],
)
def test_a_prior_file_that_is_not_a_parameter_set_is_refused(tmp_path, capsys, text, words):
    prior = tmp_path / "prior.json"
    prior.write_text(text)
    assert _status([*DESIGN, "--prior", str(prior)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("stance design: error: ") and words in line, line
