"""An exponential Runge-Kutta solver for diffrax with one linearisation per trajectory.

Write ``f(t, y) = L y + N(t, y)`` with ``L`` the Jacobian of ``f`` at the equilibrium nearest
``y0`` (a few Newton steps in ``init``; ``y0`` itself if they do not converge), taken once per
trajectory.  The linear part, stiff tendon modes and the sway mode alike, is propagated exactly by
``exp(h L)``; only the remainder ``N``, small and non-stiff near upright for this model, is
approximated.  The method is Hochbruck & Ostermann's five-stage exponential Runge-Kutta method of
stiff order four (SIAM J. Numer. Anal. 43 (2005), eq. (5.19); Acta Numerica 19 (2010), sec. 2.3):

    U_j = exp(c_j h L) y0 + h sum_k a_jk(h L) N_k,   N_k = N(t0 + c_k h, U_k),
    y1  = exp(h L) y0 + h [(phi1 - 3 phi2 + 4 phi3) N_1 + (4 phi3 - phi2) N_4 + (4 phi2 - 8 phi3) N_5],

``c = (0, 1/2, 1/2, 1, 1/2)``, ``phi_k(z) = sum_j z^j / (j + k)!``.  ``y1`` is the quadrature of the
quadratic through ``N_1, N_5, N_4`` at ``0, 1/2, 1``; the error estimate is its difference from the
linear through ``N_1, N_4``, ``h (4 phi3 - 2 phi2)(N_1 - 2 N_5 + N_4)`` (local order 3).

The phi-functions act through the eigendecomposition ``L = V diag(lam) V^-1`` (once per
trajectory, ``jax.lax.linalg.eig`` with eigenvector derivatives, so gradients are those of the
discrete solution), elementwise in the eigenbasis: per step five right-hand sides and a dozen
18 x 18 complex matrix-vector products, no Jacobian and no factorisation.  Dense output: the
degree-6 polynomial through ``y0``, ``y1``, ``h f(y0)``, ``h f(y1)`` and the method's own continuous
extension at ``theta = 1/4, 1/2, 3/4`` (exact for the linear part).
"""

from __future__ import annotations

import math
from typing import ClassVar

import diffrax as dfx
import equinox as eqx
import jax
import jax.flatten_util as fu
import jax.numpy as jnp
import numpy as np
from diffrax._misc import linear_rescale
from jaxtyping import Array, ArrayLike, Complex, Float

_TAYLOR_TERMS = 18
"""Terms of the Taylor series of ``phi_k`` used for ``|z| < 1`` (truncation < 1e-16)."""
_NODES = (0.25, 0.5, 0.75)
MAX_SLOW_PHASE = 1.5
"""Largest ``h |lam|`` of the slowest mode a step may take (measured: fixed steps of ``h |lam| = 1.3``
follow the thesis sway to 1.5e-6 rad over 100 s)."""
"""Interior points of the dense output, as fractions of the step."""


def phi_functions(z: Complex[Array, "..."], kmax: int = 3) -> list[Complex[Array, "..."]]:
    """``[phi_0(z), ..., phi_kmax(z)]`` elementwise: the recurrence ``phi_k = (phi_(k-1) - 1/(k-1)!) / z``
    for ``|z| >= 1`` and the Taylor series for ``|z| < 1``, where the recurrence cancels."""
    small = jnp.abs(z) < 1.0
    z_big = jnp.where(small, jnp.ones_like(z), z)
    direct = [jnp.exp(z_big)]
    for k in range(1, kmax + 1):
        direct.append((direct[-1] - 1.0 / math.factorial(k - 1)) / z_big)
    z_small = jnp.where(small, z, jnp.zeros_like(z))
    out = []
    for k in range(kmax + 1):
        series = jnp.ones_like(z)
        for j in range(_TAYLOR_TERMS, 0, -1):
            series = 1.0 + series * z_small / (j + k)
        out.append(jnp.where(small, series / math.factorial(k), direct[k]))
    return out


def _hermite_birkhoff() -> np.ndarray:
    """(7, 7) map from ``[y0, y(1/4), y(1/2), y(3/4), y1, h y'(0), h y'(1)]`` to the coefficients of
    the degree-6 polynomial in theta with those values and end slopes."""
    rows = [[t**p for p in range(7)] for t in (0.0, *_NODES, 1.0)]
    rows += [[p * t ** max(p - 1, 0) if p else 0.0 for p in range(7)] for t in (0.0, 1.0)]
    return np.linalg.inv(np.asarray(rows, dtype=np.float64))


_DENSE = _hermite_birkhoff()


class PolynomialInterpolation(dfx.AbstractLocalInterpolation):
    """``y(t0 + theta h) = sum_p coeffs[p] theta^p`` (see the module docstring)."""

    t0: Float[ArrayLike, ""]
    t1: Float[ArrayLike, ""]
    coeffs: Float[Array, "7 n"]

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return self.evaluate(t1) - self.evaluate(t0)
        theta = linear_rescale(self.t0, t0, self.t1)
        out = self.coeffs[-1]
        for c in self.coeffs[-2::-1]:
            out = c + theta * out
        return out


