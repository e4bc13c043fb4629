"""Integrate an ankle model with diffrax and return time, states and torques.

:func:`solve` is pure (``jit``, ``vmap`` and ``grad`` apply) and reports solver failure in
``Solution.result``; :func:`simulate` validates its inputs, runs :func:`solve` compiled and
raises :class:`SolverError` rather than returning a failed or non-finite solution.  The model
(:class:`~stance_jax.model.FullModel`, :class:`~stance_jax.model.QuasiStaticModel`) and the
integrator (:class:`~stance_jax.solver.AbstractIntegrator`:
:class:`~stance_jax.solver.SolverSettings`, :class:`~stance_jax.solver.ExpAB2`) are values; the
solver choice is documented, with its measurements, in ``docs/model.md``.

A fall (the centre of mass leaving the base of support, :mod:`stance_jax.model.falls`) ends the
solve as a diffrax event: it is a result, not a failure.  ``Solution.fall_time`` says when, and
the samples after it are NaN (nothing after a fall is quiet stance).
"""

from __future__ import annotations

import math

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .analysis.linear import STABILITY_MARGIN, max_real_part, state_space
from .memory import check_memory
from .model.base import AbstractAnkleModel
from .model.falls import DEFAULT_FALLS, AbstractFallCriterion, check_standing
from .model.full import FullModel, gravity_torque
from .model.inputs import ZeroTorque
from .model.names import UNITS
from .model.params import Params, is_concrete, validate
from .solver.integrator import AbstractIntegrator
from .solver.settings import FALL_TIME_TOLERANCE as FALL_TIME_TOLERANCE
from .solver.settings import SolverSettings


class SolverError(RuntimeError):
    """The solver failed (step limit, step-size collapse) or produced non-finite values."""


