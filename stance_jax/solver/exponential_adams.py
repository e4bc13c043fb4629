"""A fixed-step exponential Adams method for sweeps: one right-hand side per step, no LU, no
phi-function per step, and an estimate of its own error.

As in :mod:`~stance_jax.solver.exponential`, write ``f(t, y) = L y + N(t, y)`` with ``L`` the
Jacobian at the equilibrium nearest ``y0``, ``L = V diag(lam) V^-1``, and propagate the linear
part exactly in the eigenbasis ``w = V^-1 y``, held in real form (:class:`RealEigenbasis`: one real
coordinate per state, a conjugate pair's two being its real and imaginary parts).  With one step
length ``h`` per trajectory the phi-functions are evaluated once, and a step is the exponential
Adams-Bashforth method of order two ("ETD2" of Cox and Matthews, J. Comput. Phys. 176 (2002) 430),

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
angle), with that quantity's range; :meth:`ExpAB2.integrate`, the integrator
:func:`stance_jax.simulate.solve` calls, re-solves with an adaptive fallback where they say the
fixed step cannot be trusted.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import diffrax as dfx
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .exponential import equilibrium_jacobian, split_phi_functions
from .integrator import AbstractIntegrator, Samples
from .settings import DEFAULT, SolverSettings


class RealEigenbasis(eqx.Module):
    """``L = V diag(lam) V^-1`` in real coordinates ``x = T^-1 y``: a conjugate pair ``(v, conj v)``
    takes two adjacent slots, the real and imaginary parts of its coefficient (columns ``2 Re v``
    and ``-2 Im v`` of ``T``), a real mode one slot (column ``v``), pairs first.  Multiplying a
    mode's coefficient by a complex function of its eigenvalue (``exp(h lam)``, ``phi_k(h lam)``) is
    then a 2 x 2 rotation-scaling of its slots, :meth:`apply`.

    Against the complex eigenbasis of :class:`~stance_jax.solver.exponential.Linearisation`, which
    holds both members of a pair (18 x 36 real changes of basis), this halves the work per step,
    with the same samples to round-off (``docs/benchmarks.md``, "What took it past 10x").  The slots
    are ordered per point (a sort of the eigenvalues, once per trajectory), so any mix of real and
    complex modes vmaps.  Eigenvector derivatives are on, as in ``Linearisation``, so gradients
    pass through it.
    """

    lam: Float[Array, "2 n"]
    sign: Float[Array, " n"]
    to_real: Float[Array, "n n"]
    to_eigen: Float[Array, "n n"]

    @classmethod
    def of(cls, jac: Float[Array, "n n"]) -> RealEigenbasis:
        n = jac.shape[0]
        lam, vectors = jax.lax.linalg.eig(
            jac, compute_left_eigenvectors=False, enable_eigvec_derivs=True
        )
        upper = lam.imag > 0  # one member of each pair; its conjugate's slot is its imaginary part
        order = jnp.argsort(jnp.where(upper, 0, jnp.where(lam.imag == 0, 1, 2)), stable=True)
        pairs = jnp.sum(upper)
        slot = jnp.arange(n)
        in_pair = slot < 2 * pairs
        mode = order[jnp.where(in_pair, slot // 2, slot - pairs)]
        first = slot % 2 == 0
        v = vectors[:, mode]
        to_real = jnp.where(in_pair, jnp.where(first, 2 * v.real, -2 * v.imag), v.real)
        return cls(
            jnp.stack([lam[mode].real, jnp.where(in_pair, lam[mode].imag, 0.0)]),
            jnp.where(first, -1.0, 1.0),
            to_real,
            jnp.linalg.inv(to_real),
        )

    def apply(self, c: Float[Array, "2 n"], x: Float[Array, " n"]) -> Float[Array, " n"]:
        """Each mode's coefficient times ``c`` (per slot, complex as ``(real, imaginary)`` rows, a
        function of the slot's eigenvalue): ``(c_r x_0 - c_i x_1, c_i x_0 + c_r x_1)`` on a pair's
        slots."""
        return c[0] * x + self.sign * c[1] * _swap_pairs(x)

    def eigen(self, y: Float[Array, " n"]) -> Float[Array, " n"]:
        """``x = T^-1 y``."""
        return self.to_eigen @ y

    def real(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """``y = T x``."""
        return self.to_real @ x


def _swap_pairs(x: Float[Array, " n"]) -> Float[Array, " n"]:
    """``x`` with slots ``2k`` and ``2k + 1`` exchanged (an odd last slot, a real mode's, kept)."""
    even = x.shape[0] - x.shape[0] % 2
    swapped = x[:even].reshape(-1, 2)[:, ::-1].reshape(-1)
    return swapped if even == x.shape[0] else jnp.concatenate([swapped, x[even:]])


class ExpAB2(AbstractIntegrator):
    """Settings of a fixed-step exponential Adams-Bashforth-2 solve with an adaptive fallback.

    A step is ``samples_per_step`` sample intervals (4: 40 ms at 100 Hz); sample times must be
    uniform.  A solve whose estimated sway-angle error exceeds ``tolerance`` (rad), that falls, or
    that is not finite is re-solved with ``fallback`` (with the fall event); under ``jax.vmap`` the
    fallback runs for the batch when any point needs it, and each point keeps the solve it can
    trust. ``newton_steps`` find the equilibrium where ``L`` is taken, as for ExpRK4.  Made for many
    solves at once (sweeps, ``docs/benchmarks.md``).
    """

    samples_per_step: int = eqx.field(static=True, default=4)
    tolerance: float = eqx.field(static=True, default=1e-5)
    fallback: SolverSettings = eqx.field(static=True, default=DEFAULT)
    newton_steps: int = eqx.field(static=True, default=4)

    def __check_init__(self):
        if not (isinstance(self.samples_per_step, int) and self.samples_per_step >= 1):
            raise ValueError(
                f"ExpAB2.samples_per_step = {self.samples_per_step!r}; expected an integer >= 1"
            )
        if not (
            isinstance(self.tolerance, (int, float))
            and math.isfinite(self.tolerance)
            and self.tolerance > 0
        ):
            raise ValueError(
                f"ExpAB2.tolerance = {self.tolerance!r} rad; expected a positive finite number"
            )

    name = "expab2"

    @property
    def max_steps(self) -> int:
        """The fallback's step limit (the fixed-step solve takes :func:`step_count` steps)."""
        return self.fallback.max_steps

    def describe(self) -> dict:
        """``name``, ``rtol`` and ``atol`` (None: the step is fixed), ``samples_per_step``,
        ``tolerance_rad`` and the fallback's :meth:`~SolverSettings.describe`."""
        return {
            "name": self.name,
            "rtol": None,
            "atol": None,
            "samples_per_step": self.samples_per_step,
            "tolerance_rad": self.tolerance,
            "fallback": self.fallback.describe(),
        }

    def integrate(
        self, model, params, z0: Float[Array, " m"], ts: Float[Array, " n"], torque, falls
    ) -> Samples:
        """The fixed-step solve where it is trusted (error estimate of the sway angle within
        ``tolerance``, its lowest and highest sample standing by ``falls``, finite, uniform ``ts``),
        else the ``fallback``'s (see :meth:`AbstractIntegrator.integrate`).

        The fallback runs only if some point needs it: its ``lax.cond`` asks ``unvmap_any``, so
        under ``vmap`` it is one branch for the batch.  (Checking the extremes suffices where the
        standing angles are an interval, as for every criterion of :mod:`~stance_jax.model.falls`;
        the sway angle is a coordinate of every model's state, so its gradient is the functional
        watched.)
        """
        sway_angle = jax.grad(lambda z: model.sway(z)[0])(z0)
        fixed_step = integrate(
            lambda t, z: model.rhs(t, z, params, torque),
            z0,
            ts,
            sway_angle,
            self.samples_per_step,
            self.newton_steps,
        )
        ys, extremes = fixed_step.ys, fixed_step.observed_range
        standing = (
            True
            if falls is None
            else jnp.all(jax.vmap(lambda a: falls.margin(a, params))(extremes) > 0)
        )
        trusted = (
            fixed_step.uniform
            & standing
            & jnp.all(jnp.isfinite(extremes))
            & (fixed_step.error <= self.tolerance)
        )
        steps = step_count(ts.shape[0], self.samples_per_step)
        fixed = (ys, jnp.asarray(jnp.inf), jnp.asarray(steps, dtype=jnp.int32))

        def fallback():
            redone = self.fallback.integrate(model, params, z0, ts, torque, falls)
            kept = [
                jnp.where(trusted, a, b.astype(a.dtype))
                for a, b in zip(fixed, (redone.ys, redone.fall_time, redone.num_steps))
            ]
            return *kept, dfx.RESULTS.where(trusted, dfx.RESULTS.successful, redone.result)

        return Samples(
            *jax.lax.cond(
                eqxi.unvmap_any(~trusted), fallback, lambda: (*fixed, dfx.RESULTS.successful)
            )
        )


class FixedStepSolution(eqx.Module):
    """A fixed-step solve: ``ys`` at the sample times and what says whether to trust it.

    ``observed`` is a linear functional of the state (e.g. the sway angle): ``error`` estimates its
    largest error over the step ends, ``observed_range`` is its (lowest, highest) sample.
    ``uniform`` is False where the sample times are not equally spaced (``ys`` then are not at
    them).
    """

    ys: Float[Array, "n m"]
    error: Float[Array, ""]
    observed_range: Float[Array, "2"]
    uniform: Bool[Array, ""]


def step_count(samples: int, samples_per_step: int) -> int:
    """Steps of a fixed-step solve sampled ``samples`` times (the last may end past the last
    sample)."""
    return -(-(samples - 1) // samples_per_step)


def integrate(
    rhs: Callable[[Float[Array, ""], Float[Array, " m"]], Float[Array, " m"]],
    y0: Float[Array, " m"],
    ts: Float[Array, " n"],
    observed: Float[Array, " m"],
    samples_per_step: int,
    newton_steps: int,
) -> FixedStepSolution:
    """The fixed-step solve from ``y0`` at ``ts[0]``, sampled at ``ts``, watching
    ``observed . y``."""
    s = samples_per_step
    n = ts.shape[0]
    steps = step_count(n, s)
    dt = ts[1] - ts[0]
    uniform = jnp.all(jnp.abs(jnp.diff(ts) - dt) <= 1e-9 * jnp.abs(dt))
    h = s * dt
    basis = RealEigenbasis.of(equilibrium_jacobian(lambda y: rhs(ts[0], y), y0, newton_steps))
    m = y0.size
    e0, e1, e2, e3 = split_phi_functions(h * basis.lam, 3)
    local = h * (e3 + 0.5 * e2)
    watched = observed @ basis.to_real  # observed . y = watched . x
    hermite = _hermite_weights(s)
    times = basis.apply

    def advance(x, n_now, slope):
        """``x`` one step on with ``N ~ n_now + theta slope`` over the step (the Adams
        quadrature)."""
        return times(e0, x) + h * (times(e1, n_now) + times(e2, slope))

    def evaluate(t, x):
        """``(y, f(t, y), N)`` at eigen-coordinates ``x``."""
        y = basis.real(x)
        f = rhs(t, y)
        return y, f, basis.eigen(f) - times(basis.lam, x)

    # The first step is ETD2RK: N's slope over it from an exponential-Euler predictor.  Carrying
    # N_(-1) = N_0 - slope makes it the Adams step of the loop; its error estimate, the corrector's
    # size, is added after the loop, propagated at the fastest growth of the linear part.
    x0 = basis.eigen(y0)
    _, f0, n0 = evaluate(ts[0], x0)
    predicted = advance(x0, n0, jnp.zeros_like(n0))
    slope0 = evaluate(ts[0] + h, predicted)[2] - n0

    def step(carry, k):
        ys, x, y, f, n_now, n_last, n_before, error, worst, lowest, highest = carry
        x_next = advance(x, n_now, n_now - n_last)
        y_next, f_next, n_next = evaluate(ts[0] + (k + 1) * h, x_next)
        # Samples within the step: the cubic Hermite interpolant of y and h f at its ends; they and
        # the step's end are written into the output in place (stacking and
        # appending the end copied it).
        samples = hermite @ jnp.stack([y, h * f, y_next, h * f_next])
        ys = jax.lax.dynamic_update_slice(ys, jnp.concatenate([samples, y_next[None]]), (k * s, 0))
        values = samples @ observed
        error = times(e0, error) + times(local, n_now - 2 * n_last + n_before)
        worst = jnp.maximum(worst, jnp.abs(watched @ error))
        carry = (
            ys,
            x_next,
            y_next,
            f_next,
            n_next,
            n_now,
            n_last,
            error,
            worst,
            jnp.minimum(lowest, jnp.min(values)),
            jnp.maximum(highest, jnp.max(values)),
        )
        return carry, None

    start = (
        jnp.zeros((steps * s + 1, m), y0.dtype),
        x0,
        y0,
        f0,
        n0,
        n0 - slope0,
        n0 - 2 * slope0,
        jnp.zeros_like(x0),
        jnp.zeros(()),
        observed @ y0,
        observed @ y0,
    )
    (ys, _, y_end, *_, worst, lowest, highest), _ = jax.lax.scan(step, start, jnp.arange(steps))
    ys = ys if ys.shape[0] == n else ys[:n]
    first = advance(x0, n0, slope0) - predicted
    growth = jnp.exp(jnp.maximum(0.0, jnp.max(basis.lam[0])) * (ts[-1] - ts[0]))
    worst = worst + growth * jnp.abs(watched) @ jnp.abs(first)
    ends = observed @ y_end
    return FixedStepSolution(
        ys, worst, jnp.stack([jnp.minimum(lowest, ends), jnp.maximum(highest, ends)]), uniform
    )


def _hermite_weights(samples_per_step: int) -> Float[Array, "s 4"]:
    """Rows: the cubic Hermite weights of ``(y0, h y0', y1, h y1')`` at ``theta = k / s``,
    ``k = 0..s-1``."""
    theta = jnp.arange(samples_per_step) / samples_per_step
    return jnp.stack(
        [
            2 * theta**3 - 3 * theta**2 + 1,
            theta**3 - 2 * theta**2 + theta,
            3 * theta**2 - 2 * theta**3,
            theta**3 - theta**2,
        ],
        axis=1,
    )
