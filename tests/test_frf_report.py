"""The frequency response in a stochastic fit's report: the stimulus' period from its samples, the
model's sway per stimulus against python-control, and a fit of an exact linear closed-loop trace
under a torque multisine whose measured response lies within the bands of the model's."""

import json

import control
import jax.numpy as jnp
import numpy as np
import pytest

import fit
from fit.frf_report import NO_PERIOD, frf_report, stimulus_period
from fit.perturbed import KnownInput, input_matrix, response
from helpers import PD_GAINS, linear_trace
from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.model import ClosedLoop, DelayedPD, QuasiStaticModel
from stance_jax.stimulus import PRTS, ExternalTorque, Multisine, SurfaceTilt

RATE_HZ = 100.0
FREE = [
    fit.Scale("stiffness"),
    fit.ControlGain("stiffness"),
    fit.ControlGain("damping"),
    fit.ControlGain("delay"),
]
TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": PD_GAINS[0],
    "control_damping": PD_GAINS[1],
    "control_delay": PD_GAINS[2],
    "noise_torque": 2.0,
    "measurement_noise": 1e-4,
}
LOOP = ClosedLoop(QuasiStaticModel(), DelayedPD(*PD_GAINS))


def _times(duration_s):
    return np.arange(round(duration_s * RATE_HZ)) / RATE_HZ


def test_the_period_of_a_multisine():
    signal = Multisine.design(20.0, 0.05, 3.0, slope=2.0, rms=30.0)
    period = stimulus_period(np.asarray(signal(jnp.asarray(_times(120.0)))), 1 / RATE_HZ)
    assert period == pytest.approx(20.0, abs=1e-9)


def test_the_period_of_a_prts():
    signal = PRTS(np.radians(2.0))  # 242 states of 0.25 s
    period = stimulus_period(np.asarray(signal(jnp.asarray(_times(130.0)))), 1 / RATE_HZ)
    assert period == pytest.approx(60.5, abs=1e-9)


def test_a_signal_that_does_not_repeat_has_no_period():
    noise = np.random.default_rng(3).normal(size=round(120.0 * RATE_HZ))
    assert stimulus_period(noise, 1 / RATE_HZ) is None
    assert stimulus_period(np.ones(1000), 1 / RATE_HZ) is None  # constant: no stimulus


def _objective(stimulus_kind, values, angle):
    t = _times(len(values) / RATE_HZ)
    record = StimulusRecord(stimulus_kind, np.asarray(values), f"{stimulus_kind}_column")
    trace = Trace(t, np.asarray(angle), "simulated", stimulus=record)
    objective = fit.StochasticObjective.from_trace(trace, model=LOOP, sample_rate=10.0)
    return objective.bind(fit.ParameterSpace(objective.free_quantities(FREE)))


def _internal(objective, values):
    return jnp.asarray(objective.space.to_internal(values))