class Solution(eqx.Module):
    """A simulated trajectory sampled at ``t``; torques are per shank (N m, see ``docs/model.md``).

    ``fall_time`` is when the body fell (s; ``inf`` if it did not); samples after it are NaN.
    """

    t: Float[Array, "n"]
    state: Float[Array, "n 18"]
    unit_torque: Float[Array, "n 2 4"]
    internal_torque: Float[Array, "n 2"]
    gravity_torque: Float[Array, "n"]
    fall_time: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: dfx.RESULTS
    settings: AbstractIntegrator

    @property
    def alpha(self) -> Float[Array, "n"]:
        """Sway angle (rad, forward positive)."""
        return self.state[..., 0]

    @property
    def fell(self) -> jax.Array:
        """True where the body fell before the end (works under ``vmap``)."""
        return self.result == dfx.RESULTS.event_occurred

    @property
    def standing(self) -> jax.Array:
        """Which samples precede the fall (all of them if there was none)."""
        return self.t <= self.fall_time[..., None]

    @property
    def ok(self) -> jax.Array:
        """True where the solve reached the end or a fall and every sample before it is finite
        (works under ``vmap``)."""
        finite = jnp.all(jnp.isfinite(self.state) | ~self.standing[..., None], axis=(-1, -2))
        return ((self.result == dfx.RESULTS.successful) | self.fell) & finite

    def summary(self) -> dict:
        """Extremes and time averages (trapezoidal, uniform in time) of the left-shank torques, up
        to the fall if there was one; ``fell``, ``fall_time_s`` (None without a fall) and
        ``fall_direction``."""
        # NumPy from here on: every operation on the arrays would be one more program to load.
        keep = np.asarray(self.t) <= float(self.fall_time)
        t = np.asarray(self.t)[keep]
        alpha = np.asarray(self.state)[keep, 0]
        units = np.asarray(self.unit_torque)[keep, 0, :]
        internal = np.asarray(self.internal_torque)[keep, 0]
        gravity = np.asarray(self.gravity_torque)[keep]
        fell = bool(np.isfinite(float(self.fall_time)))

        def mean(x):
            return float(np.trapezoid(x, t) / (t[-1] - t[0])) if t.size > 1 else float(x[0])

        return {
            "fell": fell,
            "fall_time_s": float(self.fall_time) if fell else None,
            "fall_direction": ("forward" if alpha[-1] > 0 else "backward") if fell else None,
            "alpha_final_rad": float(alpha[-1]),
            "alpha_max_rad": float(np.max(alpha)),
            "alpha_min_rad": float(np.min(alpha)),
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

    def check(self, cause: str = "") -> Solution:
        """Return ``self``, or raise :class:`SolverError` saying what went wrong (and ``cause``, the
        likely reason for a solver failure).  A fall is a result, not an error."""
        solved, finite, _ = _verdict(self)
        if not solved:
            raise SolverError(
                f"solver {self.settings.name} failed after {int(jnp.max(self.num_steps))} steps "
                f"(max_steps={self.settings.max_steps}): {dfx.RESULTS[self.result]}"
                + (f" Likely cause: {cause}." if cause else "")
            )
        if not finite:
            raise SolverError(f"solver {self.settings.name} produced non-finite states")
        return self


def _verdict(solution: Solution) -> tuple[bool, bool, bool]:
    """Whether every solve of ``solution`` reached its end or a fall, whether all are finite
    (:attr:`Solution.ok`) and whether any hit the step limit.  In NumPy, as
    :meth:`Solution.summary`, so that a warm ``stance simulate`` neither traces nor loads a
    program for it (``docs/benchmarks.md``, "Start-up")."""
    result, successful, event, limit = (
        np.asarray(jax.tree_util.tree_leaves(r)[0])
        for r in (
            solution.result,
            dfx.RESULTS.successful,
            dfx.RESULTS.event_occurred,
            dfx.RESULTS.max_steps_reached,
        )
    )
    solved = (result == successful) | (result == event)
    standing = np.asarray(solution.t) <= np.asarray(solution.fall_time)[..., None]
    finite = np.all(np.isfinite(np.asarray(solution.state)) | ~standing[..., None], axis=(-1, -2))
    return bool(np.all(solved)), bool(np.all(solved & finite)), bool(np.any(result == limit))


def integrate(
    model: AbstractAnkleModel,
    params: Params,
    z0: Float[Array, " m"],
    ts: Float[Array, " n"],
    torque=ZeroTorque(),
    settings: SolverSettings | None = None,
    falls: AbstractFallCriterion | None = None,
) -> dfx.Solution:
    """diffrax solve of ``model.rhs`` from ``z0`` at ``ts[0]``, in the model's own state layout;
    failures are reported in the result, not raised.

    ``ys`` and ``ts`` are pairs: the samples at ``ts`` and the state and time where the solve
    ended (``ts[-1]``, or the fall: with ``falls`` a terminating event at ``falls.margin = 0``,
    located by a root finder; ``result`` is then ``event_occurred`` and later samples are ``inf``).
    This is :meth:`SolverSettings.diffeqsolve <stance_jax.solver.SolverSettings.diffeqsolve>`.
    """
    settings = model.default_settings if settings is None else settings
    return settings.diffeqsolve(model, params, z0, ts, torque, falls)


def solve(
    model: AbstractAnkleModel,
    params: Params,
    z0: Float[Array, " m"],
    ts: Float[Array, " n"],
    torque=ZeroTorque(),
    *,
    settings: AbstractIntegrator | None = None,
    falls: AbstractFallCriterion | None = DEFAULT_FALLS,
) -> Solution:
    """Integrate ``model`` from ``z0`` at ``ts[0]`` and sample at ``ts``; pure and traceable.

    Failures are not raised here (so this composes with ``vmap``); check ``Solution.ok``.  The
    solve stops where the body falls by ``falls`` (:mod:`stance_jax.model.falls`; ``None``: never),
    and ``Solution.fall_time`` says when.  The returned states are the full model's 18
    (``model.full_state``).  ``settings`` is any :class:`~stance_jax.solver.AbstractIntegrator`
    (default: ``model.default_settings``), whose ``integrate`` gives the samples; with
    :class:`~stance_jax.solver.ExpAB2` the fixed-step solve is kept where its error estimate, the
    fall check and finiteness trust it, and the rest is solved by its ``fallback``.
    """
    settings = model.default_settings if settings is None else settings
    samples = settings.integrate(model, params, z0, ts, torque, falls)
    ys = samples.ys
    units = jax.vmap(lambda t, z: model.unit_torques(t, z, params, torque))(ts, ys)
    states = jax.vmap(lambda z: model.full_state(z, params))(ys)
    return Solution(
        t=ts,
        state=states,
        unit_torque=units,
        internal_torque=units.sum(axis=-1),
        gravity_torque=jax.vmap(lambda z: gravity_torque(z, params))(states),
        fall_time=samples.fall_time,
        num_steps=samples.num_steps,
        result=samples.result,
        settings=settings,
    )


_solve_jit = eqx.filter_jit(solve)


def sample_times(duration: float | int, sample_rate: float | int = 100.0) -> Float[Array, " n"]:
    """Uniform sample times ``0, 1/sample_rate, ..., duration``."""
    n = int(round(duration * sample_rate)) + 1
    return jnp.linspace(0.0, duration, n)


MIN_SAMPLE_RATE_HZ = 2.0
"""Hz: coarser output sampling is refused.  Quiet sway and the thesis' sway mode lie below 1 Hz,
so a rate under 2 Hz (Nyquist) would alias the very motion it reports."""
BYTES_PER_SAMPLE = 3 * 8 * (18 + 8 + 2 + 1)
"""Memory an output sample takes while a solution is built: its 29 float64 values (states, unit,
internal and gravity torques), about three copies at the peak (solver output, full state,
torques)."""


def check_sampling(duration: float | int, sample_rate: float | int, trajectories: int = 1) -> int:
    """The number of output samples of ``duration`` s at ``sample_rate`` Hz, after refusing
    (``ValueError``) non-finite or non-positive values, rates under :data:`MIN_SAMPLE_RATE_HZ`,
    fewer than two samples, and output that ``trajectories`` solves held at once could not fit in
    memory (:class:`~stance_jax.memory.MemoryLimitError`)."""
    for name, value, unit in (("duration", duration, "s"), ("sample_rate", sample_rate, "Hz")):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r} {unit}; expected a positive finite number")
    if sample_rate < MIN_SAMPLE_RATE_HZ:
        raise ValueError(
            f"sample_rate = {sample_rate!r} Hz is coarser than the sway it would report; expected "
            f"at least {MIN_SAMPLE_RATE_HZ:g} Hz (quiet sway lies below 1 Hz)"
        )
    n = round(duration * sample_rate) + 1
    if n < 2:
        raise ValueError(
            f"duration = {duration!r} s at sample_rate = {sample_rate!r} Hz gives {n} sample; "
            "expected at least 2"
        )
    check_memory(
        f"{trajectories} x {n:.3g} output samples ({duration:g} s at {sample_rate:g} Hz)",
        float(trajectories) * n * BYTES_PER_SAMPLE,
    )
    return n


