"""The exact known-input discretisation (fit.known_input) against a fine simulation of the ODE with
its impulse jumps, the filter with a known input against the dense Gaussian density of the whole
sample, and its gradients against finite differences."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from scipy.integrate import solve_ivp

from fit.kalman import LinearSDE, discretise, kalman, kalman_with_input
from fit.known_input import (
    DrivenSDE,
    FirstOrderHold,
    ZeroOrderHold,
    discretise_with_input,
    drive,
)

DT = 0.05
N_STEPS = 40


def _system(seed=0, n=4):
    """A random stable ``A`` (real parts of its spectrum <= -0.5), random ``G``, ``x0``, ``u``."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(n)
    return A, rng.normal(size=(n, 3)), rng.normal(size=n), rng.normal(size=N_STEPS + 1)


def _segment(A, x, forcing):
    """``x' = A x + forcing(s)`` over ``s`` in ``[0, DT]`` (DOP853, rtol 1e-12)."""
    sol = solve_ivp(
        lambda s, z: A @ z + forcing(s), (0.0, DT), x, method="DOP853", rtol=1e-12, atol=1e-14
    )
    return sol.y[:, -1]


def _simulate_foh(A, G, x0, u, impulses=True):
    """``x(t_k^-)`` under the piecewise-linear ``u``: ``G0 u + G1 u'`` integrated on each interval,
    ``G2 u''`` applied as the jumps ``G2 (slope_k - slope_{k-1})`` at the samples (the slope is 0
    before ``t_0``)."""
    xs, x, before = [x0], x0, 0.0
    for k in range(len(u) - 1):
        slope = (u[k + 1] - u[k]) / DT
        if impulses:
            x = x + G[:, 2] * (slope - before)
        x = _segment(A, x, lambda s, k=k, r=slope: G[:, 0] * (u[k] + r * s) + G[:, 1] * r)
        xs.append(x)
        before = slope
    return np.array(xs)


def _simulate_zoh(A, G, x0, u):
    """``x(t_k^-)`` under the piecewise-constant ``u``: the jumps ``G1 (u_k - u_{k-1})`` at the
    samples, ``G0 u_k`` integrated on each interval."""
    xs, x = [x0], x0
    for k in range(len(u) - 1):
        x = x + G[:, 1] * (u[k] - (u[k - 1] if k else u[0]))
        x = _segment(A, x, lambda s, k=k: G[:, 0] * u[k])
        xs.append(x)
    return np.array(xs)


def _recursion(A, G, x0, u, hold):
    """``x_{k+1} = Ad x_k + d_k`` with the library's drive."""
    d = np.asarray(drive(hold.gains(jnp.asarray(A), jnp.asarray(G), DT), jnp.asarray(u)))
    Ad = scipy.linalg.expm(A * DT)
    xs = [x0]
    for k in range(len(u) - 1):
        xs.append(Ad @ xs[-1] + d[k])
    return np.array(xs)


