"""ExpAB2 (stance_jax.solver.exponential_adams): exact on a linear system, second order on the model
against a tight Rodas5 reference, an error estimate that bounds the error it estimates, and the
adaptive fallback for falls, untrusted estimates and non-uniform samples, point by point under
vmap."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from stance_jax import sweep as sw
from stance_jax.cli import main
from stance_jax.model import FullModel
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import sample_times, solve
from stance_jax.solver import DEFAULT, ExpAB2, SolverSettings
from stance_jax.solver.exponential import split_phi_functions
from stance_jax.solver.exponential_adams import RealEigenbasis, integrate

MODEL = FullModel()
TS = sample_times(100.0, 100.0)
SWAY = jnp.eye(18)[0]
TIGHT = SolverSettings(rtol=1e-11, atol=1e-14, max_steps=1_000_000)


@pytest.fixture(scope="module")
def thesis():
    return thesis_parameters()


@pytest.fixture(scope="module")
def reference(thesis):
    """Rodas5 at rtol 1e-11 over 100 s (agrees with CVODES at 1e-12 to ~1e-10 rad,
    docs/benchmarks.md)."""
    return np.asarray(
        solve(MODEL, thesis, MODEL.initial_state(0.01, thesis), TS, settings=TIGHT).alpha
    )


def _fixed_step(params, samples_per_step, ts=TS):
    return jax.jit(integrate, static_argnums=(0, 4, 5))(
        lambda t, z: MODEL.rhs(t, z, params),
        MODEL.initial_state(0.01, params),
        ts,
        SWAY,
        samples_per_step,
        4,
    )


def _with_modes(size, pairs, rng):
    """A random real matrix with ``pairs`` conjugate pairs and ``size - 2 pairs`` real
    eigenvalues."""
    blocks = np.diag(-rng.uniform(0.5, 3.0, size))
    for k in range(pairs):
        i = size - 2 * k - 2
        decay = -rng.uniform(0.1, 2.0)
        blocks[i : i + 2, i : i + 2] = [[decay, 5.0 + k], [-5.0 - k, decay]]
    q = rng.normal(size=(size, size))
    return q @ blocks @ np.linalg.inv(q)


@pytest.mark.parametrize("size", [5, 6, 18])
def test_the_real_eigenbasis_holds_the_matrix_and_its_exponential(size):
    """T diag-blocks(lam) T^-1 is the matrix and T diag-blocks(exp(h lam)) T^-1 is scipy's expm, for
    a mix of real modes and conjugate pairs, an odd size included, and under vmap for matrices with
    different mixes."""
    rng = np.random.default_rng(size)
    matrices = np.stack([_with_modes(size, 1, rng), _with_modes(size, size // 2, rng)])
    assert [int(np.sum(np.linalg.eigvals(a).imag != 0)) for a in matrices] == [2, 2 * (size // 2)]

    def rebuilt(a):
        basis = RealEigenbasis.of(a)
        exp = split_phi_functions(0.3 * basis.lam, 0)[0]
        blocks = [
            jax.vmap(lambda e: basis.apply(c, e), in_axes=1, out_axes=1)(jnp.eye(size))
            for c in (basis.lam, exp)
        ]
        return [basis.to_real @ b @ basis.to_eigen for b in blocks]

    for a, (same, exponential) in zip(matrices, zip(*jax.vmap(rebuilt)(jnp.asarray(matrices)))):
        np.testing.assert_allclose(np.asarray(same), a, atol=1e-10)
        np.testing.assert_allclose(np.asarray(exponential), scipy.linalg.expm(0.3 * a), atol=1e-10)


def test_a_linear_system_is_propagated_exactly():
    """With f linear the remainder is zero: step ends are exp(t A) y0 and the estimate vanishes."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6)) - 4 * np.eye(6)
    y0 = rng.normal(size=6)
    ts = jnp.linspace(0.0, 2.0, 41)
    solved = integrate(lambda t, y: jnp.asarray(a) @ y, jnp.asarray(y0), ts, jnp.eye(6)[0], 4, 0)
    exact = np.stack([scipy.linalg.expm(a * float(t)) @ y0 for t in ts[::4]])
    np.testing.assert_allclose(np.asarray(solved.ys)[::4], exact, atol=1e-12)
    assert bool(solved.uniform) and float(solved.error) < 1e-14
    ys = np.asarray(solved.ys)[:, 0]
    np.testing.assert_array_equal(np.asarray(solved.observed_range), [ys.min(), ys.max()])


def test_thesis_sway_within_its_error_estimate(thesis, reference):
    """Measured over 100 s at 40 ms steps: 2.0e-6 rad off, estimate 2.5e-6 rad (20 ms: 5.2e-7,
    5.9e-7)."""
    solved = _fixed_step(thesis, 4)
    actual = np.abs(np.asarray(solved.ys)[:, 0] - reference).max()
    assert actual < 5e-6
    assert actual <= float(solved.error) <= 2 * actual


def test_the_method_is_second_order(thesis, reference):
    errors = [np.abs(np.asarray(_fixed_step(thesis, s).ys)[:, 0] - reference).max() for s in (2, 4)]
    assert 3.0 < errors[1] / errors[0] < 5.0