def simulate(
    params: Params,
    alpha0: float | int = 0.01,
    duration: float | int = 100.0,
    *,
    model: AbstractAnkleModel = FullModel(),
    sample_rate: float | int = 100.0,
    torque=ZeroTorque(),
    settings: AbstractIntegrator | None = None,
    falls: AbstractFallCriterion | None = DEFAULT_FALLS,
) -> Solution:
    """Simulate ``model`` from the thesis initial condition (tendon balance at ``alpha0``, at rest),
    stopping at a fall by ``falls`` (see :func:`solve`).

    Raises ``ValueError`` for a duration or sample rate :func:`check_sampling` refuses or a
    non-finite ``alpha0``, ``ParameterError`` for an impossible parameter set
    (:func:`~stance_jax.model.params.validate`), and :class:`SolverError` if the solve fails
    (at the step limit, with the likely cause the linearisation gives: :func:`step_limit_cause`).
    """
    check_request(params, alpha0, duration, sample_rate, falls)
    z0 = model.initial_state(alpha0, params)
    solution = _solve_jit(
        model,
        params,
        z0,
        sample_times(duration, sample_rate),
        torque,
        settings=settings,
        falls=falls,
    )
    return checked(solution, model, params)


def check_request(
    params: Params,
    alpha0: float | int,
    duration: float | int,
    sample_rate: float | int,
    falls: AbstractFallCriterion | None,
) -> None:
    """Refuse what :func:`simulate` cannot do before anything is compiled: an impossible parameter
    set (``ParameterError``), sampling :func:`check_sampling` refuses, a non-finite ``alpha0`` or a
    start that is already a fall (``ValueError``)."""
    if is_concrete(params):
        validate(params, source="simulate")
    check_sampling(duration, sample_rate)
    if not math.isfinite(float(alpha0)):
        raise ValueError(f"alpha0 = {alpha0!r} rad; expected a finite number")
    if is_concrete(params):
        check_standing(falls, float(alpha0), params)


def checked(solution: Solution, model: AbstractAnkleModel, params: Params) -> Solution:
    """``solution.check()``, naming the likely cause (:func:`step_limit_cause`) if the step limit
    was reached."""
    reached_limit = _verdict(solution)[2]
    return solution.check(step_limit_cause(model, params) if reached_limit else "")


def step_limit_cause(model: AbstractAnkleModel, params: Params) -> str:
    """Why a solve may have run out of steps, from the linearisation at the upright equilibrium:
    an unstable set (its sway grows until it falls or diverges) or undamped modes (a conservative
    model's fast tendon modes never decay, so the steps stay small); empty if neither."""
    growth = float(max_real_part(state_space(params, model=model, throw=False)))
    if not math.isfinite(growth):
        return "the parameter set has no upright equilibrium"
    if growth > STABILITY_MARGIN:
        return (
            f"the parameter set is unstable (largest eigenvalue real part {growth:.3g} 1/s): "
            "its sway grows, so raising max_steps only follows it further"
        )
    if growth > -STABILITY_MARGIN:
        return (
            f"the parameter set has undamped modes (largest eigenvalue real part {growth:.2g} "
            "1/s): its fast tendon modes never decay, so the steps stay small; raise max_steps"
        )
    return ""
