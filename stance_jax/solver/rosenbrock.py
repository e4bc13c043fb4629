"""Rosenbrock (linearly implicit) solvers for diffrax: Rodas4 and Rodas5 with dense output.

The model's stiffness is almost linear (tendon springs and dampers), so a Rosenbrock method
needs no Newton iteration: each step evaluates the Jacobian once, factors
``W = I / (h gamma) - J`` once and solves it once per stage.  That removes the root-finder
convergence failures that make diffrax's ESDIRK solvers reject steps on this system (see
``docs/benchmarks.md``).

The methods use Hairer & Wanner's transformed formulation (Solving ODEs II, section IV.7;
``rodas.f``): with ``u_i = y0 + sum_j a_ij k_j``,

    W k_i = f(t0 + c_i h, u_i) + sum_j (C_ij / h) k_j + h d_i df/dt,

``y1 = y0 + sum_i b_i k_i`` and the error estimate ``k_s`` (the last stage).  Dense output is
the method's own continuous extension
``y(theta) = (1 - theta) y0 + theta (y1 + (1 - theta) (q_1 + theta (q_2 + theta q_3)))`` with
``q_r = sum_i H_ri k_i``.  Coefficients: Rodas4, Hairer & Wanner (1996); Rodas5, Di Marzo
(1993), as tabulated in OrdinaryDiffEq.jl.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax as dfx
import equinox as eqx
import jax
import jax.flatten_util as fu
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from diffrax._misc import linear_rescale
from jaxtyping import Array, ArrayLike, Float


class RodasTableau:
    """Coefficients of a stiffly accurate Rosenbrock method in transformed variables."""

    def __init__(self, a, C, gamma, c, d, H, order):
        self.a = np.asarray(a, dtype=np.float64)
        self.C = np.asarray(C, dtype=np.float64)
        self.gamma = float(gamma)
        self.c = np.asarray(c, dtype=np.float64)
        self.d = np.asarray(d, dtype=np.float64)
        self.H = np.asarray(H, dtype=np.float64)
        self.order = order
        # Stiffly accurate: y1 = u_s + k_s, i.e. b = (a_s1 .. a_s,s-1, 1).
        self.b = np.concatenate([self.a[-1, :-1], [1.0]])
        self.num_stages = len(self.c)


RODAS4 = RodasTableau(
    a=[
        [0, 0, 0, 0, 0, 0],
        [1.544, 0, 0, 0, 0, 0],
        [0.9466785280815826, 0.2557011698983284, 0, 0, 0, 0],
        [3.314825187068521, 2.896124015972201, 0.9986419139977817, 0, 0, 0],
        [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 0, 0],
        [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1, 0],
    ],
    C=[
        [0, 0, 0, 0, 0, 0],
        [-5.6688, 0, 0, 0, 0, 0],
        [-2.430093356833875, -0.2063599157091915, 0, 0, 0, 0],
        [-0.1073529058151375, -9.594562251023355, -20.47028614809616, 0, 0, 0],
        [7.496443313967647, -10.24680431464352, -33.99990352819905, 11.7089089320616, 0, 0],
        [
            8.083246795921522,
            -7.981132988064893,
            -31.52159432874371,
            16.31930543123136,
            -6.058818238834054,
            0,
        ],
    ],
    gamma=0.25,
    c=[0, 0.386, 0.21, 0.63, 1, 1],
    d=[0.25, -0.1043, 0.1035, -0.0362, 0, 0],
    H=[
        [
            10.12623508344586,
            -7.487995877610167,
            -34.80091861555747,
            -7.992771707568823,
            1.025137723295662,
            0,
        ],
        [
            -0.6762803392801253,
            6.087714651680015,
            16.43084320892478,
            24.76722511418386,
            -6.594389125716872,
            0,
        ],
    ],
    order=4,
)

RODAS5 = RodasTableau(
    a=[
        [0, 0, 0, 0, 0, 0, 0, 0],
        [2.0, 0, 0, 0, 0, 0, 0, 0],
        [3.040894194418781, 1.041747909077569, 0, 0, 0, 0, 0, 0],
        [2.576417536461461, 1.62208306077664, -0.9089668560264532, 0, 0, 0, 0, 0],
        [2.760842080225597, 1.446624659844071, -0.3036980084553738, 0.2877498600325443, 0, 0, 0, 0],
        [
            -14.09640773051259,
            6.925207756232704,
            -41.47510893210728,
            2.343771018586405,
            24.13215229196062,
            0,
            0,
            0,
        ],
        [
            -14.09640773051259,
            6.925207756232704,
            -41.47510893210728,
            2.343771018586405,
            24.13215229196062,
            1,
            0,
            0,
        ],
        [
            -14.09640773051259,
            6.925207756232704,
            -41.47510893210728,
            2.343771018586405,
            24.13215229196062,
            1,
            1,
            0,
        ],
    ],
    C=[
        [0, 0, 0, 0, 0, 0, 0, 0],
        [-10.31323885133993, 0, 0, 0, 0, 0, 0, 0],
        [-21.04823117650003, -7.234992135176716, 0, 0, 0, 0, 0, 0],
        [32.22751541853323, -4.943732386540191, 19.44922031041879, 0, 0, 0, 0, 0],
        [
            -20.69865579590063,
            -8.816374604402768,
            1.260436877740897,
            -0.7495647613787146,
            0,
            0,
            0,
            0,
        ],
        [
            -46.22004352711257,
            -17.49534862857472,
            -289.6389582892057,
            93.60855400400906,
            318.3822534212147,
            0,
            0,
            0,
        ],
        [
            34.20013733472935,
            -14.1553540271769,
            57.823356409884,
            25.83362985412365,
            1.408950972071624,
            -6.551835421242162,
            0,
            0,
        ],
        [
            42.57076742291101,
            -13.80770672017997,
            93.98938432427124,
            18.77919633714503,
            -31.5835918722337,
            -6.685968952921985,
            -5.810979938412932,
            0,
        ],
    ],
    gamma=0.19,
    c=[0, 0.38, 0.3878509998321533, 0.483971893787384, 0.457047700881958, 1, 1, 1],
    d=[
        0.19,
        -0.1823079225333714636,
        -0.319231832186874912,
        0.3449828624725343,
        -0.377417564392089818,
        0,
        0,
        0,
    ],
    H=[
        [
            27.354592673333357,
            -6.925207756232857,
            26.40037733258859,
            0.5635230501052979,
            -4.699151156849391,
            -1.6008677469422725,
            -1.5306074446748028,
            -1.3929872940716344,
        ],
        [
            44.19024239501722,
            1.3677947663381929e-13,
            202.93261852171622,
            -35.5669339789154,
            -181.91095152160645,
            3.4116351403665033,
            2.5793540257308067,
            2.2435122582734066,
        ],
        [
            -44.0988150021747,
            -5.755396159656812e-13,
            -181.26175034586677,
            56.99302194811676,
            183.21182741427398,
            -7.480257918273637,
            -5.792426076169686,
            -5.32503859794143,
        ],
    ],
    order=5,
)


class RodasInterpolation(dfx.AbstractLocalInterpolation):
    """The continuous extension of a Rodas step (see the module docstring)."""

    t0: Float[ArrayLike, ""]
    t1: Float[ArrayLike, ""]
    y0: Float[Array, " n"]
    y1: Float[Array, " n"]
    q: Float[Array, "r n"]  # dense-output combinations of the stages

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return self.evaluate(t1) - self.evaluate(t0)
        theta = linear_rescale(self.t0, t0, self.t1)
        inner = jnp.zeros_like(self.y0)
        for q_r in self.q[::-1]:
            inner = q_r + theta * inner
        return (1 - theta) * self.y0 + theta * (self.y1 + (1 - theta) * inner)


class ArrowSolve(eqx.Module):
    """Solve ``W = c I - J`` with the arrow structure of second-order systems ``z = (q, v)``,
    ``q' = v``.

    The acceleration Jacobians ``A_q``, ``A_v`` must couple the first coordinate to all others and
    every other coordinate only to itself and the first, as the reduced dynamics (3.15) do.
    Eliminating ``k_v = c k_q - r_q`` leaves ``M k_q = r_v + (c I - A_v) r_q`` with
    ``M = c^2 I - c A_v - A_q``, again an arrow matrix, solved through the Schur complement of its
    diagonal part: no pivoting, no LAPACK calls, elementwise under ``vmap``.  A Jacobian with
    entries off the arrow is refused (``RESULTS.singular``), never silently mis-solved.
    """

    def factor(self, jac, c):
        n = jac.shape[0] // 2
        a_q, a_v = jac[n:, :n], jac[n:, n:]
        m = c**2 * jnp.eye(n, dtype=jac.dtype) - c * a_v - a_q
        diag = jnp.diagonal(m)[1:]
        row, col = m[0, 1:], m[1:, 0]
        schur = m[0, 0] - jnp.sum(row * col / diag)
        off_pattern = jnp.any(jnp.where(arrow_pattern(jac.shape[0]), 0.0, jac) != 0)
        return (c, a_v, row, col, diag, schur), dfx.RESULTS.where(
            off_pattern, dfx.RESULTS.singular, dfx.RESULTS.successful
        )

    def solve(self, factor, b):
        c, a_v, row, col, diag, schur = factor
        n = a_v.shape[0]
        b_q, b_v = b[:n], b[n:]
        r = b_v + c * b_q - a_v @ b_q
        k0 = (r[0] - jnp.sum(row * r[1:] / diag)) / schur
        k_rest = (r[1:] - col * k0) / diag
        k_q = jnp.concatenate([k0[None], k_rest])
        return jnp.concatenate([k_q, c * k_q - b_q])


def arrow_pattern(n: int) -> np.ndarray:
    """Boolean mask of the entries of an (n, n) Jacobian that :class:`ArrowSolve` may use."""
    m = n // 2
    arrow = np.eye(m, dtype=bool)
    arrow[0, :] = arrow[:, 0] = True
    mask = np.zeros((n, n), dtype=bool)
    mask[:m, m:] = np.eye(m, dtype=bool)
    mask[m:, :m] = mask[m:, m:] = arrow
    return mask


class LUSolve(eqx.Module):
    """Solve ``W = c I - J`` by dense LU with partial pivoting (any system)."""

    def factor(self, jac, c):
        return jsl.lu_factor(
            c * jnp.eye(jac.shape[0], dtype=jac.dtype) - jac
        ), dfx.RESULTS.successful

    def solve(self, factor, b):
        return jsl.lu_solve(factor, b)


class AbstractRodas(dfx.AbstractAdaptiveSolver):
    """A Rosenbrock method on a single ``ODETerm`` with an array state (not an SDE solver).

    ``filter_error=True`` passes the error estimate through ``(I - h gamma J)^-1`` (Shampine's
    filter, as Radau5 does): non-stiff components are unchanged, the local errors of stiff,
    strongly damped components, which do not propagate, are scaled by ~1 / (h gamma |lambda|).
    ``differentiate_jacobian=False`` treats the step's Jacobian as a constant under autodiff
    (it only sets the linear solves; gradients then differ from the exact derivative of the
    discrete solution by a truncation-size amount, and reverse mode skips second derivatives).
    ``linear_solve`` factors and solves ``W``: :class:`LUSolve` (any system, the default) or
    :class:`ArrowSolve` (the structure of the reduced dynamics (3.15)).
    """

    term_structure: ClassVar = dfx.AbstractTerm
    interpolation_cls: ClassVar = RodasInterpolation
    tableau: ClassVar[RodasTableau]
    filter_error: bool = eqx.field(static=True, default=False)
    differentiate_jacobian: bool = eqx.field(static=True, default=True)
    linear_solve: ArrowSolve | LUSolve = LUSolve()

    def order(self, terms):
        return self.tableau.order

    def error_order(self, terms):
        return self.tableau.order

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        tab = self.tableau
        flat0, unravel = fu.ravel_pytree(y0)
        h = t1 - t0

        def f(t, y):
            return fu.ravel_pytree(terms.vf(t, unravel(y), args))[0]

        f0, f_t = jax.jvp(lambda t: f(t, flat0), (t0,), (jnp.ones_like(t0),))
        jac = jax.jacfwd(lambda y: f(t0, y))(flat0)
        if not self.differentiate_jacobian:
            jac = jax.lax.stop_gradient(jac)
        factor, result = self.linear_solve.factor(jac, 1 / (h * tab.gamma))

        def solve(b):
            return self.linear_solve.solve(factor, b)

        ks = []
        for i in range(tab.num_stages):
            if i == 0:
                fi = f0
                u = flat0
            else:
                u = flat0 + sum(tab.a[i, j] * ks[j] for j in range(i) if tab.a[i, j] != 0)
                fi = f(t0 + tab.c[i] * h, u)
            rhs = fi + sum((tab.C[i, j] / h) * ks[j] for j in range(i) if tab.C[i, j] != 0)
            if tab.d[i] != 0:
                rhs = rhs + (h * tab.d[i]) * f_t
            ks.append(solve(rhs))
        k = jnp.stack(ks)
        y1 = u + ks[-1]
        q = jnp.tensordot(jnp.asarray(tab.H, dtype=flat0.dtype), k, axes=1)
        error = ks[-1]
        if self.filter_error:
            error = solve(error / (h * tab.gamma))
        # The error estimate only chooses step sizes: no gradient through it, so derivatives are
        # those of the solution on the accepted time grid (not of round-off-driven step choices).
        error = jax.lax.stop_gradient(error)
        dense_info = dict(y0=flat0, y1=y1, q=q)
        return unravel(y1), unravel(error), dense_info, None, result


class Rodas4(AbstractRodas):
    """Rodas4: L-stable, stiffly accurate Rosenbrock method of order 4(3), 6 stages."""

    tableau: ClassVar[RodasTableau] = RODAS4


class Rodas5(AbstractRodas):
    """Rodas5: L-stable, stiffly accurate Rosenbrock method of order 5(4), 8 stages."""

    tableau: ClassVar[RodasTableau] = RODAS5
