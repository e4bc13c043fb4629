"""Stochastic fits (objective 3b): noise-driven sway, Kalman likelihood, batches.

Synthetic noise-driven traces (made with the *full* 18-state
linearisation, exactly sampled, not with the 2-mode model the likelihood uses) with known
stiffness, damping and noise intensity; the fit's 2-sigma intervals cover the truth in most
of 20 seeds.  The likelihood gradient agrees with finite differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fit import Nuisance, ParameterSpace, Scale, StochasticObjective, fit_batch, fit_trace
from fit import stochastic as st
from stance_jax.analysis.linear import state_space
from stance_jax.io.trace import Trace
from stance_jax.verification.noise_driven import simulate_noise_driven

TRUE = {"stiffness_scale": 1.0, "damping_scale": 10.0, "noise_torque": 1.0}
MEAS = 2e-4
DT, N, SEEDS = 0.05, 2400, 20
FREE = [Scale("stiffness"), Scale("damping")]


@pytest.fixture(scope="module")
def traces(thesis):
    params = thesis.scaled(TRUE["stiffness_scale"], TRUE["damping_scale"])
    keys = jax.random.split(jax.random.PRNGKey(2026), SEEDS)
    ys = jax.jit(
        jax.vmap(lambda k: simulate_noise_driven(params, TRUE["noise_torque"], MEAS, DT, N, k))
    )(keys)
    t = np.arange(N) * DT
    return [Trace(t, np.asarray(y), f"noise-driven seed {i}") for i, y in enumerate(ys)]


@pytest.fixture(scope="module")
def batch(traces):
    return fit_batch(traces, FREE, objective="stochastic")


def test_two_sigma_intervals_cover_truth_in_most_seeds(batch):
    assert all(r.converged for r in batch), [r.message for r in batch if not r.converged]
    for name, value in TRUE.items():
        covered = sum(r.interval(name)[0] <= value <= r.interval(name)[1] for r in batch)
        assert covered >= 16, (
            f"{name}: truth inside the 2-sigma interval in only {covered} of {SEEDS} seeds"
        )
    # and the estimates are informative: stiffness to a few per cent, noise intensity to ~5 %
    assert np.median([r.std_errors["stiffness_scale"] for r in batch]) < 0.03
    assert np.median([r.std_errors["noise_torque"] for r in batch]) < 0.06
    # measured and model spectra agree where the sway lives (rms log10 ratio below 0.3)
    assert np.median([r.goodness["spectrum_log10_rms_ratio_below_1Hz"] for r in batch]) < 0.3


def test_batch_equals_single_fit(traces, batch):
    single = fit_trace(traces[3], FREE, objective="stochastic")
    for name in single.free:
        assert single.estimates[name] == pytest.approx(batch[3].estimates[name], rel=1e-6)


def test_sway_model_keeps_the_slow_pair_exactly(thesis):
    """Modal truncation: the 2-state model has the full model's two slowest eigenvalues,
    stable (thesis: -0.013727 +/- 6.51395i rad/s) or unstable (20 % stiffness)."""
    for scale in (1.0, 0.2):
        params = thesis.scaled(scale, 1.0)
        full = np.linalg.eigvals(np.asarray(state_space(params, jnp.zeros(18)).A))
        slow = np.sort_complex(full[np.argsort(np.abs(full))][:2])
        reduced = np.sort_complex(np.linalg.eigvals(np.asarray(st.sway_model(params).A)))
        np.testing.assert_allclose(reduced, slow, rtol=1e-8, atol=1e-10)
    pair = np.linalg.eigvals(np.asarray(st.sway_model(thesis).A))
    assert np.max(pair.imag) == pytest.approx(6.51395, abs=1e-5)
    assert pair.real[0] == pytest.approx(-0.013727, abs=1e-6)
    assert np.all(
        np.linalg.eigvals(np.asarray(st.sway_model(thesis.scaled(0.2, 1.0)).A)).real.max() > 0
    )


def test_likelihood_gradient_and_unstable_parameters(traces, thesis):
    """6c for 3b: forward-mode and reverse-mode gradients vs central differences, at a stable
    and at an unstable parameter set (stiffness scale 0.2: upright equilibrium unstable)."""
    space = ParameterSpace(FREE + [Nuisance("noise_torque"), Nuisance("measurement_noise")])
    y = traces[0].angle_rad
    data = st.StochasticData(jnp.asarray(y - y.mean()), jnp.asarray(DT), jnp.ones(N))
    objective = StochasticObjective(space, thesis, data)

    def nll(u):  # the Kalman NLL written out: innovations of the filter, the first 2 left out
        v = space.to_values(u)
        e, S = st.innovations(st.sway_model(space.apply(thesis, v)), v[2], v[3], data)
        return 0.5 * jnp.sum((jnp.log(2 * jnp.pi * S) + e**2 / S)[2:])

    for scales in ((1.1, 8.0), (0.2, 1.0)):
        u = jnp.log(jnp.array([*scales, 1.2, 3e-4]))
        lin = objective.linearise(u)
        value, grad, info, ok = lin.value, lin.grad, lin.information, lin.ok
        assert bool(ok) and np.isfinite(float(value))
        assert float(value) == pytest.approx(float(nll(u)), rel=1e-12)
        fd = np.array([(nll(u + e) - nll(u - e)) / 2e-6 for e in 1e-6 * jnp.eye(4)])
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(jax.grad(nll)(u), fd, rtol=1e-5, atol=1e-4)
        assert np.all(np.linalg.eigvalsh(np.asarray(info)) > 0)


def test_fit_from_unstable_start_is_never_silently_wrong(traces):
    """From stiffness scale 0.2 (upright unstable) the likelihood is finite, but the optimiser
    drifts to a degenerate optimum (all variance as measurement noise, stiffness -> infinity).
    That must be reported as not converged, not returned as an estimate."""
    r = fit_trace(traces[0], FREE, objective="stochastic", start={"stiffness_scale": 0.2})
    if r.converged:
        lo, hi = r.interval("stiffness_scale", z=3)
        assert lo <= 1.0 <= hi
    else:
        assert "ran off" in r.message or "cap" in r.message


def test_restarts_are_reproducible(traces):
    a = fit_trace(traces[1], FREE, objective="stochastic", restarts=3, seed=11)
    b = fit_trace(traces[1], FREE, objective="stochastic", restarts=3, seed=11)
    assert a.restart_values == b.restart_values and len(a.restart_values) == 3
    assert a.estimates == b.estimates