class Linearisation(eqx.Module):
    """``L = V diag(lam) V^-1``, the Jacobian the method propagates exactly.

    ``V`` and ``V^-1`` are kept as real matrices, ``[Re V, -Im V]`` and ``[Re V^-1; Im V^-1]``: XLA's CPU
    backend multiplies an 18 x 18 complex matrix by a vector ~15 times slower than a real one.
    """

    lam: Complex[Array, " n"]
    to_real: Float[Array, "n m"]
    to_eigen: Float[Array, "m n"]

    @classmethod
    def of(cls, jac: Float[Array, "n n"]) -> Linearisation:
        lam, vectors = jax.lax.linalg.eig(jac, compute_left_eigenvectors=False, enable_eigvec_derivs=True)
        inverse = jnp.linalg.inv(vectors)
        return cls(lam, jnp.concatenate([vectors.real, -vectors.imag], axis=1),
                   jnp.concatenate([inverse.real, inverse.imag], axis=0))

    def eigen(self, y: Float[Array, " n"]) -> Complex[Array, " n"]:
        """``V^-1 y``."""
        u = self.to_eigen @ y
        return jax.lax.complex(u[: y.size], u[y.size:])

    def real(self, w: Complex[Array, " n"]) -> Float[Array, " n"]:
        """``Re(V w)``."""
        return self.to_real @ jnp.concatenate([w.real, w.imag])


def equilibrium_jacobian(f, y0: Float[Array, " n"], newton_steps: int) -> Float[Array, "n n"]:
    """Jacobian of ``f`` at the root of ``f`` that ``newton_steps`` Newton steps from ``y0`` reach, or at
    ``y0`` if they do not reduce ``|f|`` by 1e-6 (no equilibrium nearby)."""
    y = y0
    for _ in range(newton_steps):
        y = y - jnp.linalg.solve(jax.jacfwd(f)(y), f(y))
    converged = jnp.all(jnp.isfinite(y)) & (jnp.linalg.norm(f(y)) <= 1e-6 * jnp.linalg.norm(f(y0)))
    return jax.jacfwd(f)(jnp.where(converged, y, y0))


class ExpRK4(dfx.AbstractAdaptiveSolver):
    """Hochbruck-Ostermann exponential Runge-Kutta, order 4, one linearisation per trajectory.

    ``newton_steps`` Newton iterations find the equilibrium where ``L`` is taken (0: at ``y0``).
    A single ``ODETerm`` with an array (or ravelled pytree) state.
    """

    term_structure: ClassVar = dfx.AbstractTerm
    interpolation_cls: ClassVar = PolynomialInterpolation
    newton_steps: int = eqx.field(static=True, default=4)

    def order(self, terms):
        return 4

    def error_order(self, terms):
        return 3

    def init(self, terms, t0, t1, y0, args) -> Linearisation:
        flat0, unravel = fu.ravel_pytree(y0)
        jac = equilibrium_jacobian(lambda y: fu.ravel_pytree(terms.vf(t0, unravel(y), args))[0], flat0,
                                   self.newton_steps)
        return Linearisation.of(jac)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state: Linearisation, made_jump):
        del made_jump
        lin = solver_state
        flat0, unravel = fu.ravel_pytree(y0)
        h = t1 - t0
        z = h * lin.lam

        def rhs(t, y):
            return fu.ravel_pytree(terms.vf(t, unravel(y), args))[0]

        def remainder(c, w):
            """N at ``t0 + c h`` and the state of eigen-coordinates ``w``, in eigen-coordinates."""
            return lin.eigen(rhs(t0 + c * h, lin.real(w))) - lin.lam * w

        p0, p1, p2, p3 = phi_functions(z)
        q0, q1, q2, q3 = phi_functions(z / 2)
        w0 = lin.eigen(flat0)
        f0 = rhs(t0, flat0)
        n1 = lin.eigen(f0) - lin.lam * w0
        n2 = remainder(0.5, q0 * w0 + h * (0.5 * q1) * n1)
        n3 = remainder(0.5, q0 * w0 + h * ((0.5 * q1 - q2) * n1 + q2 * n2))
        n4 = remainder(1.0, p0 * w0 + h * ((p1 - 2 * p2) * n1 + p2 * (n2 + n3)))
        a52 = 0.5 * q2 - p3 + 0.25 * p2 - 0.5 * q3
        a54 = 0.25 * q2 - a52
        a51 = 0.5 * q1 - 2 * a52 - a54
        n5 = remainder(0.5, q0 * w0 + h * (a51 * n1 + a52 * (n2 + n3) + a54 * n4))
        # N on [t0, t1] ~ n1 + s d1 + s^2 d2 (quadratic through n1, n5, n4 at s = 0, 1/2, 1).
        d1, d2 = -3 * n1 + 4 * n5 - n4, 2 * n1 - 4 * n5 + 2 * n4

        def extension(theta, phis):
            e0, e1, e2, e3 = phis
            return lin.real(e0 * w0 + (h * theta) * (e1 * n1 + theta * e2 * d1 + 2 * theta**2 * e3 * d2))

        y1 = extension(1.0, (p0, p1, p2, p3))
        # The error estimate, filtered by phi1(T L) with T = 1 / min |lam|, the slowest time scale: the mean of
        # each mode's propagated error over that time; slow modes' errors stay, stiff ones' shrink ~1/(T |lam|).
        # Beyond |h lam| = MAX_SLOW_PHASE for the slowest mode the three samples of N alias (a step of a
        # period sees N1 = N5 = N4); the estimate is inflated there so that the controller refuses such steps.
        slowest = jnp.min(jnp.abs(lin.lam))
        alias = jnp.maximum(1.0, h * slowest / MAX_SLOW_PHASE) ** 6
        error = jax.lax.stop_gradient(alias * lin.real(phi_functions(lin.lam / slowest, 1)[1] * h
                                                       * (4 * p3 - 2 * p2) * (n1 - 2 * n5 + n4)))
        inner = [extension(0.5, (q0, q1, q2, q3)) if theta == 0.5 else extension(theta, phi_functions(theta * z))
                 for theta in _NODES]
        values = jnp.stack([flat0, *inner, y1, h * f0, h * rhs(t1, y1)])
        coeffs = jnp.asarray(_DENSE, dtype=values.dtype) @ values
        return unravel(y1), unravel(error), dict(coeffs=coeffs), lin, dfx.RESULTS.successful
