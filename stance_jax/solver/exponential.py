"""An exponential Runge-Kutta solver for diffrax with one linearisation per trajectory.

Write ``f(t, y) = L y + N(t, y)`` with ``L`` the Jacobian of ``f`` at the equilibrium nearest
``y0`` (a few Newton steps in ``init``; ``y0`` itself if they do not converge), taken once per
trajectory.  The linear part, stiff tendon modes and the sway mode alike, is propagated exactly by
``exp(h L)``; only the remainder ``N``, small and non-stiff near upright for this model, is
approximated.  The method is Hochbruck & Ostermann's five-stage exponential Runge-Kutta method of
stiff order four (SIAM J. Numer. Anal. 43 (2005), eq. (5.19); Acta Numerica 19 (2010), sec. 2.3):

    U_j = exp(c_j h L) y0 + h sum_k a_jk(h L) N_k,   N_k = N(t0 + c_k h, U_k),
    y1  = exp(h L) y0 + h [(phi1 - 3 phi2 + 4 phi3) N_1 + (4 phi3 - phi2) N_4
                           + (4 phi2 - 8 phi3) N_5],

``c = (0, 1/2, 1/2, 1, 1/2)``, ``phi_k(z) = sum_j z^j / (j + k)!``.  ``y1`` is the quadrature of the
quadratic through ``N_1, N_5, N_4`` at ``0, 1/2, 1``; the error estimate is its difference from the
linear through ``N_1, N_4``, ``h (4 phi3 - 2 phi2)(N_1 - 2 N_5 + N_4)`` (local order 3).

The phi-functions act through the eigendecomposition ``L = V diag(lam) V^-1`` (once per
trajectory, ``jax.lax.linalg.eig`` with eigenvector derivatives, so gradients are those of the
discrete solution), elementwise in the eigenbasis: per step five right-hand sides, a dozen
18 x 36 real matrix-vector products and one evaluation of ``phi_0..phi_3`` at the four step
fractions ``1, 1/2, 1/4, 3/4`` at once, no Jacobian and no factorisation.  Complex numbers are
carried as ``(2, n)`` real arrays (real and imaginary rows), which XLA's CPU backend runs faster
than complex arithmetic (``docs/benchmarks.md``, "What made trajectories faster").
Dense output: the degree-6 polynomial through ``y0``, ``y1``, ``h f(y0)``, ``h f(y1)`` and the
method's own continuous extension at ``theta = 1/4, 1/2, 3/4`` (exact for the linear part).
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

_TAYLOR_TERMS = 16
"""Terms of the Taylor series of ``phi_3`` used for ``|z| < 1`` (truncation < 1e-16)."""
_NODES = (0.25, 0.5, 0.75)
"""Interior points of the dense output, as fractions of the step."""
_FRACTIONS = (1.0, 0.5, 0.25, 0.75)
"""Step fractions whose phi-functions a step uses: the stages (1, 1/2) and the dense output."""
MAX_SLOW_PHASE = 1.5
"""``h |lam|`` of the slowest mode beyond which a step's error estimate is inflated,
and twice which a
step is refused (measured: fixed steps of ``h |lam| = 1.3`` follow the thesis sway
to 1.5e-6 rad over
100 s)."""


def cmul(a: Float[Array, "2 ..."], b: Float[Array, "2 ..."]) -> Float[Array, "2 ..."]:
    """Product of complex arrays held as ``(real, imaginary)`` rows."""
    return jnp.stack([a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]])


def split_phi_functions(z: Float[Array, "2 n"], kmax: int = 3) -> list[Float[Array, "2 n"]]:
    """``[phi_0(z), ..., phi_kmax(z)]`` elementwise for complex ``z`` as ``(real, imaginary)`` rows.

    ``|z| >= 1``: the recurrence ``phi_k = (phi_(k-1) - 1/(k-1)!) / z`` from ``exp(z)``;
    ``|z| < 1``, where it cancels: the Taylor series of ``phi_kmax`` and the stable downward
    recurrence ``phi_(k-1) = z phi_k + 1/(k-1)!``."""
    small = z[0] ** 2 + z[1] ** 2 < 1.0
    big = jnp.stack([jnp.where(small, 1.0, z[0]), jnp.where(small, 0.0, z[1])])
    inverse = jnp.stack([big[0], -big[1]]) / (big[0] ** 2 + big[1] ** 2)
    modulus = jnp.exp(big[0])
    one = jnp.zeros_like(z).at[0].set(1.0)
    direct = [jnp.stack([modulus * jnp.cos(big[1]), modulus * jnp.sin(big[1])])]
    for k in range(1, kmax + 1):
        direct.append(cmul(direct[-1] - one / math.factorial(k - 1), inverse))
    z_small = jnp.where(small, z, 0.0)
    series = one / math.factorial(_TAYLOR_TERMS + kmax)
    for j in range(_TAYLOR_TERMS - 1, -1, -1):
        series = one / math.factorial(j + kmax) + cmul(z_small, series)
    serieses = [series]
    for k in range(kmax, 0, -1):
        serieses.insert(0, cmul(z_small, serieses[0]) + one / math.factorial(k - 1))
    return [jnp.where(small, s, d) for s, d in zip(serieses, direct)]


def phi_functions(z: Complex[Array, " n"], kmax: int = 3) -> list[Complex[Array, " n"]]:
    """:func:`split_phi_functions` for a complex array."""
    return [
        jax.lax.complex(p[0], p[1]) for p in split_phi_functions(jnp.stack([z.real, z.imag]), kmax)
    ]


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
    """``L = V diag(lam) V^-1``, the Jacobian the method propagates exactly, with complex values as
    ``(real, imaginary)`` rows: ``to_real = [Re V, -Im V]`` and ``to_eigen = [Re V^-1; Im V^-1]``.

    ``error_filter`` is ``phi_1(lam / min |lam|)``, the mean of each mode's propagation over the
    slowest time scale, which weights the error estimate (see :meth:`ExpRK4.step`).
    """

    lam: Float[Array, "2 n"]
    to_real: Float[Array, "n m"]
    to_eigen: Float[Array, "m n"]
    error_filter: Float[Array, "2 n"]
    slowest: Float[Array, ""]

    @classmethod
    def of(cls, jac: Float[Array, "n n"]) -> Linearisation:
        lam, vectors = jax.lax.linalg.eig(
            jac, compute_left_eigenvectors=False, enable_eigvec_derivs=True
        )
        inverse = jnp.linalg.inv(vectors)
        slowest = jnp.min(jnp.abs(lam))
        # From the complex quotient lam / slowest, split by phi_functions, not divided in the (2, n)
        # form, which XLA miscompiles under jax.vmap on jaxlib 0.10.2 (docs/troubleshooting.md,
        # "Vmapped ExpRK4 solves at loose tolerances: an outlier point").
        error_filter = phi_functions(lam / slowest, 1)[1]
        return cls(
            jnp.stack([lam.real, lam.imag]),
            jnp.concatenate([vectors.real, -vectors.imag], axis=1),
            jnp.concatenate([inverse.real, inverse.imag], axis=0),
            jnp.stack([error_filter.real, error_filter.imag]),
            slowest,
        )

    def eigen(self, y: Float[Array, " n"]) -> Float[Array, "2 n"]:
        """``V^-1 y``."""
        return (self.to_eigen @ y).reshape(2, y.size)

    def real(self, w: Float[Array, "2 n"]) -> Float[Array, " n"]:
        """``Re(V w)``."""
        return self.to_real @ w.reshape(-1)


def equilibrium_jacobian(f, y0: Float[Array, " n"], newton_steps: int) -> Float[Array, "n n"]:
    """Jacobian of ``f`` at the root of ``f`` that ``newton_steps`` Newton steps from ``y0`` reach,
    or at ``y0`` if they do not reduce ``|f|`` by 1e-6 (no equilibrium nearby)."""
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
        jac = equilibrium_jacobian(
            lambda y: fu.ravel_pytree(terms.vf(t0, unravel(y), args))[0], flat0, self.newton_steps
        )
        return Linearisation.of(jac)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def propagators(
        self, solver_state: Linearisation, h
    ) -> tuple[Linearisation, list[Float[Array, "2 m"]]]:
        """The linearisation and ``phi_0..phi_3`` of ``c h lam`` for the step fractions ``c`` of
        :data:`_FRACTIONS`, concatenated (``m = 4 n``): evaluated for every step."""
        lin = solver_state
        return lin, split_phi_functions(
            jnp.concatenate([c * h * lin.lam for c in _FRACTIONS], axis=1)
        )

    def step(self, terms, t0, t1, y0, args, solver_state: Linearisation, made_jump):
        del made_jump
        flat0, unravel = fu.ravel_pytree(y0)
        n = flat0.size
        h = t1 - t0
        lin, phis = self.propagators(solver_state, h)

        def rhs(t, y):
            return fu.ravel_pytree(terms.vf(t, unravel(y), args))[0]

        def remainder(c, w):
            """N at ``t0 + c h`` and the state of eigen-coordinates ``w``, in eigen-coordinates."""
            return lin.eigen(rhs(t0 + c * h, lin.real(w))) - cmul(lin.lam, w)

        at = {c: [p[:, i * n : (i + 1) * n] for p in phis] for i, c in enumerate(_FRACTIONS)}
        (p0, p1, p2, p3), (q0, q1, q2, q3) = at[1.0], at[0.5]
        w0 = lin.eigen(flat0)
        f0 = rhs(t0, flat0)
        n1 = lin.eigen(f0) - cmul(lin.lam, w0)
        half = cmul(q0, w0)
        n2 = remainder(0.5, half + h * cmul(0.5 * q1, n1))
        n3 = remainder(0.5, half + h * (cmul(0.5 * q1 - q2, n1) + cmul(q2, n2)))
        n4 = remainder(1.0, cmul(p0, w0) + h * (cmul(p1 - 2 * p2, n1) + cmul(p2, n2 + n3)))
        a52 = 0.5 * q2 - p3 + 0.25 * p2 - 0.5 * q3
        a54 = 0.25 * q2 - a52
        a51 = 0.5 * q1 - 2 * a52 - a54
        n5 = remainder(0.5, half + h * (cmul(a51, n1) + cmul(a52, n2 + n3) + cmul(a54, n4)))
        # N on [t0, t1] ~ n1 + s d1 + s^2 d2 (quadratic through n1, n5, n4 at s = 0, 1/2, 1).
        d1, d2 = -3 * n1 + 4 * n5 - n4, 2 * n1 - 4 * n5 + 2 * n4

        def extension(theta):
            e0, e1, e2, e3 = at[theta]
            return lin.real(
                cmul(e0, w0)
                + (h * theta) * (cmul(e1, n1) + theta * cmul(e2, d1) + 2 * theta**2 * cmul(e3, d2))
            )

        y1 = extension(1.0)
        # The error estimate, filtered by phi1(T L) with T = 1 / min |lam|, the slowest time scale:
        # the mean of each mode's propagated error over that time; slow modes' errors stay, stiff
        # ones' shrink ~1/(T |lam|). Beyond |h lam| = MAX_SLOW_PHASE for the slowest mode the
        # estimate is inflated, so that the controller refuses such steps smoothly. That alone is
        # not enough: over a period of the sway mode the step's end can be accurate and the three
        # samples of N alias, so the estimate can vanish (measured: 4e-6 of an rtol-1e-3 tolerance
        # at one phase), while the dense output, a polynomial, is ~(h |lam|)^7 off within the step
        # (1.4e-4 rad for a 1.05 s step). Beyond twice MAX_SLOW_PHASE a step also gets
        # ``wall * h |f(y0)|``, which no tolerance accepts.
        inflation = jnp.maximum(1.0, h * lin.slowest / MAX_SLOW_PHASE) ** 6
        wall = jnp.maximum(1.0, h * lin.slowest / (2 * MAX_SLOW_PHASE)) ** 6 - 1.0
        estimate = h * lin.real(cmul(lin.error_filter, cmul(4 * p3 - 2 * p2, n1 - 2 * n5 + n4)))
        error = jax.lax.stop_gradient(inflation * jnp.abs(estimate) + wall * h * jnp.abs(f0))
        values = jnp.stack(
            [flat0, *[extension(theta) for theta in _NODES], y1, h * f0, h * rhs(t1, y1)]
        )
        coeffs = jnp.asarray(_DENSE, dtype=values.dtype) @ values
        return (
            unravel(y1),
            unravel(error),
            dict(coeffs=coeffs),
            solver_state,
            dfx.RESULTS.successful,
        )
