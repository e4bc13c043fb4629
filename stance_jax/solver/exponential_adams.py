"""A fixed-step exponential Adams method for sweeps: one right-hand side per step, no LU, no
phi-function per step, and an estimate of its own error.

As in :mod:`~stance_jax.solver.exponential`, write ``f(t, y) = L y + N(t, y)`` with ``L`` the
Jacobian at the equilibrium nearest ``y0``, ``L = V diag(lam) V^-1``, and propagate the linear
part exactly in the eigenbasis ``w = V^-1 y``.  With one step length ``h`` per trajectory the
phi-functions are evaluated once, and a step is the exponential Adams-Bashforth method of order
two ("ETD2" of Cox and Matthews, J. Comput. Phys. 176 (2002) 430),

    w_(n+1) = e^(h lam) w_n + h [phi_1 N_n + phi_2 (N_n - N_(n-1))],   phi_k = phi_k(h lam),

elementwise, with one evaluation of ``f`` and two changes of basis; the first step is their
"ETD2RK" (the slope of ``N`` from an exponential-Euler predictor).  A step is ``samples_per_step``
sample intervals; the samples within it are the cubic Hermite interpolant of ``y`` and ``f`` at its
ends (both computed anyway), which needs no further change of basis.

Its error is estimated, not controlled: the local error of step ``n`` is the next term of the
Adams quadrature, ``h (phi_3 + phi_2 / 2)(N_n - 2 N_(n-1) + N_(n-2))``, and the errors are carried
mode by mode by the exact propagation, signs included, ``e_(n+1) = e^(h lam) e_n + local error``:
a first-order estimate of the global error (the remainder's Jacobian, small near upright, is
neglected).  :func:`integrate` reports its largest value for one observed quantity (the sway
angle), with that quantity's range; :func:`stance_jax.simulate.solve` re-solves with an adaptive
fallback where they say the fixed step cannot be trusted (:class:`ExpAB2`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .exponential import Linearisation, cmul, equilibrium_jacobian, split_phi_functions
from .settings import DEFAULT, SolverSettings


class ExpAB2(eqx.Module):
    """Settings of a fixed-step exponential Adams-Bashforth-2 solve with an adaptive fallback.

    A step is ``samples_per_step`` sample intervals (4: 40 ms at 100 Hz); sample times must be
    uniform.  A solve whose estimated sway-angle error exceeds ``tolerance`` (rad), that falls, or
    that is not finite is re-solved with ``fallback`` (with the fall event); under ``jax.vmap`` the
    fallback runs for the batch when any point needs it, and each point keeps the solve it can trust.
    ``newton_steps`` find the equilibrium where ``L`` is taken, as for ExpRK4.  Made for many solves at
    once (sweeps, ``docs/benchmarks.md``).
    """

    samples_per_step: int = eqx.field(static=True, default=4)
    tolerance: float = eqx.field(static=True, default=1e-5)
    fallback: SolverSettings = eqx.field(static=True, default=DEFAULT)
    newton_steps: int = eqx.field(static=True, default=4)

    def __check_init__(self):
        if not (isinstance(self.samples_per_step, int) and self.samples_per_step >= 1):
            raise ValueError(f"ExpAB2.samples_per_step = {self.samples_per_step!r}; expected an integer >= 1")
        if not (isinstance(self.tolerance, (int, float)) and math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"ExpAB2.tolerance = {self.tolerance!r} rad; expected a positive finite number")

    name = "expab2"
    rtol = None
    atol = None

    @property
    def max_steps(self) -> int:
        """The fallback's step limit (the fixed-step solve takes :func:`step_count` steps)."""
        return self.fallback.max_steps

    def describe(self) -> dict:
        return {"name": self.name, "rtol": None, "atol": None, "samples_per_step": self.samples_per_step,
                "tolerance_rad": self.tolerance, "fallback": self.fallback.describe()}


class FixedStepSolution(eqx.Module):
    """A fixed-step solve: ``ys`` at the sample times and what says whether to trust it.

    ``observed`` is a linear functional of the state (e.g. the sway angle): ``error`` estimates its
    largest error over the step ends, ``observed_range`` is its (lowest, highest) sample.  ``uniform``
    is False where the sample times are not equally spaced (``ys`` then are not at them).
    """

    ys: Float[Array, "n m"]
    error: Float[Array, ""]
    observed_range: Float[Array, "2"]
    uniform: Bool[Array, ""]


