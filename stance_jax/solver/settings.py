"""How a model is integrated: a diffrax solver, tolerances, a step limit and an adjoint, as values.

The presets are measured choices (``docs/model.md``, ``docs/benchmarks.md``): :data:`DEFAULT`
(the exponential integrator ExpRK4, rtol 1e-7, atol 1e-10) follows CVODES at rtol 1e-12 to 4e-11 rad
over 100 s of thesis sway in about 2/3 of the time Rodas5 takes at the same tolerances (1.9e-10
rad); ``SolverSettings()`` itself (Rodas5 with the arrow-structured linear solve) is the choice for
reverse-mode gradients, ~7x a forward solve against ExpRK4's ~40x; :data:`QUASISTATIC` (Tsit5)
integrates the non-stiff quasi-static model.  Library code builds settings from diffrax solver
objects; :func:`solver_settings` is the by-name constructor of the command line (its names,
:data:`SOLVER_NAMES`, are also the ``name`` reported in JSON output).
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Float

from .exponential import ExpRK4
from .integrator import AbstractIntegrator, Samples
from .rosenbrock import ArrowSolve, LUSolve, Rodas4, Rodas5

FALL_TIME_TOLERANCE = 1e-9
"""s: how closely the root finder locates a fall inside the step where it happened."""


class SolverSettings(AbstractIntegrator):
    """A diffrax ``solver``, a ``stepsize_controller``, a step limit and an ``adjoint`` (all static
    under ``jit``).

    ``SolverSettings(rtol=..., atol=...)`` is shorthand for a ``diffrax.PIDController`` at those
    tolerances (the default, rtol 1e-7, atol 1e-10); pass ``stepsize_controller`` for any other
    diffrax controller instead (not both).  The solver defaults to Rodas5 (arrow linear solve), the
    cheaper method under ``jax.grad``; the models' own default, :data:`DEFAULT`, is ExpRK4.

    ``adjoint`` is how gradients go through the solve: ``None`` (the default) is exact reverse mode
    for ``jax.grad`` and ``jax.jacrev``, diffrax's ``RecursiveCheckpointAdjoint`` with one
    checkpoint per step; ``diffrax.ForwardMode()`` serves ``jax.jvp`` and ``jax.jacfwd`` (cheaper
    for a few parameters); any other diffrax adjoint is used as given.  One checkpoint per step,
    because with diffrax's default ~log(max_steps) the backward pass recomputes steps, XLA compiles
    that recomputation separately, and on this stiff system its round-off can accept a step the
    forward pass rejected, so the gradient belongs to another trajectory: measured over 20 s, 4-84 %
    off CVODES' forward sensitivities, against 1e-7 with a checkpoint per step
    (``docs/benchmarks.md``, ``tests/test_rosenbrock.py``).  ``dt0`` is the first step tried
    (``None``: the model's ``initial_step``).
    """

    solver: dfx.AbstractSolver = eqx.field(static=True)
    stepsize_controller: dfx.AbstractStepSizeController = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    adjoint: dfx.AbstractAdjoint | None = eqx.field(static=True)
    dt0: float | None = eqx.field(static=True)

    def __init__(
        self,
        solver: dfx.AbstractSolver = Rodas5(linear_solve=ArrowSolve()),
        rtol: float | None = None,
        atol: float | None = None,
        *,
        stepsize_controller: dfx.AbstractStepSizeController | None = None,
        max_steps: int = 100_000,
        adjoint: dfx.AbstractAdjoint | None = None,
        dt0: float | None = None,
    ):
        if stepsize_controller is None:
            stepsize_controller = dfx.PIDController(
                rtol=1e-7 if rtol is None else rtol, atol=1e-10 if atol is None else atol
            )
        elif rtol is not None or atol is not None:
            raise ValueError("give rtol/atol or a stepsize_controller, not both")
        self.solver = solver
        self.stepsize_controller = stepsize_controller
        self.max_steps = max_steps
        self.adjoint = adjoint
        self.dt0 = dt0

    @property
    def rtol(self) -> float | None:
        """The controller's relative tolerance (None for a controller without one)."""
        return getattr(self.stepsize_controller, "rtol", None)

    @property
    def atol(self) -> float | None:
        """The controller's absolute tolerance (None for a controller without one)."""
        return getattr(self.stepsize_controller, "atol", None)

    def adjoint_method(self) -> dfx.AbstractAdjoint:
        """The diffrax adjoint (see the class docstring)."""
        return (
            dfx.RecursiveCheckpointAdjoint(checkpoints=self.max_steps)
            if self.adjoint is None
            else self.adjoint
        )

    @property
    def name(self) -> str:
        """The solver's name on the command line and in JSON output (``"rodas5"``,
        ``"tsit5"``, ...)."""
        rtol, atol = self.rtol or 0.0, self.atol or 0.0
        return next(
            (name for name, make in _SOLVERS.items() if make(rtol, atol) == self.solver),
            type(self.solver).__name__,
        )

    def describe(self) -> dict:
        """``name``, ``rtol`` and ``atol``."""
        return {"name": self.name, "rtol": self.rtol, "atol": self.atol}

    def diffeqsolve(
        self, model, params, z0: Float[Array, " m"], ts: Float[Array, " n"], torque, falls
    ) -> dfx.Solution:
        """``diffrax.diffeqsolve`` of ``model.rhs`` from ``z0`` at ``ts[0]`` with these settings.

        ``ys`` and ``ts`` are pairs: the samples at ``ts`` and the state and time where the solve
        ended (``ts[-1]``, or the fall: with ``falls`` a terminating event at ``falls.margin = 0``,
        located by a Newton root finder to :data:`FALL_TIME_TOLERANCE`; ``result`` is then
        ``event_occurred`` and later samples are ``inf``).  Failures are reported, not raised.
        """
        event = (
            None
            if falls is None
            else dfx.Event(
                lambda t, y, args, **_: falls.margin(model.sway(y)[0], args[0]),
                root_finder=optx.Newton(rtol=FALL_TIME_TOLERANCE, atol=FALL_TIME_TOLERANCE),
            )
        )
        return dfx.diffeqsolve(
            dfx.ODETerm(lambda t, z, args: model.rhs(t, z, args[0], args[1])),
            self.solver,
            ts[0],
            ts[-1],
            model.initial_step if self.dt0 is None else self.dt0,
            z0,
            args=(params, torque),
            saveat=dfx.SaveAt(subs=(dfx.SubSaveAt(ts=ts), dfx.SubSaveAt(t1=True))),
            stepsize_controller=self.stepsize_controller,
            max_steps=self.max_steps,
            adjoint=self.adjoint_method(),
            event=event,
            throw=False,
        )

    def integrate(
        self, model, params, z0: Float[Array, " m"], ts: Float[Array, " n"], torque, falls
    ) -> Samples:
        """:meth:`diffeqsolve`'s samples, NaN after a fall
        (:meth:`AbstractIntegrator.integrate`)."""
        sol = self.diffeqsolve(model, params, z0, ts, torque, falls)
        fell = sol.result == dfx.RESULTS.event_occurred
        fall_time = jnp.where(fell, sol.ts[1][0], jnp.inf)
        ys = jnp.where((ts <= fall_time)[:, None], sol.ys[0], jnp.nan)
        return Samples(ys, fall_time, sol.stats["num_steps"], sol.result)


def _newton(rtol: float, atol: float) -> optx.Newton:
    return optx.Newton(rtol=rtol, atol=atol)


_SOLVERS = {
    "rodas5": lambda rtol, atol: Rodas5(linear_solve=ArrowSolve()),
    "rodas5-lu": lambda rtol, atol: Rodas5(linear_solve=LUSolve()),
    "rodas4": lambda rtol, atol: Rodas4(linear_solve=LUSolve()),
    "kvaerno5": lambda rtol, atol: dfx.Kvaerno5(root_finder=_newton(rtol, atol)),
    "kvaerno3": lambda rtol, atol: dfx.Kvaerno3(root_finder=_newton(rtol, atol)),
    "tsit5": lambda rtol, atol: dfx.Tsit5(),
    "exprk4": lambda rtol, atol: ExpRK4(),
}
"""Solver names and how each is built (the ESDIRKs' Newton iterations use the step tolerances)."""
SOLVER_NAMES = tuple(_SOLVERS)


def solver_settings(name: str, **options) -> SolverSettings:
    """The :class:`SolverSettings` of a named solver (``"rodas5"``, ``"rodas5-lu"``, ``"rodas4"``,
    ``"kvaerno5"``, ``"kvaerno3"``, ``"tsit5"``, ``"exprk4"``) with ``rtol``, ``atol``,
    ``max_steps``, ``adjoint``.

    The by-name constructor for the command line (and scripts); library code passes
    ``SolverSettings(solver, ...)`` a diffrax solver object."""
    if name not in _SOLVERS:
        raise ValueError(f"unknown solver {name!r}; expected one of {', '.join(SOLVER_NAMES)}")
    rtol, atol = options.get("rtol", DEFAULT.rtol), options.get("atol", DEFAULT.atol)
    return SolverSettings(_SOLVERS[name](rtol, atol), **options)


DEFAULT = SolverSettings(ExpRK4())
"""ExpRK4, rtol 1e-7, atol 1e-10: the full model's default (``docs/model.md``, "Solver choice")."""
FORWARD = SolverSettings(adjoint=dfx.ForwardMode())
"""Rodas5 at rtol 1e-7, atol 1e-10 for ``jax.jvp`` / ``jax.jacfwd`` through the solve."""
QUASISTATIC = SolverSettings(dfx.Tsit5(), rtol=1e-8, atol=1e-11)
"""Tsit5 at rtol 1e-8, atol 1e-11: the quasi-static model is not stiff."""