def test_the_model_response_is_python_controls():
    """A surface tilt (its rate and acceleration enter too): the report's ``model_gain`` and
    ``model_phase_deg`` are ``C (i w I - A)^-1 (G0 + i w G1 - w^2 G2)``, each column by
    python-control's state space."""
    t = _times(30.0)
    tilt = Multisine.design(10.0, 0.1, 2.0, rms=np.radians(0.5))
    objective = _objective("surface", np.asarray(tilt(jnp.asarray(t))), 1e-3 * np.cos(t))
    u = _internal(objective, TRUTH)
    _, frf = frf_report(objective, u, 1e-4 * np.eye(u.shape[0]))
    v = objective.space.to_values(u)
    params, model = objective.model_at(v)
    A = np.asarray(objective.sde(v).A)
    G = np.asarray(input_matrix(model, params, SurfaceTilt))
    assert np.max(np.abs(G[:, 1:])) > 0
    omega = 2 * np.pi * np.asarray(frf["frequency_hz"])
    columns = [control.ss(A, G[:, [j]], np.eye(1, A.shape[0]), 0) for j in range(3)]
    H = sum(
        c.frequency_response(omega).complex.ravel() * (1j * omega) ** j
        for j, c in enumerate(columns)
    )
    lines = [0, len(omega) // 2, len(omega) - 1]
    np.testing.assert_allclose(np.asarray(frf["model_gain"])[lines], np.abs(H)[lines], rtol=1e-9)
    phase = np.degrees(np.unwrap(np.angle(H)))
    np.testing.assert_allclose(
        np.asarray(frf["model_phase_deg"])[lines], phase[lines], rtol=1e-9, atol=1e-9
    )


def test_a_stimulus_that_does_not_repeat_gives_no_frf():
    rng = np.random.default_rng(0)
    values = rng.normal(size=round(60 * RATE_HZ))
    objective = _objective("torque", values, 1e-3 * rng.normal(size=values.shape[0]))
    u = _internal(objective, TRUTH)
    options, frf = frf_report(objective, u, np.eye(u.shape[0]))
    assert frf is None
    assert options["period_s"] is None and options["frf_reason"] == NO_PERIOD
    assert options["kind"] == "torque" and options["unit"] == "N m"
    assert options["rms"] == pytest.approx(np.std(values), rel=1e-12)


def _perturbed_trace():
    """120 s of the exact linear closed loop at TRUTH: the response to a 30 N m multisine torque
    (:func:`fit.perturbed.response`) plus exact samples of the white-noise-driven sway."""
    t = _times(120.0)
    torque = np.asarray(Multisine.design(20.0, 0.05, 3.0, slope=2.0, rms=30.0)(jnp.asarray(t)))
    objective = _objective("torque", torque, 1e-3 * np.sin(t))
    v = objective.space.to_values(_internal(objective, TRUTH))
    params, model = objective.model_at(v)
    sde = objective.sde(v)
    known = KnownInput(jnp.asarray(torque), jnp.asarray(1 / RATE_HZ), kind=ExternalTorque, stride=1)
    driven = np.asarray(response(sde.A, input_matrix(model, params, ExternalTorque), known))
    stochastic = linear_trace(
        sde, TRUTH["noise_torque"], TRUTH["measurement_noise"], 0.01, len(t), 5
    )
    record = StimulusRecord("torque", torque, "torque_Nm")
    return Trace(t, driven + stochastic, "perturbed", stimulus=record)


@pytest.fixture(scope="module")
def result():
    trace = _perturbed_trace()
    objective = fit.StochasticObjective.from_trace(trace, model=LOOP, sample_rate=10.0)
    return fit.fit(objective, FREE, start={k: TRUTH[k] for k in TRUTH if k != "noise_torque"})


def test_the_report_carries_the_stimulus_and_the_residual_spectrum(result):
    assert result.converged, result.message
    stimulus = result.options["stimulus"]
    assert stimulus["kind"] == "torque" and stimulus["unit"] == "N m"
    assert stimulus["period_s"] == pytest.approx(20.0, abs=1e-9)
    assert stimulus["rms"] == pytest.approx(30.0, rel=1e-3)
    assert stimulus["samples"] == 12000
    assert "less the model's response" in result.options["spectrum_of"]
    # the residual's spectrum is the stochastic part's: the model's, without the stimulus' lines
    assert result.goodness["spectrum_log10_rms_ratio_below_1Hz"] < 0.5


def test_the_measured_response_lies_in_the_bands_of_the_models(result):
    frf = json.loads(result.to_json())["frf"]
    gain, model = np.asarray(frf["gain"]), np.asarray(frf["model_gain"])
    low, high = np.asarray(frf["gain_low"]), np.asarray(frf["gain_high"])
    assert len(gain) >= 25
    inside = (low <= model) & (model <= high)
    assert np.mean(inside) >= 0.8
    assert np.mean(np.asarray(frf["coherence"]) > 0.5) > 0.5
    assert np.all(np.asarray(frf["model_gain_low"]) < model)
    assert np.all(model < np.asarray(frf["model_gain_high"]))
    phase_error = np.asarray(frf["phase_deg"]) - np.asarray(frf["model_phase_deg"])
    assert np.median(np.abs(phase_error)) < 10.0
    phase_low, phase_high = np.asarray(frf["phase_low_deg"]), np.asarray(frf["phase_high_deg"])
    model_phase = np.asarray(frf["model_phase_deg"])
    assert np.mean((phase_low <= model_phase) & (model_phase <= phase_high)) >= 0.8


def test_the_result_saves_and_reloads_its_frf(result, tmp_path):
    result.save(tmp_path / "fit.json")
    again = fit.FitResult.load(tmp_path / "fit.json")
    assert again.frf == result.frf


def test_the_fit_figure_adds_a_bode_plot(result, tmp_path):
    from fit.plots import fit_figure

    with_frf = fit_figure(result, tmp_path / "fit.png")
    without = fit_figure(fit.FitResult(**{**result.__dict__, "frf": None}))
    assert len(with_frf.axes) == len(without.axes) + 2
    assert (tmp_path / "fit.png").stat().st_size > 0
    gain, phase = with_frf.axes[-3:-1]
    assert gain.get_xscale() == phase.get_xscale() == "log"
    assert "gain" in gain.get_ylabel() and "phase" in phase.get_ylabel()
