"""Integrate the reduced dynamics (3.15) with diffrax and return time, states and torques.

:func:`solve` is pure (``jit``, ``vmap`` and ``grad`` apply) and reports solver failure in
``Solution.result``; :func:`simulate` validates its inputs, runs :func:`solve` compiled and
raises :class:`SolverError` rather than returning a failed or non-finite solution.
The solver choice is documented, with its measurements, in ``docs/model.md``.
"""

from __future__ import annotations

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from .model import full as dyn
from .model.inputs import ZeroTorque
from .model.params import UNITS, Params
from .solver.rosenbrock import Rodas4, Rodas5


class SolverError(RuntimeError):
    """The solver failed (step limit, step-size collapse) or produced non-finite values."""


class SolverSettings(eqx.Module):
    """Which diffrax solver to use and how tightly (all fields static under ``jit``).

    ``method`` is ``"rodas5"`` (the default), ``"rodas5-lu"`` or ``"rodas4"``, the Rosenbrock
    methods of :mod:`stance_jax.solver.rosenbrock` (one Jacobian and one factorisation per step, no
    Newton iteration), ``"kvaerno5"`` / ``"kvaerno3"`` (L-stable ESDIRK with an optimistix Newton
    root finder) or ``"tsit5"`` (explicit).  ``"rodas5"`` solves its linear systems with the arrow
    structure of the model's Jacobian (:func:`~stance_jax.solver.rosenbrock.arrow_factor`; a system
    without it is refused as ``RESULTS.singular``), ``"rodas5-lu"`` and ``"rodas4"`` by dense LU
    (any system).  The default, Rodas5 at rtol 1e-7, atol 1e-10, reproduces Kvaerno5 at rtol 1e-8
    to 1.4e-10 rad over 100 s of thesis sway in about 1/15 of the time; the measurements are in
    ``docs/model.md`` and ``docs/benchmarks.md``.

    ``adjoint`` is how gradients go through the solve: ``"reverse"`` (for ``jax.grad`` and
    ``jax.jacrev``: diffrax's ``RecursiveCheckpointAdjoint`` with one checkpoint per step, see
    :meth:`adjoint_method`) or ``"forward"`` (``diffrax.ForwardMode``, for ``jax.jvp`` and
    ``jax.jacfwd``: cheaper for a few parameters).
    """

    method: str = eqx.field(static=True, default="rodas5")
    rtol: float = eqx.field(static=True, default=1e-7)
    atol: float = eqx.field(static=True, default=1e-10)
    max_steps: int = eqx.field(static=True, default=100_000)
    adjoint: str = eqx.field(static=True, default="reverse")

    def solver(self) -> dfx.AbstractSolver:
        newton = optx.Newton(rtol=self.rtol, atol=self.atol)
        solvers = {
            "kvaerno5": lambda: dfx.Kvaerno5(root_finder=newton),
            "kvaerno3": lambda: dfx.Kvaerno3(root_finder=newton),
            "tsit5": dfx.Tsit5,
            "rodas5": lambda: Rodas5(linear_solver="arrow"),
            "rodas5-lu": Rodas5,
            "rodas4": Rodas4,
        }
        if self.method not in solvers:
            raise ValueError(f"unknown solver method {self.method!r}; expected one of {sorted(solvers)}")
        return solvers[self.method]()

    def adjoint_method(self) -> dfx.AbstractAdjoint:
        """The diffrax adjoint of ``adjoint``.

        Reverse mode keeps a checkpoint per step (``max_steps`` of them) rather than diffrax's
        default ~log(max_steps): with fewer, the backward pass recomputes steps, XLA compiles that
        recomputation separately, and on this stiff system its round-off can accept a step the
        forward pass rejected (or choose another step size), so the gradient belongs to another
        trajectory.  Measured over 20 s: 4-84 % off CVODES' forward sensitivities with the default,
        1e-7 with a checkpoint per step (``docs/benchmarks.md``, ``tests/test_rosenbrock.py``).
        """
        if self.adjoint == "reverse":
            return dfx.RecursiveCheckpointAdjoint(checkpoints=self.max_steps)
        if self.adjoint == "forward":
            return dfx.ForwardMode()
        raise ValueError(f"unknown adjoint {self.adjoint!r}; expected 'reverse' or 'forward'")

    def describe(self) -> dict:
        return {"name": self.method, "rtol": self.rtol, "atol": self.atol}


