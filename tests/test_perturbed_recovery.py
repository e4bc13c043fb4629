"""Synthetic recovery under a stimulus (docs/recovery_stimuli.md): the passive stiffness, which
quiet stance cannot tell from K_p, recovered from perturbed stance.

Traces simulated by the nonlinear FULL model (18 states) closed by ``DelayedPD`` at the quiet-stance
recovery's truth (tests/helpers.py ``ACTIVE_TRUTH``) with sensory weights W_P 0.7, W_V 0.2, under
the best stimulus of docs/identifiability_stimuli.md (a surface-tilt multisine rising as f^2,
0.05-3 Hz, scaled to 0.5 deg rms of forced sway) plus low-pass torque noise and white measurement
noise, all seeds in one vmapped diffrax solve; fitted by the known-input stochastic objective
(quasi-static closed loop, Kalman likelihood at 10 Hz) as one vmapped batch with the stiffness
scale free under a flat prior (the data, not the active fits' default prior, decide), K_p, K_d,
tau, W_P and the nuisances; the noise corner known.  8 seeds of 60 s, not the full 20 of 120 s
(see the coverage test); ``benchmarks/perturbed_recovery.py`` runs the full table for all three
kinds.
"""

import warnings

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fit import ControlGain, FisherScoring, Flat, Scale, fit_batch
from fit.derived import gravitational_stiffness, passive_elastic_stiffness
from fit.perturbed import KnownInput, input_matrix, response
from helpers import ACTIVE_TRUTH
from stance_jax.analysis.linear import state_space
from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.model import FullModel, QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.inputs import SummedInputs
from stance_jax.model.perturbation import lowpass_torque_noise
from stance_jax.simulate import sample_times, solve
from stance_jax.solver.settings import SolverSettings
from stance_jax.stimulus import Multisine, SurfaceTilt

TRUTH = ACTIVE_TRUTH | {"control_proprioceptive_weight": 0.7, "control_visual_weight": 0.2}
FREE = [
    Scale("stiffness", prior=Flat()),
    ControlGain("stiffness"),
    ControlGain("damping"),
    ControlGain("delay"),
    ControlGain("proprioceptive_weight"),
]
ASSERTED = ["stiffness_scale", "control_stiffness", "control_damping", "control_delay"]
NOISE_RATE_HZ = 100.0
SEEDS = list(range(8))
DURATION = 60.0


def _controller():
    return DelayedPD(
        TRUTH["control_stiffness"],
        TRUTH["control_damping"],
        TRUTH["control_delay"],
        proprioceptive_weight=TRUTH["control_proprioceptive_weight"],
        visual_weight=TRUTH["control_visual_weight"],
    )


def _stimulus(params):
    """The surface multisine rising as f^2, scaled to 0.5 deg rms forced sway by the linear
    response of the quasi-static closed loop at the truth (after its first 40 s)."""
    loop = ClosedLoop(QuasiStaticModel(), _controller())
    A = state_space(params, jnp.zeros(loop.n_states), model=loop).A
    t = jnp.arange(0.0, 120.0, 0.01)
    unit = Multisine.design(20.0, 0.05, 3.0, slope=2.0, rms=1.0)
    known = KnownInput(unit(t), jnp.asarray(0.01), kind=SurfaceTilt, stride=1)
    alpha = np.asarray(response(A, input_matrix(loop, params, SurfaceTilt), known))
    rms = np.radians(0.5) / np.std(alpha[np.asarray(t) >= 40.0])
    return SurfaceTilt(Multisine.design(20.0, 0.05, 3.0, slope=2.0, rms=float(rms)))


@eqx.filter_jit
def _solve_seeds(model, params, z0, ts, knots, stimulus, torques, max_steps):
    """The full model's sway under the stimulus plus each noise torque, one vmapped solve stepping
    to every knot of the torque, rtol 1e-4 (as tests/test_recovery.py)."""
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
    sol = jax.vmap(
        lambda torque: solve(
            model, params, z0, ts, SummedInputs((stimulus, torque)), settings=settings
        )
    )(torques)
    return sol.state[:, :, 0], sol.ok


