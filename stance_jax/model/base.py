"""The interface every ankle model implements, and the sway-angle terms they share.

A model is a value (an ``equinox.Module``): what varies between models is the state and how the
units' tissue forces follow from it; the sway-angle equation of (3.15) — inertia, Coriolis,
gravity, ankle friction (5.1)-(5.3) and the input torque — is written once, in
:func:`sway_acceleration`, and used by both.  Parameters (:class:`~stance_jax.model.params.Params`)
and the input (:class:`~stance_jax.model.inputs.AbstractInput`: an external torque ``u(t)`` or a
stimulus that tilts the support surface or the visual scene) are arguments, so ``jit``, ``vmap``
and ``grad`` apply to them.  On a tilted surface the units follow the body-to-foot angle and
gravity the body-in-space angle (:func:`sway_acceleration`).

A controller plugs in at the input: the sway equation's input torque is the external torque plus
the model's :meth:`~AbstractAnkleModel.feedback_torque`, zero for the two ankle models; a closed
loop is a model that wraps another one, appends its controller's states and returns the
controller's torque there (``docs/architecture.md``).
"""

import abc

import equinox as eqx
import jax.numpy as jnp
from equinox import AbstractVar
from jaxtyping import Array, Float

from . import geometry as geo
from .inputs import AbstractInput, Surroundings, ZeroTorque
from .params import Params


def sway_acceleration(
    alpha: Float[Array, ""],
    alpha_dot: Float[Array, ""],
    params: Params,
    kin: geo.UnitKinematics,
    *,
    moving_mass: Float[Array, "4"],
    tissue_torque: Float[Array, ""],
    surroundings: Surroundings,
    feedback_torque: Float[Array, ""],
    friction: bool,
) -> Float[Array, ""]:
    """alpha'' of (3.15):
    ``M11 alpha'' = u + 2 g-bar sin(alpha) - tissue - Coriolis - friction + surface inertia``.

    ``moving_mass`` (4,) moves with each unit length in both legs, so
    ``M11 = 2 I-bar + 2 sum_i mu_i (dy_i/dalpha)^2``; ``tissue_torque`` is
    ``sum_{legs, units} (dy/dalpha) N`` of the units' forces N on their lengths; ``u`` is the
    surroundings' external torque plus ``feedback_torque``; with ``friction`` each shank adds
    ``k_f l cos(alpha - s) (alpha' - s')`` (5.1)-(5.2).  On a surface tilted by ``s(t)`` (the feet
    and the attachments rotate about the ankle axis) the units follow the body-to-foot angle
    ``alpha - s`` (``kin`` holds their kinematics there), gravity the body-in-space angle alpha:
    with ``y' = (dy/dalpha)(alpha' - s')`` Lagrange's equation gives the Coriolis term
    ``2 sum_i mu_i (dy_i/dalpha)(d^2 y_i/dalpha^2)(alpha' - s')^2`` and the surface inertia
    ``2 sum_i mu_i (dy_i/dalpha)^2 s''``; on a level surface these are (3.15)'s terms.
    """
    relative_rate = alpha_dot - surroundings.surface_rate
    inertia = 2 * params.body.inertia + 2 * jnp.sum(moving_mass * kin.arm**2)
    coriolis = 2 * jnp.sum(moving_mass * kin.arm * kin.slope) * relative_rate**2
    surface_inertia = 2 * jnp.sum(moving_mass * kin.arm**2) * surroundings.surface_acceleration
    generalised = (
        surroundings.torque
        + feedback_torque
        + 2 * params.body.gravity_coefficient * jnp.sin(alpha)
        - tissue_torque
        + surface_inertia
    )
    if friction:
        generalised = generalised - 2 * friction_torque(
            alpha - surroundings.surface, relative_rate, params
        )
    return (generalised - coriolis) / inertia


def friction_torque(
    alpha: Float[Array, ""], alpha_dot: Float[Array, ""], params: Params
) -> Float[Array, ""]:
    """Friction torque opposing the sway on each shank, tau_f = k_f l cos(alpha) alpha'
    (5.1)-(5.2)."""
    return params.friction.k_f * params.friction.lever * jnp.cos(alpha) * alpha_dot