def _relative(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_first_order_hold_matches_a_fine_simulation_with_its_impulses():
    A, G, x0, u = _system()
    simulated = _simulate_foh(A, G, x0, u)
    exact = _recursion(A, G, x0, u, FirstOrderHold())
    assert _relative(exact, simulated) < 1e-8
    # the u'' impulses matter: without them the simulation is far from the recursion
    assert _relative(exact, _simulate_foh(A, G, x0, u, impulses=False)) > 1e-2


@pytest.mark.parametrize("rate_term", [False, True])
def test_zero_order_hold_matches_a_fine_simulation(rate_term):
    A, G, x0, u = _system(seed=1)
    G[:, 2] = 0.0
    if not rate_term:
        G[:, 1] = 0.0
    exact = _recursion(A, G, x0, u, ZeroOrderHold())
    assert _relative(exact, _simulate_zoh(A, G, x0, u)) < 1e-8
    # a different hold is a different model: the FOH recursion misses the held steps
    assert _relative(_recursion(A, G, x0, u, FirstOrderHold()), _simulate_zoh(A, G, x0, u)) > 1e-2


def test_zero_order_hold_refuses_a_second_derivative_term():
    A, G, _, _ = _system()
    with pytest.raises(eqx.EquinoxRuntimeError, match="zero-order hold"):
        ZeroOrderHold().gains(jnp.asarray(A), jnp.asarray(G), DT)


@pytest.mark.parametrize("hold", [ZeroOrderHold(), FirstOrderHold()])
def test_no_input_reproduces_the_filter_without_input(hold):
    A, _, x0, u = _system(seed=2)
    rng = np.random.default_rng(3)
    B, y = jnp.asarray(rng.normal(size=(4, 1))), jnp.asarray(rng.normal(size=300))
    sde = DrivenSDE(jnp.asarray(A), B, jnp.zeros((4, 3)))
    Ad, Qd, gains = discretise_with_input(sde, hold, 0.3, DT)
    d = drive(gains, jnp.asarray(np.resize(u, 300)))
    start = (jnp.asarray(x0), jnp.eye(4))
    with_input = kalman_with_input(Ad, Qd, 0.01, *start, y, d)
    without = kalman(*discretise(LinearSDE(sde.A, B), 0.3, DT), 0.01, *start, y)
    assert float(jnp.max(jnp.abs(d))) == 0.0
    for a, b in zip(with_input, without):
        assert jnp.array_equal(a, b)  # bit for bit


OMEGA, ZETA, NOISE, MEAS, N_SAMPLES = 2 * np.pi * 0.8, 0.3, 0.4, 0.02, 200
OSCILLATOR = DrivenSDE(
    A=jnp.array([[0.0, 1.0], [-(OMEGA**2), -2 * ZETA * OMEGA]]),
    B=jnp.array([[0.0], [1.0]]),
    G=jnp.array([[0.0, 0.5, 0.02], [3.0, -1.0, 0.1]]),
)
START = (jnp.array([0.05, 0.0]), jnp.diag(jnp.array([1e-3, 1e-2])))
STIMULUS = jnp.sin(2 * jnp.pi * 0.35 * DT * jnp.arange(N_SAMPLES))


def _neg_log_likelihood(A, G, y, hold):
    Ad, Qd, gains = discretise_with_input(DrivenSDE(A, OSCILLATOR.B, G), hold, NOISE, DT)
    e, S = kalman_with_input(Ad, Qd, MEAS**2, *START, y, drive(gains, STIMULUS))
    return 0.5 * jnp.sum(jnp.log(2 * jnp.pi * S) + e**2 / S)


@pytest.fixture(scope="module")
def oscillator_sample():
    """The driven oscillator sampled exactly (FOH): its discrete model, drive and a sample ``y``."""
    Ad, Qd, gains = discretise_with_input(OSCILLATOR, FirstOrderHold(), NOISE, DT)
    Ad, Qd, d = np.asarray(Ad), np.asarray(Qd), np.asarray(drive(gains, STIMULUS))
    rng = np.random.default_rng(4)
    x = rng.multivariate_normal(np.asarray(START[0]), np.asarray(START[1]))
    chol = np.linalg.cholesky(Qd)
    y = np.empty(N_SAMPLES)
    for k in range(N_SAMPLES):
        y[k] = x[0] + MEAS * rng.normal()
        x = Ad @ x + d[k] + chol @ rng.normal(size=2)
    return Ad, Qd, d, y


def _dense_log_density(Ad, Qd, d, y):
    """``log N(y; m, Sigma)`` of the whole sample: mean ``m_k = (Ad m_{k-1} + d_{k-1})[0]``,
    ``Cov(x_k, x_l) = Ad^(k-l) P_l`` for ``k >= l`` with ``P_{l+1} = Ad P_l Ad' + Qd``."""
    m, P = np.asarray(START[0]), np.asarray(START[1])
    mean, cov = np.empty(N_SAMPLES), np.empty((N_SAMPLES, N_SAMPLES))
    for l in range(N_SAMPLES):  # noqa: E741
        mean[l] = m[0]
        c = P
        for k in range(l, N_SAMPLES):
            cov[k, l] = cov[l, k] = c[0, 0]
            c = Ad @ c
        m, P = Ad @ m + d[l], Ad @ P @ Ad.T + Qd
    cov += MEAS**2 * np.eye(N_SAMPLES)
    return scipy.stats.multivariate_normal(mean, cov).logpdf(y)


def test_the_likelihood_with_input_is_the_dense_gaussian_density(oscillator_sample):
    Ad, Qd, d, y = oscillator_sample
    dense = _dense_log_density(Ad, Qd, d, y)
    nll = float(_neg_log_likelihood(OSCILLATOR.A, OSCILLATOR.G, jnp.asarray(y), FirstOrderHold()))
    assert abs(nll + dense) < 1e-8 * abs(dense)
    # the input is seen: the density without it is far lower
    assert _dense_log_density(Ad, Qd, 0 * d, y) < dense - 20


@pytest.mark.parametrize(
    "hold, which, index",
    [
        (FirstOrderHold(), "G", (1, 1)),
        (FirstOrderHold(), "G", (1, 2)),
        (FirstOrderHold(), "A", (1, 0)),
        (ZeroOrderHold(), "G", (1, 0)),
    ],
)
def test_gradients_match_central_differences(oscillator_sample, hold, which, index):
    y = jnp.asarray(oscillator_sample[3])
    G = OSCILLATOR.G.at[:, 2].set(0.0) if isinstance(hold, ZeroOrderHold) else OSCILLATOR.G
    args = {"A": OSCILLATOR.A, "G": G}

    def f(value):
        theta = dict(args, **{which: args[which].at[index].set(value)})
        return _neg_log_likelihood(theta["A"], theta["G"], y, hold)

    x = args[which][index]
    h = 1e-5 * max(1.0, abs(float(x)))
    grad = float(jax.grad(f)(x))
    fd = float((f(x + h) - f(x - h)) / (2 * h))
    assert abs(grad - fd) < 1e-6 * abs(fd)