class Solution(eqx.Module):
    """A simulated trajectory sampled at ``t``; torques are per shank (N m, see ``docs/model.md``)."""

    t: Float[Array, "n"]
    state: Float[Array, "n 18"]
    unit_torque: Float[Array, "n 2 4"]
    internal_torque: Float[Array, "n 2"]
    gravity_torque: Float[Array, "n"]
    num_steps: Int[Array, ""]
    result: dfx.RESULTS
    settings: SolverSettings

    @property
    def alpha(self) -> Float[Array, "n"]:
        """Sway angle (rad, forward positive)."""
        return self.state[:, 0]

    @property
    def ok(self) -> jax.Array:
        """True where the solve succeeded and every value is finite (works under ``vmap``)."""
        finite = jnp.all(jnp.isfinite(self.state), axis=(-1, -2))
        return (self.result == dfx.RESULTS.successful) & finite

    def summary(self) -> dict:
        """Extremes and time averages (trapezoidal, uniform in time) of the left-shank torques."""
        t = np.asarray(self.t)
        units = np.asarray(self.unit_torque[:, 0, :])
        internal = np.asarray(self.internal_torque[:, 0])
        gravity = np.asarray(self.gravity_torque)

        def mean(x):
            return float(np.trapezoid(x, t) / (t[-1] - t[0]))

        return {
            "alpha_final_rad": float(self.alpha[-1]),
            "alpha_max_rad": float(np.max(self.alpha)),
            "alpha_min_rad": float(np.min(self.alpha)),
            "internal_torque_max_Nm": float(internal.max()),
            "internal_torque_min_Nm": float(internal.min()),
            "internal_torque_mean_Nm": mean(internal),
            "gravity_torque_max_Nm": float(gravity.max()),
            "gravity_torque_min_Nm": float(gravity.min()),
            "gravity_torque_mean_Nm": mean(gravity),
            "unit_torque_max_Nm": dict(zip(UNITS, map(float, units.max(axis=0)))),
            "unit_torque_min_Nm": dict(zip(UNITS, map(float, units.min(axis=0)))),
            "unit_torque_peak_Nm": dict(zip(UNITS, map(float, np.abs(units).max(axis=0)))),
            "solver": {**self.settings.describe(), "steps": int(self.num_steps)},
        }

    def check(self) -> Solution:
        """Return ``self``, or raise :class:`SolverError` saying what went wrong."""
        if not bool(jnp.all(self.result == dfx.RESULTS.successful)):
            raise SolverError(
                f"solver {self.settings.method} failed after {int(jnp.max(self.num_steps))} steps "
                f"(max_steps={self.settings.max_steps}): {dfx.RESULTS[self.result]}")
        if not bool(jnp.all(jnp.isfinite(self.state))):
            raise SolverError(f"solver {self.settings.method} produced non-finite states")
        return self


def integrate(vector_field, y0, ts: Float[Array, "n"], args, settings: SolverSettings, dt0: float = 1e-4):
    """diffrax solve of ``vector_field(t, y, args)`` from ``y0`` at ``ts[0]``, sampled at ``ts``;
    failures are reported in the result, not raised."""
    return dfx.diffeqsolve(
        dfx.ODETerm(vector_field), settings.solver(), ts[0], ts[-1], dt0, y0, args=args,
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=dfx.PIDController(rtol=settings.rtol, atol=settings.atol),
        max_steps=settings.max_steps, adjoint=settings.adjoint_method(), throw=False,
    )


def solve(params: Params, z0: Float[Array, "18"], ts: Float[Array, "n"], torque=ZeroTorque(), *,
          friction: bool = False, settings: SolverSettings = SolverSettings()) -> Solution:
    """Integrate from ``z0`` at ``ts[0]`` and sample at ``ts``; pure and traceable.

    Failures are not raised here (so this composes with ``vmap``); check ``Solution.ok``.
    """
    sol = integrate(lambda t, z, args: dyn.rhs(t, z, args[0], args[1], friction), z0, ts,
                    (params, torque), settings)
    states = sol.ys
    units = jax.vmap(lambda t, z: dyn.unit_torques(t, z, params, torque, friction))(ts, states)
    return Solution(
        t=ts, state=states, unit_torque=units, internal_torque=units.sum(axis=-1),
        gravity_torque=jax.vmap(lambda z: dyn.gravity_torque(z, params))(states),
        num_steps=sol.stats["num_steps"], result=sol.result, settings=settings,
    )


_solve_jit = eqx.filter_jit(solve)


def sample_times(duration: float, sample_rate: float = 100.0) -> Float[Array, "n"]:
    """Uniform sample times ``0, 1/sample_rate, ..., duration``."""
    n = int(round(duration * sample_rate)) + 1
    return jnp.linspace(0.0, duration, n)


def simulate(params: Params, alpha0: float = 0.01, duration: float = 100.0, *, sample_rate: float = 100.0,
             torque=ZeroTorque(), friction: bool = False,
             settings: SolverSettings = SolverSettings()) -> Solution:
    """Simulate from the thesis initial condition (tendon balance at ``alpha0``, at rest).

    Raises ``ValueError`` for a non-positive or non-finite duration or sample rate or a
    non-finite ``alpha0``, and :class:`SolverError` if the solve fails.
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} s; expected a positive finite number")
    if not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"sample_rate = {sample_rate!r} Hz; expected a positive finite number")
    if not math.isfinite(float(alpha0)):
        raise ValueError(f"alpha0 = {alpha0!r} rad; expected a finite number")
    z0 = dyn.initial_state(alpha0, params)
    return _solve_jit(params, z0, sample_times(duration, sample_rate), torque,
                      friction=friction, settings=settings).check()