class AbstractAnkleModel(eqx.Module):
    """An ankle model: its state, right-hand side and unit torques (both legs move alike).

    Implementations give the state layout (:meth:`sway`, :meth:`state_from_sway`,
    :meth:`full_state`), the units' forces on their lengths and the mass moving with each unit
    length (:meth:`unit_loads`) and the rates of their other states
    (:meth:`state_rate`), and the feedback torque (:meth:`feedback_torque`); the sway angle's
    equation is shared (:func:`sway_acceleration`).  The concrete models are final: this class's
    concrete methods are not overridden.
    """

    friction: AbstractVar[bool]
    """Ankle friction (5.1)-(5.3) on or off: a static field of the two ankle models, the plant's for
    a closed loop."""
    name: AbstractVar[str]
    """The model's name in reports and JSON (``"full"``, ``"quasistatic"``; a closed loop has its
    plant's)."""
    n_states: AbstractVar[int]
    """The length of the state vector."""
    initial_step: AbstractVar[float]
    """The first step the solver tries (s), unless the settings give ``dt0``."""

    @abc.abstractmethod
    def sway(self, z: Float[Array, " n"]) -> tuple[Float[Array, ""], Float[Array, ""]]:
        """``(alpha, alpha')`` of the state."""

    @abc.abstractmethod
    def state_from_sway(self, alpha, alpha_dot, params: Params) -> Float[Array, " n"]:
        """The state at sway angle ``alpha`` and rate ``alpha_dot`` with the tendons in static
        balance."""

    @abc.abstractmethod
    def full_state(self, z: Float[Array, " n"], params: Params) -> Float[Array, "18"]:
        """The 18-entry state of the full model (3.15) that this state stands for."""

    @abc.abstractmethod
    def unit_loads(
        self, z: Float[Array, " n"], params: Params, kin: geo.UnitKinematics
    ) -> tuple[Float[Array, "2 4"], Float[Array, "4"]]:
        """``(forces, moving_mass)``: the spring and damper force of each unit on its length
        coordinate y (tension positive) and the mass moving with each unit length (muscle plus
        ligament, and what the model folds in)."""

    @abc.abstractmethod
    def state_rate(
        self,
        z: Float[Array, " n"],
        params: Params,
        alpha_ddot: Float[Array, ""],
        kin: geo.UnitKinematics,
        surroundings: Surroundings,
    ) -> Float[Array, " n"]:
        """dz/dt given the sway acceleration, the units' kinematics and the surroundings."""

    @abc.abstractmethod
    def feedback_torque(
        self, z: Float[Array, " n"], surroundings: Surroundings
    ) -> Float[Array, ""]:
        """The feedback torque at state ``z`` in ``surroundings`` (N m, about both ankles), added to
        the input torque in (3.15): zero without a controller."""

    @property
    @abc.abstractmethod
    def default_settings(self):
        """The :class:`~stance_jax.solver.SolverSettings` this model is integrated with by
        default."""

    def initial_state(self, alpha0, params: Params) -> Float[Array, " n"]:
        """The thesis initial condition: alpha(0) = ``alpha0``, static tendon balance, at rest."""
        return self.state_from_sway(jnp.asarray(alpha0, dtype=jnp.float64), jnp.zeros(()), params)

    def kinematics(
        self, z: Float[Array, " n"], params: Params, surroundings: Surroundings
    ) -> geo.UnitKinematics:
        """The units' elongations, moment arms, their slopes and elongation rates at the state's
        body-to-foot angle ``alpha - s`` and rate ``alpha' - s'``."""
        alpha, alpha_dot = self.sway(z)
        return geo.kinematics(
            alpha - surroundings.surface,
            params.geometry,
            alpha_dot - surroundings.surface_rate,
        )

    def acceleration(
        self,
        z: Float[Array, " n"],
        params: Params,
        surroundings: Surroundings,
        kin: geo.UnitKinematics,
    ) -> Float[Array, ""]:
        """alpha'' in ``surroundings`` (external torque plus :meth:`feedback_torque`, surface tilt)
        with the units' kinematics ``kin``."""
        alpha, alpha_dot = self.sway(z)
        forces, moving_mass = self.unit_loads(z, params, kin)
        return sway_acceleration(
            alpha,
            alpha_dot,
            params,
            kin,
            moving_mass=moving_mass,
            tissue_torque=jnp.sum(kin.arm * forces),
            surroundings=surroundings,
            feedback_torque=self.feedback_torque(z, surroundings),
            friction=self.friction,
        )

    def rhs(
        self, t, z: Float[Array, " n"], params: Params, torque: AbstractInput = ZeroTorque()
    ) -> Float[Array, " n"]:
        """dz/dt under the input ``torque`` (an external torque or a stimulus of
        :mod:`stance_jax.stimulus`): the right-hand side the solvers integrate."""
        surroundings = torque.surroundings(t)
        kin = self.kinematics(z, params, surroundings)
        alpha_ddot = self.acceleration(z, params, surroundings, kin)
        return self.state_rate(z, params, alpha_ddot, kin, surroundings)

    def unit_torques(
        self, t, z: Float[Array, " n"], params: Params, torque: AbstractInput = ZeroTorque()
    ) -> Float[Array, "2 4"]:
        """Torque each unit applies to its shank about the ankle (N m, positive towards +alpha).

        The constraint force on a unit's length is its tissue force plus the inertia of the mass
        moving with it, ``(F' lambda)_y = N + mu y''``; its torque on the shank is
        ``-(dy/dalpha) (F' lambda)_y``, with ``y'' = (d^2 y/dalpha^2)(alpha' - s')^2 +
        (dy/dalpha)(alpha'' - s'')`` on a surface tilted by ``s``.
        """
        _, alpha_dot = self.sway(z)
        surroundings = torque.surroundings(t)
        kin = self.kinematics(z, params, surroundings)
        alpha_ddot = self.acceleration(z, params, surroundings, kin)
        relative_rate = alpha_dot - surroundings.surface_rate
        y_ddot = kin.slope * relative_rate**2 + kin.arm * (
            alpha_ddot - surroundings.surface_acceleration
        )
        forces, moving_mass = self.unit_loads(z, params, kin)
        return -kin.arm * (forces + moving_mass * y_ddot)


class Auto(eqx.Module):
    """The automatic model choice: the quasi-static model where it is checked to be good enough.

    Sweeps of at least ``min_points`` points use it after checking a few grid corners against the
    full model to ``tolerance`` rad; fits use it when the full model, simulated at the estimate,
    differs from it by at most ``residual_fraction`` of the residual standard deviation.
    """

    min_points: int = eqx.field(static=True, default=256)
    tolerance: float = eqx.field(static=True, default=1e-6)
    residual_fraction: float = eqx.field(static=True, default=0.1)
    friction: bool = eqx.field(static=True, default=False)