def step_count(samples: int, samples_per_step: int) -> int:
    """Steps of a fixed-step solve sampled ``samples`` times (the last may end past the last sample)."""
    return -(-(samples - 1) // samples_per_step)


def integrate(rhs: Callable[[Float[Array, ""], Float[Array, " m"]], Float[Array, " m"]], y0: Float[Array, " m"],
              ts: Float[Array, " n"], observed: Float[Array, " m"], samples_per_step: int,
              newton_steps: int) -> FixedStepSolution:
    """The fixed-step solve from ``y0`` at ``ts[0]``, sampled at ``ts``, watching ``observed . y``."""
    s = samples_per_step
    n = ts.shape[0]
    steps = step_count(n, s)
    dt = ts[1] - ts[0]
    uniform = jnp.all(jnp.abs(jnp.diff(ts) - dt) <= 1e-9 * jnp.abs(dt))
    h = s * dt
    lin = Linearisation.of(equilibrium_jacobian(lambda y: rhs(ts[0], y), y0, newton_steps))
    m = y0.size
    z = h * lin.lam
    e0, e1, e2, e3 = split_phi_functions(z, 3)
    local = h * (e3 + 0.5 * e2)
    watched = observed @ lin.to_real          # observed . Re(V w) = watched . w
    hermite = _hermite_weights(s)

    def advance(w, n_now, slope):
        """``w`` one step on with ``N ~ n_now + theta slope`` over the step (the Adams quadrature)."""
        return cmul(e0, w) + h * (cmul(e1, n_now) + cmul(e2, slope))

    def evaluate(t, w):
        """``(y, f(t, y), N)`` at eigen-coordinates ``w``."""
        y = lin.real(w)
        f = rhs(t, y)
        return y, f, lin.eigen(f) - cmul(lin.lam, w)

    # The first step is ETD2RK: N's slope over it from an exponential-Euler predictor.  Carrying
    # N_(-1) = N_0 - slope makes it the Adams step of the loop; its error estimate, the corrector's
    # size, is added after the loop, propagated at the fastest growth of the linear part.
    w0 = lin.eigen(y0)
    _, f0, n0 = evaluate(ts[0], w0)
    predicted = advance(w0, n0, jnp.zeros_like(n0))
    slope0 = evaluate(ts[0] + h, predicted)[2] - n0

    def step(carry, t):
        w, y, f, n_now, n_last, n_before, error, worst, lowest, highest = carry
        w_next = advance(w, n_now, n_now - n_last)
        y_next, f_next, n_next = evaluate(t + h, w_next)
        # Samples within the step: the cubic Hermite interpolant of y and h f at its ends.
        samples = hermite @ jnp.stack([y, h * f, y_next, h * f_next])
        values = samples @ observed
        error = cmul(e0, error) + cmul(local, n_now - 2 * n_last + n_before)
        worst = jnp.maximum(worst, jnp.abs(watched @ error.reshape(-1)))
        carry = (w_next, y_next, f_next, n_next, n_now, n_last, error, worst, jnp.minimum(lowest, jnp.min(values)),
                 jnp.maximum(highest, jnp.max(values)))
        return carry, samples

    start = (w0, y0, f0, n0, n0 - slope0, n0 - 2 * slope0, jnp.zeros_like(w0), jnp.zeros(()), observed @ y0,
             observed @ y0)
    (_, y_end, *_, worst, lowest, highest), samples = jax.lax.scan(step, start, ts[0] + h * jnp.arange(steps))
    ys = jnp.concatenate([samples.reshape(-1, m), y_end[None]])[:n]
    first = advance(w0, n0, slope0) - predicted
    growth = jnp.exp(jnp.maximum(0.0, jnp.max(lin.lam[0])) * (ts[-1] - ts[0]))
    worst = worst + growth * jnp.hypot(watched[:m], watched[m:]) @ jnp.hypot(first[0], first[1])
    ends = observed @ y_end
    return FixedStepSolution(ys, worst, jnp.stack([jnp.minimum(lowest, ends), jnp.maximum(highest, ends)]), uniform)


def _hermite_weights(samples_per_step: int) -> Float[Array, "s 4"]:
    """Rows: the cubic Hermite weights of ``(y0, h y0', y1, h y1')`` at ``theta = k / s``, ``k = 0..s-1``."""
    theta = jnp.arange(samples_per_step) / samples_per_step
    return jnp.stack([2 * theta**3 - 3 * theta**2 + 1, theta**3 - 2 * theta**2 + theta, 3 * theta**2 - 2 * theta**3,
                      theta**3 - theta**2], axis=1)