@pytest.mark.slow
def test_each_point_keeps_the_solve_it_can_trust(thesis):
    """Under vmap: a standing point keeps the fixed step; a falling one (stiffness x0.1, at 1.43 s)
    and one whose estimate exceeds its tolerance are the fallback's solves, fall time included."""
    points = jax.tree.map(lambda *xs: jnp.stack(xs), thesis, thesis.scaled(0.1, 1.0))
    z0 = jax.vmap(lambda p: MODEL.initial_state(0.01, p))(points)

    @jax.jit
    @jax.vmap
    def solved(p, z):
        fixed = solve(MODEL, p, z, TS, settings=ExpAB2())
        strict = solve(MODEL, p, z, TS, settings=ExpAB2(tolerance=1e-9))
        adaptive = solve(MODEL, p, z, TS, settings=DEFAULT)
        return [(s.alpha, s.fall_time, s.num_steps, s.ok) for s in (fixed, strict, adaptive)]

    (
        (alpha, fall, steps, ok),
        (strict_alpha, _, strict_steps, _),
        (adaptive_alpha, adaptive_fall, adaptive_steps, _),
    ) = solved(points, z0)
    assert np.all(np.asarray(ok))
    assert int(steps[0]) == 2500 and float(fall[0]) == np.inf
    np.testing.assert_allclose(
        np.asarray(alpha[0]), np.asarray(_fixed_step(thesis, 4).ys)[:, 0], atol=1e-13
    )
    assert np.isfinite(float(adaptive_fall[1]))  # it fell ...
    assert float(fall[1]) == float(adaptive_fall[1]) and int(steps[1]) == int(adaptive_steps[1])
    np.testing.assert_array_equal(
        np.asarray(alpha[1]), np.asarray(adaptive_alpha[1])
    )  # ... NaN after the fall
    np.testing.assert_array_equal(np.asarray(strict_alpha), np.asarray(adaptive_alpha))
    np.testing.assert_array_equal(np.asarray(strict_steps), np.asarray(adaptive_steps))


def test_non_uniform_samples_are_the_fallbacks(thesis):
    """The default solve itself, to round-off (bit for bit under XLA's default fusion emitters;
    3e-16 rad apart under the loop emitters of tests/conftest.py)."""
    ts = jnp.concatenate([jnp.linspace(0.0, 1.0, 11), jnp.linspace(1.5, 5.0, 8)])
    z0 = MODEL.initial_state(0.01, thesis)
    fixed, adaptive = (solve(MODEL, thesis, z0, ts, settings=s) for s in (ExpAB2(), DEFAULT))
    np.testing.assert_allclose(
        np.asarray(fixed.alpha), np.asarray(adaptive.alpha), rtol=0, atol=1e-14
    )
    assert int(fixed.num_steps) == int(adaptive.num_steps)


SWEEP_AXES = {"stiffness_scale": [0.8, 1.2]}
SWEEP_OPTIONS = dict(duration=20.0, model=FullModel(), progress=False)


@pytest.fixture(scope="module")
def fixed_step_sweep():
    return sw.sweep(SWEEP_AXES, settings=ExpAB2(), **SWEEP_OPTIONS)


def test_a_sweep_with_the_fixed_step_matches_the_default(fixed_step_sweep):
    fast, default = fixed_step_sweep, sw.sweep(SWEEP_AXES, **SWEEP_OPTIONS)
    assert bool(fast.ok.all()) and np.all(fast.num_steps.values == 500)
    np.testing.assert_allclose(fast.rms_sway_rad.values, default.rms_sway_rad.values, rtol=1e-3)
    assert fast.attrs["metadata"].count('"samples_per_step": 4') == 1


def test_the_command_line_sweeps_with_the_fixed_step(fixed_step_sweep, capsys):
    """``stance sweep --solver expab2`` is ``sweep(..., settings=ExpAB2())`` and says how many
    points kept the fixed step."""
    assert (
        main(
            [
                "sweep",
                "--stiffness-scale",
                "0.8:1.2:2",
                "--duration",
                "20",
                "--model",
                "full",
                "--solver",
                "expab2",
                "--json",
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert result["solver"]["name"] == "expab2" and result["fixed_step_points"] == 2
    np.testing.assert_array_equal(
        [p["rms_sway_rad"] for p in result["points"]], fixed_step_sweep.rms_sway_rad.values
    )


@pytest.mark.parametrize(
    "options, message",
    [
        (dict(samples_per_step=0), "samples_per_step = 0"),
        (dict(tolerance=-1.0), "tolerance = -1.0 rad"),
    ],
)
def test_bad_options_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        ExpAB2(**options)


@pytest.mark.slow
def test_gradients_pass_through_the_fixed_step(thesis):
    """d(sum alpha)/d(stiffness scale) through the kept fixed step equals central differences
    (7e-9 measured)."""
    ts = sample_times(2.0, 100.0)

    def sway(scale):
        p = thesis.scaled(scale, 1.0)
        solved = solve(MODEL, p, MODEL.initial_state(0.01, p), ts, settings=ExpAB2())
        return jnp.sum(solved.alpha), solved.num_steps

    assert int(sway(1.0)[1]) == 50  # the fixed step was kept
    exact = float(jax.grad(lambda s: sway(s)[0])(1.0))
    central = (float(sway(1.0 + 1e-6)[0]) - float(sway(1.0 - 1e-6)[0])) / 2e-6
    assert exact == pytest.approx(central, rel=1e-6)
