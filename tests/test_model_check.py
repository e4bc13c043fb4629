"""A passive stochastic fit that does not converge is checked against the active model on the same
samples (fit.model_check): the wrong model is exit 0 with the comparison, never "ran off"."""

import json
import types

import pytest

from fit.free import ControlGain, NoiseCorner, Scale
from fit.model_check import is_passive, verdict, verdict_line
from stance_jax.cli import main
from stance_jax.model.control import DelayedPD

RAN_OFF = "stiffness_scale ran off by more than 1e5 from the start (the likelihood keeps improving)"


def _fits(active_converged: bool, delta_aic: float):
    passive = types.SimpleNamespace(message=RAN_OFF, converged=False)
    active = types.SimpleNamespace(
        converged=active_converged,
        message="converged" if active_converged else "max_steps reached",
        estimates={},
        std_errors={},
        derived={},
        comparison={"delta_aic": delta_aic, "delta_bic": delta_aic + 5},
    )
    return passive, active


@pytest.mark.parametrize(
    "converged, delta_aic, expected",
    [
        (True, -40.0, "wrong model"),
        (True, -3.0, "wrong model"),
        (True, 3.0, "undecided"),
        (False, -40.0, "wrong model"),
        (False, -9.0, "undecided"),
        (False, float("nan"), "undecided"),
    ],
)
def test_the_verdict_needs_the_aic_to_prefer_a_converged_active_fit_or_decisively_any(
    converged, delta_aic, expected
):
    """A converged active fit decides by the sign of delta AIC; one that stopped short (its
    likelihood a lower bound on its maximum) only below -10; a non-finite one never."""
    check = verdict(*_fits(converged, delta_aic))
    assert check["verdict"] == expected
    line = verdict_line(check)
    assert "ran off by more than 1e5 from the start" in line
    assert "(the likelihood" not in line  # the passive fit's advice is in the JSON only
    assert ("does not describe this recording" in line) == (expected == "wrong model")
    stopped_short = expected == "wrong model" and not converged
    assert ("stopped short: max_steps reached" in line) == stopped_short


def test_a_fit_is_passive_without_controller_or_control_quantities():
    assert is_passive([Scale("stiffness"), Scale("damping")], None)
    assert not is_passive([Scale("stiffness")], DelayedPD(600.0, 200.0, 0.15))
    assert not is_passive([Scale("stiffness"), ControlGain("delay")], None)
    assert not is_passive([Scale("stiffness"), NoiseCorner()], None)


@pytest.mark.slow
def test_the_default_passive_fit_of_an_actively_controlled_recording_is_the_wrong_model(
    shared_data, tmp_path, capsys, monkeypatch
):
    """control_1_trial_0: the passive likelihood keeps improving as the stiffness runs off (the
    sway goes into the measurement noise); the active model on the same samples converges and wins
    by the AIC, whose arithmetic (2k - 2 ln L) is checked from the comparison's own entries."""
    trial = str(shared_data / "forceplate" / "control_1_trial_0.tsv")
    argv = ["fit", trial, "--format", "forceplate", "--objective", "stochastic", "--json"]
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    check = report["model_check"]
    assert report["converged"] is False and "ran off" in report["message"]
    assert check["verdict"] == "wrong model" and check["active_converged"] is True
    comparison = check["comparison"]
    for entry in (comparison["active"], comparison["passive"]):
        k = len(entry["free"])
        assert entry["aic"] == pytest.approx(2 * k - 2 * entry["log_likelihood"], rel=1e-12)
    assert check["delta_aic"] == pytest.approx(
        comparison["active"]["aic"] - comparison["passive"]["aic"], rel=1e-12
    )
    assert check["delta_aic"] < -10
    assert check["active_derived"]["mgh_Nm_per_rad"] == pytest.approx(
        report["body"]["mgh_Nm_per_rad"], rel=1e-12
    )  # the check fits the same subject's body
    assert "no files written" in captured.err
    assert not out.exists()  # nothing written, the folder this run made removed again

    import fit.model_check

    undecided = verdict(*_fits(False, -9.0))
    monkeypatch.setattr(fit.model_check, "model_check", lambda *a, **k: undecided)
    assert main(argv[:-1]) == 1  # without --json
    err = capsys.readouterr().err
    assert "the active check did not settle it" in err and "no files written" in err
