"""``fit.fit`` on values: objectives, free quantities and solvers.

* a new objective plugs in by subclassing ``AbstractObjective``: the Gaussian mean of samples with
  known SD is recovered with its textbook standard error ``sigma / sqrt(n)``, by every solver;
* free quantities are values, their bounds and priors given on them (names are the command
  line's grammar, tests/test_free_names.py): a tissue scale multiplies exactly its column of the
  thesis table, transforms invert and priors add their log-density;
* a solver written outside the library (plain gradient descent) plugs into the one loop;
* outcomes are ``fit.RESULTS``; ``throw=True`` raises for a fit that did not converge;
* ``fit.fit`` on a ``TrajectoryObjective`` gives ``fit_trace``'s estimates, and a single stochastic
  ``fit_trace`` never enters the distributed machinery.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fit
import helpers
from fit.objective import Report
from fit.solvers import Run
from fit.solvers.base import ACTIVE, evaluate
from fit.uncertainty import summarise
from stance_jax.io import read_trace
from stance_jax.io.trace import Trace
from stance_jax.model import QuasiStaticModel
from stance_jax.model.params import data_file, thesis_parameters


class GaussianMean(fit.AbstractObjective):
    """Samples ``y`` (``weight`` 0: padding) of known SD ``sigma`` about a free mean (the
    quantity ``Mean`` below)."""

    y: jax.Array
    weight: jax.Array
    sigma: float = 1.0
    space: fit.ParameterSpace | None = eqx.field(static=True, default=None)
    source: str = eqx.field(static=True, default="samples")
    name = "gaussian-mean"
    stackable = True

    def value(self, u):
        mean = self.space.to_values(u)[0]
        return 0.5 * jnp.sum(self.weight * (self.y - mean) ** 2) / self.sigma**2

    def linearise(self, u):
        value, grad = jax.value_and_grad(self.value)(u)
        info = jnp.full((1, 1), jnp.sum(self.weight) / self.sigma**2)
        return fit.Linearisation(value, grad, info, jnp.isfinite(value))

    def free_quantities(self, free):
        return list(free)

    def bind(self, space):
        return dataclasses.replace(self, space=space)

    def default_solver(self):
        return fit.FisherScoring()

    def default_max_steps(self):
        return 50

    def start_values(self, given):
        return self.space.default_start(thesis_parameters()) | dict(given)

    def internal_start(self, values):
        return np.asarray(self.space.to_internal(values))

    def stages(self):
        return [(self, "")]

    def length(self):
        return int(self.y.shape[-1])

    def optimised_form(self, length):
        pad = length - self.length()
        return dataclasses.replace(
            self, y=jnp.pad(self.y, (0, pad)), weight=jnp.pad(self.weight, (0, pad))
        )

    def report(self, u, lin, *, value, seed):
        stats = summarise(
            self.space,
            u,
            np.asarray(lin.information),
            np.asarray(lin.grad),
            1,
            list(self.space.names),
        )
        return Report(stats, {}, {}, {}, {})


@dataclasses.dataclass(frozen=True)
class Mean(fit.free.AbstractFree):
    """The mean of :class:`GaussianMean` (identity transform, no effect on the body)."""

    transform: fit.free.AbstractTransform = fit.Identity()
    prior: fit.Normal | None = None
    kind = "nuisance"
    name = "mean"
    unit = "1"

    def default_start(self, base):
        return 0.0

    def apply(self, params, value):
        return params


class GradientDescent(fit.AbstractFitSolver):
    """Steps of ``rate`` times the gradient; converged when the Newton decrement is below ``tol``
    (written here, outside the library, to show that a solver plugs in)."""

    rate: float = 0.5
    tol: float = 1e-6
    name = "gradient-descent"
    rewhiten_rounds = 0

    def init(self, objective, U0, max_steps):
        return {"u": U0, "steps": 0, "max_steps": max_steps, "history": [[] for _ in U0]}

    def _decrement(self, objective, u):
        value, grad, info, ok = evaluate(objective, u)
        return value, grad, np.sqrt(np.einsum("rp,rpq,rq->r", grad, np.linalg.inv(info), grad))

    def step(self, objective, state):
        value, grad, _ = self._decrement(objective, state["u"])
        u = state["u"] - self.rate * grad / np.asarray(evaluate(objective, state["u"])[2])[:, 0]
        for r, h in enumerate(state["history"]):
            h.append(float(value[r]))
        return state | {"u": u, "steps": state["steps"] + 1}

    def terminate(self, objective, state):
        _, _, decrement = self._decrement(objective, state["u"])
        return state["steps"] >= state["max_steps"] or bool((decrement < self.tol).all())

    def postprocess(self, objective, state):
        _, _, decrement = self._decrement(objective, state["u"])
        status = np.where(
            decrement < self.tol, fit.RESULTS.successful, fit.RESULTS.max_steps_reached
        )
        return Run(state["u"], np.full(len(status), state["steps"]), status, state["history"])

    def progress(self, state):
        return state["steps"], 0.0

    def loosened(self, tol):
        return GradientDescent(self.rate, max(self.tol, tol))


SAMPLES = np.random.default_rng(3).normal(1.7, 0.5, size=400)


@pytest.mark.parametrize(
    "solver",
    helpers.FIT_SOLVERS + [GradientDescent()],
    ids=helpers.FIT_SOLVER_IDS + ["gradient-descent"],
)
def test_a_new_objective_plugs_in_and_gives_the_textbook_standard_error(solver):
    objective = GaussianMean(jnp.asarray(SAMPLES), jnp.ones(len(SAMPLES)), 0.5)
    result = fit.fit(objective, [Mean()], solver, max_steps=2000, throw=True)
    se = 0.5 / math.sqrt(len(SAMPLES))
    assert result.std_errors["mean"] == pytest.approx(se, rel=1e-12)
    # every solver stops within its tolerance, 1e-3 standard errors, of the optimum
    assert abs(result.estimates["mean"] - SAMPLES.mean()) < 1e-3 * se
    assert result.objective == "gaussian-mean"
    assert result.options["method"] == fit.solvers.as_solver(solver).name


def test_many_recordings_fit_as_one_batch_each_with_its_own_estimate():
    objectives = [
        GaussianMean(jnp.asarray(SAMPLES[k::3]), jnp.ones(len(SAMPLES[k::3])), 0.5)
        for k in range(3)
    ]
    results = fit.fit(objectives, [Mean()])
    for k, r in enumerate(results):
        se = 0.5 / math.sqrt(len(SAMPLES[k::3]))  # the padding is ignored
        assert r.std_errors["mean"] == pytest.approx(se, rel=1e-12)
        assert abs(r.estimates["mean"] - SAMPLES[k::3].mean()) < 1e-3 * se
        assert r.converged


def test_outcomes_are_results_and_throw_raises():
    objective = GaussianMean(jnp.asarray(SAMPLES), jnp.ones(len(SAMPLES)), 0.5)
    capped = fit.fit(objective, [Mean()], GradientDescent(rate=1e-3), max_steps=2)
    assert not capped.converged and capped.message == fit.RESULTS.max_steps_reached.message
    with pytest.raises(fit.NotConvergedError, match="iteration cap reached"):
        fit.fit(objective, [Mean()], GradientDescent(rate=1e-3), max_steps=2, throw=True)
    assert [r.message for r in fit.RESULTS] == [
        "converged",
        "converged (objective stationary)",
        "iteration cap reached",
        "non-finite objective or gradient",
    ]
    assert ACTIVE < min(fit.RESULTS)


def test_free_quantities_take_bounds_and_priors_and_apply_exactly(thesis):
    assert fit.Nuisance("noise_torque").transform == fit.Log()
    assert fit.Nuisance("alpha0").transform == fit.Identity()
    assert fit.Nuisance("alpha0").bounded(-0.1, 0.1).transform == fit.Bounded(-0.1, 0.1)
    bounded = fit.Scale("stiffness").bounded(0.1, 10.0).with_prior(1.0, 0.5)
    assert bounded == fit.Scale(
        "stiffness", transform=fit.LogBounded(0.1, 10.0), prior=fit.Normal(1.0, 0.5)
    )
    for value in (0.2, 1.0, 9.0):
        assert float(bounded.to_value(bounded.to_internal(value))) == pytest.approx(
            value, rel=1e-12
        )
    space = fit.ParameterSpace([fit.Scale("stiffness", tissue="tendon"), fit.Parameter("k_b_CD")])
    params = space.apply(thesis, jnp.array([2.0, 1234.0]))
    stiffness, base = np.asarray(params.tissue.stiffness), np.asarray(thesis.tissue.stiffness)
    expected = base.copy()
    expected[:, 0] *= 2.0  # the tendon column (a) of every unit, then k_b of unit CD set by value
    expected[1, 1] = 1234.0
    np.testing.assert_array_equal(stiffness, expected)
    np.testing.assert_array_equal(
        np.asarray(params.tissue.damping), np.asarray(thesis.tissue.damping)
    )
    prior_space = fit.ParameterSpace([bounded])
    assert float(prior_space.log_prior(jnp.array([2.0]))) == pytest.approx(
        -0.5 * ((2.0 - 1.0) / 0.5) ** 2
    )
    flat = fit.ParameterSpace([fit.Scale("stiffness", prior=fit.Flat())])  # no prior term
    assert float(flat.log_prior(jnp.array([2.0]))) == 0.0 and flat.describe()[0]["prior"] is None


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda: fit.Scale("stiffnes"), "Scale field"),
        (lambda: fit.Scale("damping", tissue="bone"), "tissue"),
        (lambda: fit.LogBounded(0.0, 1.0), "positive"),
        (lambda: fit.Bounded(1.0, 1.0), "lo < hi"),
        (lambda: fit.Normal(0.0, -1.0), "positive"),
        (lambda: fit.ControlGain("gain"), "control gain"),
        (lambda: fit.ParameterSpace(["stiffness_scale"]), "not a free quantity"),
        (lambda: fit.Scale("stiffness").bounded(0.0, 10.0), "positive"),
    ],
)
def test_bad_free_quantities_are_refused_by_name(bad, match):
    with pytest.raises(fit.FitError, match=match):
        bad()


def test_names_are_refused_where_free_quantities_are_expected():
    """Names (``"stiffness_scale"``) are the command line's grammar; the conveniences take values
    (a type error under the tests' runtime type checks, else a FitError that says so)."""
    with pytest.raises((fit.FitError, TypeError), match="stiffness_scale"):
        fit.fit_trace(None, ["stiffness_scale"])
    with pytest.raises(fit.FitError, match="names such as 'stiffness_scale' are the command"):
        fit.api._values(["stiffness_scale"])


def test_fit_on_a_trajectory_objective_is_fit_traces_fit():
    trace = read_trace(data_file("sample_release.csv"))
    objective = fit.TrajectoryObjective.from_trace(trace, model=QuasiStaticModel())
    free = [fit.Scale("stiffness"), fit.Scale("damping"), fit.Nuisance("alpha0")]
    direct = fit.fit(objective, free, throw=True)
    convenience = fit.fit_trace(
        trace, [fit.Scale("stiffness"), fit.Scale("damping")], model=QuasiStaticModel()
    )
    for name in direct.estimates:
        assert direct.estimates[name] == pytest.approx(convenience.estimates[name], rel=1e-12)
        assert direct.std_errors[name] == pytest.approx(convenience.std_errors[name], rel=1e-9)
    assert direct.estimates["stiffness_scale"] == pytest.approx(0.8, rel=1e-4)  # the trace's truth


def test_a_least_squares_solver_fits_a_trajectory_as_fisher_scoring_does():
    """Levenberg-Marquardt on the residuals reaches Fisher scoring's estimate, and the history it
    reports is the objective's value (converted back from the residuals' sum of squares)."""
    objective = fit.TrajectoryObjective.from_trace(
        read_trace(data_file("sample_release.csv")), model=QuasiStaticModel()
    )
    free = [fit.Scale("stiffness"), fit.Scale("damping"), fit.Nuisance("alpha0")]
    scoring = fit.fit(objective, free, throw=True)
    lm = fit.fit(objective, free, fit.levenberg_marquardt(), throw=True)
    assert lm.options["method"] == "levenberg-marquardt"
    for name, value in scoring.estimates.items():
        assert abs(lm.estimates[name] - value) < 0.05 * scoring.std_errors[name], name
    assert lm.history[-1] == pytest.approx(lm.objective_value, rel=1e-6, abs=1e-6)


def test_the_log_likelihood_leaves_the_prior_out(thesis):
    """With a prior on ``stiffness_scale``, the reported log-likelihood is minus the objective
    *without* the prior at the estimate (an objective built here without priors)."""
    rng = np.random.default_rng(5)
    y = np.cumsum(rng.normal(size=400)) * 1e-4
    trace = Trace(np.arange(400) * 0.05, y - y.mean(), "random walk")
    noise = [fit.Nuisance("noise_torque"), fit.Nuisance("measurement_noise")]
    result = fit.fit_trace(trace, [fit.Scale("stiffness").with_prior(0.5, 0.05)], "stochastic")
    assert result.free == ["stiffness_scale", "noise_torque", "measurement_noise"]
    plain = fit.StochasticObjective.from_trace(trace).bind(
        fit.ParameterSpace([fit.Scale("stiffness"), *noise])
    )
    u = plain.space.to_internal(result.estimates)
    assert result.log_likelihood == pytest.approx(-float(plain.value(u)), rel=1e-9)
    with_prior = fit.ParameterSpace([fit.Scale("stiffness").with_prior(0.5, 0.05), *noise])
    prior_term = -float(with_prior.log_prior(with_prior.to_values(u)))
    assert prior_term > 1e-3  # the prior does pull: the two differ by more than rounding


@pytest.fixture(scope="module")
def sway_trace(thesis):
    """60 s of the passive two-mode model's sway at 20 Hz (exact samples)."""
    from fit.kalman import LinearSDE
    from fit.stochastic import sway_model

    m = sway_model(thesis.scaled(0.3, 5.0))
    y = helpers.linear_trace(LinearSDE(m.A, m.B), 2.0, 2e-4, 0.05, 1200, 2)
    return Trace(np.arange(1200) * 0.05, y, "passive synthetic")


@pytest.mark.parametrize("build", helpers.OBJECTIVES, ids=helpers.OBJECTIVE_IDS)
def test_every_objective_linearises_to_its_finite_differences(build, sway_trace):
    """``linearise``'s gradient is the derivative of ``value`` (central differences) and its
    information is symmetric positive definite, for every kind of objective."""
    trace = (
        read_trace(data_file("sample_release.csv"))
        if build is helpers.OBJECTIVES[0]
        else sway_trace
    )
    objective, free = build(trace)
    objective = objective.bind(fit.ParameterSpace(objective.free_quantities(free)))
    u = objective.internal_start(objective.start_values({}))
    u = u + 0.05 * np.arange(1, len(u) + 1) / len(u)  # off the start, in every coordinate
    lin = objective.linearise(jnp.asarray(u))
    h = 1e-5
    for i in range(len(u)):
        e = np.zeros(len(u))
        e[i] = h
        fd = (
            float(objective.value(jnp.asarray(u + e))) - float(objective.value(jnp.asarray(u - e)))
        ) / (2 * h)
        assert float(lin.grad[i]) == pytest.approx(
            fd, rel=1e-4, abs=1e-6 * abs(float(lin.value))
        ), i
    F = np.asarray(lin.information)
    np.testing.assert_allclose(F, F.T, rtol=1e-10, atol=1e-12 * np.abs(F).max())
    assert np.linalg.eigvalsh(F).min() > 0


def test_a_single_stochastic_fit_does_not_enter_the_distributed_machinery(monkeypatch):
    from stance_jax import processes

    def refuse(*args, **kwargs):
        raise AssertionError("processes.shared entered by a single fit")

    monkeypatch.setattr(processes, "shared", refuse)
    y = np.asarray(SAMPLES[:200]) * 1e-3
    result = fit.fit_trace(
        Trace(np.arange(200) * 0.05, y - y.mean(), "noise"), [fit.Scale("stiffness")], "stochastic"
    )
    assert result.objective == "stochastic"
