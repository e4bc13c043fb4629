"""Experiment design (fit.design): the frequency-domain Fisher information against the
time-domain Kalman information of the known-input likelihood, the optimised amplitudes against an
independent constrained solver (scipy's SLSQP), the constraints as realised, the design's gain
over a flat multisine, and the Bayesian criterion."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from fit.design import (
    Constraints,
    DesignError,
    Truth,
    assess,
    design,
    experiment,
    line_information,
    time_domain_information,
)
from fit.design.criteria import criterion, feasible_scale
from fit.design.optimise import optimise_amplitudes
from fit.design.prior import truth_prior
from stance_jax.stimulus import ExternalTorque, Multisine, SurfaceTilt

EXPERIMENT = experiment()


@pytest.mark.parametrize(
    "kind, rms",
    [(ExternalTorque, 20.0), (SurfaceTilt, math.radians(0.8))],
    ids=["torque", "surface"],
)
def test_frequency_domain_information_matches_the_kalman_likelihoods(kind, rms):
    """Within 5 % on the diagonal of the inverse (60 s, random phases: the information does not
    depend on them); the time domain filters a response from rest with a broad start."""
    signal = Multisine.design(20.0, 0.05, 3.0, slope=1.0, rms=rms, phases="random", seed=3)
    info = line_information(EXPERIMENT, kind, signal.frequencies(), 60.0)
    F_freq = np.asarray(info.information(jnp.asarray(signal.amplitudes)))
    F_time = time_domain_information(EXPERIMENT, kind(signal), 60.0, realisations=4)
    keep = np.diagonal(F_time) > 0
    assert keep.sum() == (6 if kind is ExternalTorque else 7)  # the weights that do not enter
    np.testing.assert_array_equal(np.asarray(info.held) == 0, keep)
    inv_freq = np.diagonal(np.linalg.inv(F_freq[np.ix_(keep, keep)]))
    inv_time = np.diagonal(np.linalg.inv(F_time[np.ix_(keep, keep)]))
    np.testing.assert_allclose(inv_freq, inv_time, rtol=0.05)


def test_optimised_amplitudes_match_an_independent_constrained_solver():
    """Five lines, both limits active or not: Adam on the feasible boundary against SLSQP on the
    line powers with the two rms limits as inequality constraints."""
    signal = Multisine.design(4.0, 0.5, 3.0)  # 0.75, 1.25, ..., 2.75 Hz
    info = line_information(EXPERIMENT, ExternalTorque, signal.frequencies(), 60.0)
    info = info.only(("passive_stiffness",))
    limits = (math.radians(0.5), 15.0)
    solution = optimise_amplitudes(info, limits, "A")
    assert solution.converged
    h2 = np.abs(np.asarray(info.transfer)) ** 2

    scale = float(np.mean(np.asarray(solution.amplitudes) ** 2))

    def log_criterion(q):  # q: the line powers in units of the mean power found
        return jnp.log(criterion(info, jnp.sqrt(jnp.clip(q, 1e-300) * scale), "A"))

    sway = h2 * scale / 2 / limits[0] ** 2
    stimulus = np.full(len(h2), scale / 2 / limits[1] ** 2)
    best = scipy.optimize.minimize(
        lambda q: float(log_criterion(jnp.asarray(q))),
        np.full(len(h2), 0.5 / max(sway.sum(), stimulus.sum())),
        jac=lambda q: np.asarray(jax.grad(log_criterion)(jnp.asarray(q))),
        method="SLSQP",
        bounds=[(0, None)] * len(h2),
        constraints=[
            {"type": "ineq", "fun": lambda q: 1 - sway @ q, "jac": lambda q: -sway},
            {"type": "ineq", "fun": lambda q: 1 - stimulus @ q, "jac": lambda q: -stimulus},
        ],
        options={"ftol": 1e-12, "maxiter": 500},
    )
    assert best.success, best.message
    ours = float(jnp.log(criterion(info, solution.amplitudes, "A")))
    assert ours == pytest.approx(float(log_criterion(jnp.asarray(best.x))), abs=2e-3)
    assert float(feasible_scale(info, solution.amplitudes, limits)) == pytest.approx(1.0, 1e-9)


def test_the_design_cuts_the_passive_stiffness_error_threefold_against_a_flat_multisine():
    """180 s of torque, 0.5 deg rms sway, 30 N m rms: the limits hold as
    realised, one of them exactly, and the designed multisine's standard error of the passive
    stiffness is at most a third of the flat 0.05-3 Hz multisine's under the same limits."""
    limits = Constraints(math.radians(0.5), stimulus_rms=30.0)
    d = design(EXPERIMENT, ExternalTorque, limits)
    flat = assess(EXPERIMENT, ExternalTorque, Multisine.design(20.0, 0.05, 3.0), limits, 180.0)
    a = d.assessment
    assert d.converged
    assert a.sway_rms <= math.radians(0.5) * (1 + 1e-9)
    assert a.stimulus_rms <= 30.0 * (1 + 1e-9)
    assert max(a.sway_rms / math.radians(0.5), a.stimulus_rms / 30.0) == pytest.approx(1, 1e-9)
    assert a.stimulus_rms == pytest.approx(a.signal.rms(), rel=1e-9)
    assert a.std_errors["passive_stiffness"] * 3 <= flat.std_errors["passive_stiffness"]
    # a weight the torque does not move is undetermined, not zero
    assert a.std_errors["proprioceptive_weight"] == math.inf