@pytest.fixture(scope="module")
def recovery(thesis):
    """8 seeds of 60 s at 100 Hz (fitted at 10 Hz: 600 samples each); the results and the true
    passive elastic stiffness in m g h."""
    params = thesis.scaled(TRUTH["stiffness_scale"], 1.0)
    stimulus = _stimulus(params)
    model = ClosedLoop(FullModel(), _controller())
    torques = jax.vmap(
        lambda key: lowpass_torque_noise(
            key,
            DURATION,
            intensity=TRUTH["noise_torque"],
            corner_hz=TRUTH["noise_corner_hz"],
            sample_rate=NOISE_RATE_HZ,
        )
    )(jax.vmap(jax.random.PRNGKey)(jnp.asarray(SEEDS)))
    ts = sample_times(DURATION, 100.0)
    knots = jnp.arange(torques.values.shape[-1], dtype=jnp.float64) / NOISE_RATE_HZ
    alpha, ok = _solve_seeds(
        model,
        params,
        model.initial_state(0.0, params),
        ts,
        knots,
        stimulus,
        torques,
        int(400 * DURATION) + 10_000,
    )
    assert bool(jnp.all(ok))
    record = StimulusRecord("surface", np.asarray(stimulus.signal(ts)), "surface_tilt_rad")
    traces = [
        Trace(
            np.asarray(ts),
            np.asarray(a)
            + TRUTH["measurement_noise"] * np.random.default_rng(seed).normal(size=len(ts)),
            f"full model under DelayedPD and a surface tilt, seed {seed}",
            {},
            record,
        )
        for seed, a in zip(SEEDS, alpha)
    ]
    results = fit_batch(
        traces,
        FREE,
        "stochastic",
        controller=DelayedPD(600.0, 200.0, 0.12, proprioceptive_weight=0.5, visual_weight=0.35),
        base=thesis,
        noise_corner_hz=TRUTH["noise_corner_hz"],
        method=FisherScoring(),
    )
    passive = float(passive_elastic_stiffness(params) / gravitational_stiffness(params))
    return results, passive


@pytest.mark.slow
def test_perturbed_recovery_covers_the_truth_in_6_of_8_seeds(recovery):
    """Under the surface tilt the 2-sigma intervals of the passive stiffness scale, K_p, K_d and
    tau cover the truth in >= 6 of 8 seeds each, a fit that did not converge counting as a miss.

    The full criterion (>= 17 of 20 seeds, 120 s each) takes 15 minutes on the shared 2-core
    machine, so the test is smaller: 8 seeds of 60 s (2.5 minutes).  The threshold keeps the full
    criterion's binomial meaning: an estimator with exact 95 % coverage passes ">= 17 of 20" with
    probability 0.984 and ">= 6 of 8" with 0.994 (">= 7 of 8" would fail one in 17 such
    estimators), while one at 90 % coverage passes with 0.87 and 0.96.  Measured (seeds 0-7): 8 of
    8 for each of the four, all converged; (estimate - truth) / s.e. of the stiffness scale -0.78
    on average (-1.74 to +0.40), K_p +0.77, K_d +0.85, tau -0.86 (the 120 s benchmark of 20 seeds:
    -0.74, +0.67, +0.65, -0.73)."""
    results, _ = recovery
    covered = {}
    for name in ASSERTED:
        covered[name] = 0
        for r in results:
            lo, hi = r.interval(name)
            covered[name] += bool(r.converged and lo <= TRUTH[name] <= hi)
    assert all(k >= 6 for k in covered.values()), covered


@pytest.mark.slow
def test_perturbed_recovery_passive_share_within_015_mgh_in_every_seed(recovery):
    """The passive elastic stiffness (the result's ``derived``, in m g h) within 0.15 m g h of the
    truth (0.733 m g h) in every one of the 8 converged seeds (the full criterion: >= 17 of 20;
    its standard error at 60 s is 0.036 m g h, so 0.15 m g h is over 4 of them).  Measured
    (seeds 0-7): errors -0.066 to +0.014 m g h, mean -0.029."""
    results, passive = recovery
    errors = [r.derived["passive_elastic"]["per_mgh"] - passive for r in results]
    assert all(r.converged and abs(e) < 0.15 for r, e in zip(results, errors)), errors
