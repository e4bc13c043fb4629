"""The optimistix driver of fit.solvers: the Newton decrement, and re-whitening until the optimum is
reached.

A negative log-likelihood of a Gaussian with known precision F and mean m is
``0.5 (u - m)' F (u - m)``: its Newton decrement at u is ``sqrt((u - m)' F (u - m))``, the distance
to the optimum in standard errors.  BFGS, whitened at distant starts in the Rosenbrock valley, must
end within the decrement tolerance.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from fit.objective import Linearisation
from fit.solvers import DECREMENT_TOL, newton_decrement, optimise


class Quadratic(eqx.Module):
    precision: Float[Array, "p p"]
    mean: Float[Array, " p"]
    name = "quadratic"

    def value(self, u):
        d = u - self.mean
        return 0.5 * d @ self.precision @ d

    def linearise(self, u):
        return Linearisation(
            self.value(u), self.precision @ (u - self.mean), self.precision, jnp.asarray(True)
        )


class Rosenbrock(eqx.Module):
    scale: Float[Array, ""]
    name = "rosenbrock"

    def value(self, u):
        return self.scale * ((1 - u[0]) ** 2 + 100 * (u[1] - u[0] ** 2) ** 2)

    def linearise(self, u):
        return Linearisation(
            self.value(u), jax.grad(self.value)(u), jax.hessian(self.value)(u), jnp.asarray(True)
        )


def _batch(module, n):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), module)


def test_newton_decrement_is_the_distance_in_standard_errors():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 3))
    F = M @ M.T + 0.1 * np.eye(3)
    mean = np.array([0.3, -1.0, 2.0])
    U = rng.normal(size=(4, 3))
    expected = np.sqrt(np.einsum("rp,pq,rq->r", U - mean, F, U - mean))
    got = newton_decrement(_batch(Quadratic(jnp.asarray(F), jnp.asarray(mean)), 4), U)
    np.testing.assert_allclose(got, expected, rtol=1e-10)


class BrokenInformation(eqx.Module):
    """A quadratic whose information is NaN where ``broken``: a batch member whose curvature
    overflowed while its value stayed finite."""

    broken: Float[Array, ""]
    name = "broken"

    def value(self, u):
        return 0.5 * u @ u

    def linearise(self, u):
        information = jnp.where(self.broken > 0, jnp.nan, 1.0) * jnp.eye(u.shape[0])
        return Linearisation(self.value(u), u, information, jnp.asarray(True))


def test_a_member_with_non_finite_information_is_inf_and_leaves_the_others_alone():
    """eigh raised LinAlgError on the NaN member and failed the whole batch (a 20-trace fit_batch
    under a visual tilt ended in a traceback)."""
    objective = BrokenInformation(jnp.asarray([0.0, 1.0, 0.0]))
    U = np.zeros((3, 10))
    U[:, :2] = [[3.0, 4.0], [1.0, 1.0], [0.6, 0.8]]
    np.testing.assert_allclose(newton_decrement(objective, U), [5.0, np.inf, 1.0], rtol=1e-12)


def test_bfgs_rounds_end_within_the_decrement_tolerance():
    starts = np.array([[-1.2, 1.0], [2.0, -1.0], [-0.5, 2.5]])
    objective = _batch(Rosenbrock(jnp.asarray(50.0)), len(starts))
    run = optimise(objective, optx.BFGS(rtol=1e-8, atol=1e-3), starts, maxiter=200)
    assert (run.status == 0).all(), run.status
    assert (newton_decrement(objective, run.u) < DECREMENT_TOL).all()
    np.testing.assert_allclose(run.u, 1.0, atol=1e-3)
    assert [len(h) for h in run.history] == list(run.iterations)


def test_a_converged_start_stays_put():
    F, mean = jnp.diag(jnp.array([1e6, 1.0])), jnp.array([0.5, -0.5])
    objective = _batch(Quadratic(F, mean), 1)
    run = optimise(objective, optx.BFGS(rtol=1e-8, atol=1e-3), np.asarray(mean)[None], maxiter=50)
    np.testing.assert_allclose(run.u[0], mean, atol=1e-9)
