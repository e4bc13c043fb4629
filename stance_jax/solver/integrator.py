"""The integrator interface: how :func:`stance_jax.simulate.solve` turns a model, its parameters and
an initial state into samples at given times.

An integrator is a value (an ``equinox.Module``, static under ``jit``) that subclasses
:class:`AbstractIntegrator` and is final: the adaptive diffrax solve
(:class:`~stance_jax.solver.SolverSettings`) and the fixed-step exponential Adams solve with its
adaptive fallback (:class:`~stance_jax.solver.ExpAB2`).  ``solve`` only calls
:meth:`AbstractIntegrator.integrate` and builds the torques and the full state from its
:class:`Samples`; reports read :attr:`~AbstractIntegrator.name`,
:attr:`~AbstractIntegrator.max_steps` and :meth:`~AbstractIntegrator.describe`.
"""

import abc
from typing import TYPE_CHECKING

import diffrax as dfx
import equinox as eqx
from jaxtyping import Array, Float, Int

if TYPE_CHECKING:
    from ..model.base import AbstractAnkleModel
    from ..model.falls import AbstractFallCriterion
    from ..model.params import Params


class Samples(eqx.Module):
    """A solve sampled at ``ts``, in the model's own state layout.

    ``ys`` are the states at the sample times, NaN after a fall; ``fall_time`` is when the body fell
    (s; ``inf`` if it did not); ``num_steps`` the steps taken; ``result`` a ``diffrax.RESULTS``:
    ``successful``, ``event_occurred`` (a fall) or the failure.
    """

    ys: Float[Array, "n m"]
    fall_time: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: dfx.RESULTS


class AbstractIntegrator(eqx.Module):
    """How a model is integrated: a subclass's fields are its settings, :meth:`integrate` the solve.

    ``name`` (its name on the command line and in JSON output) and :meth:`describe` say which
    integrator produced a solution; ``max_steps`` is the step limit a failure message names.
    """

    # Not under ``from __future__ import annotations``: equinox reads these annotations as types.
    name: eqx.AbstractVar[str]
    max_steps: eqx.AbstractVar[int]

    @abc.abstractmethod
    def describe(self) -> dict:
        """The settings as JSON values, ``name`` among them."""

    @abc.abstractmethod
    def integrate(
        self,
        model: "AbstractAnkleModel",
        params: "Params",
        z0: Float[Array, " m"],
        ts: Float[Array, " n"],
        torque,
        falls: "AbstractFallCriterion | None",
    ) -> Samples:
        """Integrate ``model.rhs(t, z, params, torque)`` from ``z0`` at ``ts[0]``, sampled at ``ts``

        Args:
            model: the ankle model (its ``rhs``, ``sway`` and ``initial_step``).
            params: its parameters.
            z0: the initial state, in the model's layout.
            ts: increasing sample times (s).
            torque: the input torque, ``torque(t)`` (N m).
            falls: the fall criterion that ends the solve (``None``: never).

        Returns:
            The :class:`Samples`; failures are reported in ``result``, not raised (pure and
            traceable: ``jit``, ``vmap`` and ``grad`` apply).
        """