def test_a_peak_limit_is_met_as_realised():
    limits = Constraints(math.radians(0.5), stimulus_rms=30.0, stimulus_peak=40.0)
    d = design(EXPERIMENT, ExternalTorque, limits, duration_s=60.0)
    a = d.assessment
    assert a.binding == "stimulus_peak"
    assert a.stimulus_peak == pytest.approx(40.0, rel=1e-9)
    assert a.signal.peak() == pytest.approx(40.0, rel=1e-9)
    assert a.stimulus_rms < 30.0 and a.sway_rms < math.radians(0.5)


@pytest.mark.slow
def test_the_bayesian_design_is_best_on_average_over_its_prior():
    """Over the prior's draws the prior-averaged design's mean criterion is no worse than that of
    the design for the nominal truth alone."""
    truth, draws = truth_prior({"passive_stiffness_mgh": {"mean": 0.6, "sd": 0.25}}, 6, seed=1)
    nominal = experiment(truth)
    prior = jax.vmap(experiment)(draws)
    limits = Constraints(math.radians(0.5), stimulus_rms=30.0)
    kwargs = dict(duration_s=60.0, period_s=10.0, band_hz=(0.1, 3.0))
    robust = design(nominal, ExternalTorque, limits, prior=prior, **kwargs)
    plain = design(nominal, ExternalTorque, limits, **kwargs)
    f = robust.assessment.signal.frequencies()
    infos = jax.vmap(lambda e: line_information(e, ExternalTorque, f, 60.0))(prior)
    infos = infos.only(("passive_stiffness",))

    def mean_criterion(d):
        a = jnp.asarray(d.assessment.signal.amplitudes)
        return float(jnp.mean(jax.vmap(lambda i: criterion(i, a, "A"))(infos)))

    assert mean_criterion(robust) <= mean_criterion(plain) * (1 + 1e-3)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(targets=("stiffness",)), "target(s)"),
        (dict(duration_s=50.0), "whole number"),
        (dict(band_hz=(0.05, 6.0)), "Nyquist"),
        (dict(band_hz=(0.051, 0.052)), "no odd harmonic"),
        (dict(criterion="E"), "criterion"),
        (dict(targets=("visual_weight",)), "does not reach"),
    ],
)
def test_impossible_designs_are_refused(kwargs, words):
    with pytest.raises(DesignError, match=words.replace("(", r"\(").replace(")", r"\)")):
        design(EXPERIMENT, ExternalTorque, Constraints(stimulus_rms=30.0), **kwargs)


def test_a_prior_that_is_not_a_truth_is_refused():
    with pytest.raises(DesignError, match="prior names"):
        truth_prior({"stiffness": 1.0})
    with pytest.raises(DesignError, match="mean"):
        truth_prior({"control_delay": {"mean": 0.1}})
    with pytest.raises(DesignError, match="weights"):
        truth_prior({"proprioceptive_weight": 0.9, "visual_weight": 0.3})
    nominal, draws = truth_prior({"control_delay": {"mean": 0.15, "sd": 0.05}}, 50)
    assert nominal == Truth(control_delay=0.15)
    assert np.all(np.asarray(draws.control_delay) > 0)
    assert abs(float(np.mean(draws.control_delay)) - 0.15) < 3 * 0.05 / math.sqrt(50) + 0.01
