"""Integrate an ankle model with diffrax and return time, states and torques.

:func:`solve` is pure (``jit``, ``vmap`` and ``grad`` apply) and reports solver failure in
``Solution.result``; :func:`simulate` validates its inputs, runs :func:`solve` compiled and
raises :class:`SolverError` rather than returning a failed or non-finite solution.  The model
(:class:`~stance_jax.model.FullModel`, :class:`~stance_jax.model.QuasiStaticModel`) and the
solver settings (:class:`~stance_jax.solver.SolverSettings`) are values; the solver choice is
documented, with its measurements, in ``docs/model.md``.
"""

from __future__ import annotations

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .model.base import AbstractAnkleModel
from .model.full import FullModel, gravity_torque
from .model.inputs import ZeroTorque
from .model.names import UNITS
from .model.params import Params, is_concrete, validate
from .solver.settings import SolverSettings


class SolverError(RuntimeError):
    """The solver failed (step limit, step-size collapse) or produced non-finite values."""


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
                f"solver {self.settings.name} failed after {int(jnp.max(self.num_steps))} steps "
                f"(max_steps={self.settings.max_steps}): {dfx.RESULTS[self.result]}")
        if not bool(jnp.all(jnp.isfinite(self.state))):
            raise SolverError(f"solver {self.settings.name} produced non-finite states")
        return self


def integrate(model: AbstractAnkleModel, params: Params, z0: Float[Array, " m"], ts: Float[Array, " n"],
              torque=ZeroTorque(), settings: SolverSettings | None = None) -> dfx.Solution:
    """diffrax solve of ``model.rhs`` from ``z0`` at ``ts[0]``, sampled at ``ts``, in the model's own
    state layout; failures are reported in the result, not raised."""
    settings = model.default_settings if settings is None else settings
    return dfx.diffeqsolve(
        dfx.ODETerm(lambda t, z, args: model.rhs(t, z, args[0], args[1])), settings.solver, ts[0], ts[-1],
        model.initial_step if settings.dt0 is None else settings.dt0, z0, args=(params, torque),
        saveat=dfx.SaveAt(ts=ts), stepsize_controller=settings.stepsize_controller,
        max_steps=settings.max_steps, adjoint=settings.adjoint_method(), throw=False,
    )


def solve(model: AbstractAnkleModel, params: Params, z0: Float[Array, " m"], ts: Float[Array, " n"],
          torque=ZeroTorque(), *, settings: SolverSettings | None = None) -> Solution:
    """Integrate ``model`` from ``z0`` at ``ts[0]`` and sample at ``ts``; pure and traceable.

    Failures are not raised here (so this composes with ``vmap``); check ``Solution.ok``.  The
    returned states are the full model's 18 (``model.full_state``).
    """
    settings = model.default_settings if settings is None else settings
    sol = integrate(model, params, z0, ts, torque, settings)
    units = jax.vmap(lambda t, z: model.unit_torques(t, z, params, torque))(ts, sol.ys)
    states = jax.vmap(lambda z: model.full_state(z, params))(sol.ys)
    return Solution(
        t=ts, state=states, unit_torque=units, internal_torque=units.sum(axis=-1),
        gravity_torque=jax.vmap(lambda z: gravity_torque(z, params))(states),
        num_steps=sol.stats["num_steps"], result=sol.result, settings=settings,
    )


_solve_jit = eqx.filter_jit(solve)


def sample_times(duration: float | int, sample_rate: float | int = 100.0) -> Float[Array, " n"]:
    """Uniform sample times ``0, 1/sample_rate, ..., duration``."""
    n = int(round(duration * sample_rate)) + 1
    return jnp.linspace(0.0, duration, n)


def simulate(params: Params, alpha0: float | int = 0.01, duration: float | int = 100.0, *,
             model: AbstractAnkleModel = FullModel(), sample_rate: float | int = 100.0, torque=ZeroTorque(),
             settings: SolverSettings | None = None) -> Solution:
    """Simulate ``model`` from the thesis initial condition (tendon balance at ``alpha0``, at rest).

    Raises ``ValueError`` for a non-positive or non-finite duration or sample rate or a
    non-finite ``alpha0``, ``ParameterError`` for an impossible parameter set
    (:func:`~stance_jax.model.params.validate`), and :class:`SolverError` if the solve fails.
    """
    if is_concrete(params):
        validate(params, source="simulate")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} s; expected a positive finite number")
    if not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"sample_rate = {sample_rate!r} Hz; expected a positive finite number")
    if not math.isfinite(float(alpha0)):
        raise ValueError(f"alpha0 = {alpha0!r} rad; expected a finite number")
    z0 = model.initial_state(alpha0, params)
    return _solve_jit(model, params, z0, sample_times(duration, sample_rate), torque, settings=settings).check()
