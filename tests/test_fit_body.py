"""Fits on the subject's own body (docs/subjects.md): a 55 kg, 1.60 m subject's noise-driven sway
fitted with the body known recovers the stiffness scale in the same vmapped batch as a thesis-body
trace; the per-m g h values and the active fits' passive-stiffness prior use the subject's m g h
(55 * 9.81 * 0.511 * 1.60 by hand); the command line's ``body`` of a shared force-plate trial is
the mass of the mean vertical force and the height of heights_m.tsv."""

import contextlib
import io
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fit import ControlGain, ParameterSpace, Scale, StochasticObjective, fit_batch
from fit.active import PASSIVE_STIFFNESS_PRIOR_MGH, LogNormal, PassivePrior, passive_stiffness_prior
from fit.derived import passive_elastic_stiffness, stiffness_decomposition
from stance_jax.cli import main
from stance_jax.io.trace import Trace
from stance_jax.model import QuasiStaticModel
from stance_jax.model import anthropometry as A
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.verification.noise_driven import simulate_noise_driven

MGH = 55 * 9.81 * (0.55 - 0.039) * 1.60  # 441.1 N m/rad
MGH_THESIS = 75 * 9.81 * 0.87  # 640.1 N m/rad
SUBJECT = {"mass_kg": 55.0, "height_m": 1.60, "format": "csv"}


@pytest.fixture(scope="module")
def subject(thesis):
    return A.subject_params(thesis, A.SubjectBody(55.0, 1.60))


def _trace(params, key, metadata):
    """60 s of noise-driven sway at 20 Hz (damping x 10, noise 1 N m s^0.5, 0.2 mrad)."""
    y = simulate_noise_driven(params.scaled(1.0, 10.0), 1.0, 2e-4, 0.05, 1200, key)
    return Trace(np.arange(1200) * 0.05, np.asarray(y), f"body {metadata}", metadata)


def _noise(source, metadata):
    """A trace of white noise (for what does not depend on the data)."""
    y = 1e-3 * np.random.default_rng(0).normal(size=200)
    return Trace(np.arange(200) * 0.05, y, source, metadata)


def test_each_trace_of_a_batch_is_fitted_on_its_own_body(thesis, subject):
    """One vmapped batch: the subject's trace (mass and height in its metadata) and a thesis-body
    trace (none); both recover stiffness_scale 1 within 2 SE, each reporting its own body."""
    traces = [
        _trace(subject, jax.random.PRNGKey(3), SUBJECT),
        _trace(thesis, jax.random.PRNGKey(4), {}),
    ]
    results = fit_batch(traces, [Scale("stiffness"), Scale("damping")], "stochastic")
    for result in results:
        assert result.converged, result.message
        lo, hi = result.interval("stiffness_scale")
        assert lo <= 1.0 <= hi and abs(result.estimates["stiffness_scale"] - 1) < 0.05
    mine, thesis_body = (r.options["body"] for r in results)
    assert mine["mgh_Nm_per_rad"] == pytest.approx(MGH, rel=1e-12)
    assert (mine["mass_kg"], mine["height_m"], mine["source"]) == (55.0, 1.60, "given")
    assert mine["com_height_m"] == pytest.approx(0.511 * 1.60)
    assert thesis_body["source"] == "thesis"
    assert thesis_body["mgh_Nm_per_rad"] == pytest.approx(75 * 9.81 * 0.87)


def test_per_mgh_values_and_the_prior_use_the_subjects_mgh(subject):
    """fit.derived divides by the subject's m g h; the default prior of stiffness_scale is
    0.6 +/- 0.3 of the subject's m g h (fit.active)."""
    trace = _noise("subject", SUBJECT)  # the values below do not depend on the data
    model = ClosedLoop(QuasiStaticModel(), DelayedPD(300.0, 100.0, 0.1))
    objective = StochasticObjective.from_trace(trace, model=model, base=subject)
    space = ParameterSpace(
        objective.free_quantities([Scale("stiffness"), ControlGain("stiffness")])
    )
    objective = objective.bind(space)
    u = objective.internal_start(objective.start_values({"stiffness_scale": 0.5}))
    out = stiffness_decomposition(objective, u, np.zeros((len(u), len(u))), [])
    passive = 0.5 * float(passive_elastic_stiffness(subject))
    assert out["mgh_Nm_per_rad"] == pytest.approx(MGH, rel=1e-12)
    assert out["passive_elastic"]["per_mgh"] == pytest.approx(passive / MGH, rel=1e-9)
    assert out["total"]["per_mgh"] == pytest.approx((passive + 300.0) / MGH, rel=1e-9)
    mean, sd = passive_stiffness_prior(subject)
    per_scale = float(passive_elastic_stiffness(subject)) / MGH
    assert (mean * per_scale, sd * per_scale) == pytest.approx(PASSIVE_STIFFNESS_PRIOR_MGH)


def test_the_passive_prior_follows_each_body_inside_one_batch(thesis, subject):
    """``PassivePrior`` (0.6 +/- 0.45 m g h, log-normal) read on a body equals the log-normal of
    ``stiffness_scale`` with that body's own mean and sd (``passive_stiffness_prior``), up to a
    constant: one prior value serves a vmapped batch of bodies; the two bodies' priors differ."""
    prior = PassivePrior(*PASSIVE_STIFFNESS_PRIOR_MGH)
    scales = jnp.linspace(0.02, 0.5, 7)
    for params in (thesis, subject):
        own = LogNormal(*passive_stiffness_prior(params))
        gap = jax.vmap(lambda v, p=params: prior.log_density_on(v, p) - own.log_density(v))(scales)
        assert np.ptp(np.asarray(gap)) < 1e-12
    medians = [passive_stiffness_prior(p)[0] for p in (thesis, subject)]
    assert medians[1] / medians[0] == pytest.approx(
        float(passive_elastic_stiffness(thesis))
        / MGH_THESIS
        / (float(passive_elastic_stiffness(subject)) / MGH)
    )


def test_the_command_lines_body_of_a_force_plate_trial(shared_data):
    """``stance fit --json`` of control_1_trial_0: body mass = mean total vertical force / 9.81
    (0.1 %: the reader averages the low-passed force), height 1.50 m from heights_m.tsv."""
    path = shared_data / "forceplate" / "control_1_trial_0.tsv"
    names = path.read_text().splitlines()[0].split("\t")
    table = np.loadtxt(path, skiprows=1, delimiter="\t")
    vertical = [i for i, n in enumerate(names) if n.endswith("Fvert (N)")]
    mass = table[:, vertical].sum(axis=1).mean() / 9.81
    heights = dict(
        line.split() for line in (path.parent / "heights_m.tsv").read_text().splitlines()
    )
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        status = main(
            [
                "fit",
                str(path),
                "--objective",
                "stochastic",
                "--sample-rate",
                "10",
                "--free",
                "stiffness_scale",
                "--json",
                "--quiet",
            ]
        )
    assert status in (0, 1)
    body = json.loads(stdout.getvalue())["body"]
    height = float(heights["control_1"])
    assert body["source"] == "force plates + heights_m.tsv" and body["height_m"] == height
    assert body["mass_kg"] == pytest.approx(mass, rel=1e-3)
    assert body["mgh_Nm_per_rad"] == pytest.approx(body["mass_kg"] * 9.81 * 0.511 * height)
