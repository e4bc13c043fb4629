"""Synthetic recovery under delayed neural feedback (docs/fitting.md, "Active control").

Traces simulated by the project's own nonlinear FULL model (18 states) closed by ``DelayedPD`` and
driven by first-order low-pass torque noise (``lowpass_torque_noise``), plus white measurement
noise, all seeds in one vmapped diffrax solve; fitted by the stochastic objective (the linear
quasi-static closed loop, Kalman likelihood at 5 Hz) as one vmapped batch (``fit_batch``), with the
passive stiffness and the noise corner known (quiet stance does not separate passive from neural
stiffness: docs/fitting.md, "Identifiability").  The truth is known, so every assertion is against
it: 2-sigma coverage per free group and the total stiffness (passive elastic 3129 x
stiffness_scale + K_p).  ``benchmarks/recovery.py`` runs the full table (20 seeds, 600 s).
"""

import warnings

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fit import ControlGain, FisherScoring, ParameterSpace, Scale, fit_batch
from helpers import ACTIVE_TRUTH as TRUTH
from stance_jax.io.trace import Trace
from stance_jax.model import FullModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.perturbation import lowpass_torque_noise
from stance_jax.simulate import sample_times, solve
from stance_jax.solver.settings import SolverSettings

TOTAL = 3129.0 * TRUTH["stiffness_scale"] + TRUTH["control_stiffness"]  # 869 N m/rad = 1.36 m g h
FREE = [ControlGain("stiffness"), ControlGain("damping"), ControlGain("delay")]
REPORTED = [q.name for q in FREE] + ["noise_torque", "measurement_noise"]  # nuisances free too
NOISE_RATE_HZ = 100.0


@eqx.filter_jit
def _solve_seeds(model, params, z0, ts, knots, torques, max_steps):
    """The full model's sway angle for every noise torque, one vmapped solve stepping to every knot
    of the torque (its kinks), rtol 1e-4: 8e-7 rad from rtol 1e-8 over 60 s
    (benchmarks/recovery.py)."""
    with (
        warnings.catch_warnings()
    ):  # SolverSettings holds its controller as static; here it is built under jit
        warnings.filterwarnings("ignore", message="A JAX array is being set as static")
        controller = dfx.ClipStepSizeController(
            dfx.PIDController(rtol=1e-4, atol=1e-8), step_ts=knots
        )
        settings = SolverSettings(
            model.default_settings.solver, stepsize_controller=controller, max_steps=max_steps
        )
    sol = jax.vmap(lambda torque: solve(model, params, z0, ts, torque, settings=settings))(torques)
    return sol.state[:, :, 0], sol.ok


def _full_model_traces(thesis, seeds, duration):
    params = ParameterSpace([Scale("stiffness")]).apply(
        thesis, jnp.array([TRUTH["stiffness_scale"]])
    )
    model = ClosedLoop(
        FullModel(),
        DelayedPD(TRUTH["control_stiffness"], TRUTH["control_damping"], TRUTH["control_delay"]),
    )
    torques = jax.vmap(
        lambda key: lowpass_torque_noise(
            key,
            duration,
            intensity=TRUTH["noise_torque"],
            corner_hz=TRUTH["noise_corner_hz"],
            sample_rate=NOISE_RATE_HZ,
        )
    )(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))
    ts = sample_times(duration, 100.0)
    knots = jnp.arange(torques.values.shape[-1], dtype=jnp.float64) / NOISE_RATE_HZ
    alpha, ok = _solve_seeds(
        model,
        params,
        model.initial_state(0.0, params),
        ts,
        knots,
        torques,
        int(400 * duration) + 10_000,
    )
    assert bool(jnp.all(ok))
    traces = [
        Trace(
            np.asarray(ts),
            np.asarray(a)
            + TRUTH["measurement_noise"] * np.random.default_rng(seed).normal(size=len(ts)),
            f"full model under DelayedPD, seed {seed}",
        )
        for seed, a in zip(seeds, alpha)
    ]
    return params, traces


def _fit(params, traces):
    """Started away from the truth; Fisher scoring, as the passive stiffness is known and the
    information well conditioned: the same estimates as the active default optx.BFGS to 1e-5
    relative, 50x faster (4 seeds x 300 s).  It can stall where BFGS does not (seed 1 at 600 s:
    tau 0.071 s, iteration cap), which the convergence test reports
    (benchmarks/recovery.py --method)."""
    return fit_batch(
        traces,
        FREE,
        "stochastic",
        controller=DelayedPD(600.0, 200.0, 0.12),
        base=params,
        noise_corner_hz=TRUTH["noise_corner_hz"],
        method=FisherScoring(),
    )


def _covered(result, name):
    """The 2-sigma interval covers the truth; a fit that did not converge counts as a miss."""
    lo, hi = result.interval(name)
    return result.converged and lo <= TRUTH[name] <= hi


@pytest.fixture(scope="module")
def recovery(thesis):
    """10 seeds of 300 s at 100 Hz (fitted at 5 Hz: 1500 samples each)."""
    params, traces = _full_model_traces(thesis, list(range(10)), 300.0)
    return _fit(params, traces)


@pytest.mark.slow
def test_recovery_covers_the_truth_in_8_of_10_seeds(recovery):
    """The 2-sigma intervals cover the truth in >= 8 of 10 seeds for each free group, misses
    including fits that did not converge (at a true coverage of 95 % a group covers fewer than 8
    with probability 1.2 %; measured, seeds 0-9 at 300 s: K_p 10, K_d 9, tau 10, sigma_w 9,
    measurement noise 9).  At least 9 of 10 converge (measured: 10).  Which seeds stall is a matter
    of round-off: Fisher scoring from the controller's start can stop at the iteration cap on the
    ridge towards tau ~ 0.07 s and measurement noise 0, and the fit then reports it as not
    converged; seed 7 does so under XLA's default fusion emitters, not under the loop emitters the
    tests compile with (tests/conftest.py)."""
    assert sum(r.converged for r in recovery) >= 9, [r.message for r in recovery if not r.converged]
    covered = {name: sum(_covered(r, name) for r in recovery) for name in REPORTED}
    assert all(k >= 8 for k in covered.values()), covered


@pytest.mark.slow
def test_recovery_total_stiffness_within_5_percent_in_every_converged_seed(recovery):
    """Total stiffness (passive elastic + K_p) within 5 % of the truth in every seed whose fit
    converged (measured at 300 s, 10 seeds: at most 4.1 %), and K_p unbiased and its standard
    errors calibrated over those seeds: the mean of the estimates within 3 standard errors of that
    mean, their scatter within a factor 1.5 of the median reported standard error (measured 399.7
    N m/rad, SD 19.8, median standard error 21.2)."""
    converged = [r for r in recovery if r.converged]
    kp = np.array([r.estimates["control_stiffness"] for r in converged])
    errors = (3129.0 * TRUTH["stiffness_scale"] + kp) / TOTAL - 1
    assert np.max(np.abs(errors)) < 0.05, errors
    sd, se = np.std(kp, ddof=1), np.median([r.std_errors["control_stiffness"] for r in converged])
    assert abs(kp.mean() - TRUTH["control_stiffness"]) < 3 * sd / np.sqrt(len(kp)), (kp.mean(), sd)
    assert 1 / 1.5 < sd / se < 1.5, (sd, se)
