"""Neural feedback as a value: delayed controllers and the closed loop around either ankle model.

The thesis writes the active torque as tau in (8.1) and leaves it to future work (sections 7.4,
8.3).  Here it is the delayed proportional-derivative-integral feedback on the sway angle of the
posture-control literature (Peterka 2002; Maurer & Peterka 2005):

    u(t) = -(K_p alpha(t - tau) + K_d alpha'(t - tau) + K_i int_0^t alpha),

a torque about both ankles together (N m), entering the sway equation through the same channel
as the input torque, so ``K_p`` compares with m g h = 2 g-bar (640 N m/rad for the thesis set) and
with the passive elastic stiffness.

The delay is a Pade approximation of order ``pade_order`` applied to the fed-back signal
``s = K_p alpha + K_d alpha'`` (a delay commutes with the gains):
``exp(-s tau) ~ N(s tau) / D(s tau)``, ``D(p) = sum_k c_k p^k``, ``N(p) = D(-p)``,
``c_k = (2n - k)! n! / ((2n)! k! (n - k)!)``, realised in controllable canonical form after the
frequency scaling ``p = beta q`` with ``beta = (c_0 / c_n)^(1/n)`` (so the companion entries stay
of order one).  The same finite-dimensional closed loop is integrated by diffrax, linearised by
``jax.jacfwd`` and used by the likelihood, so all three agree by construction; the error against
the exact delay is measured in ``tests/test_control.py`` and ``docs/model.md``.

:class:`ClosedLoop` wraps any :class:`~stance_jax.model.base.AbstractAnkleModel`: its state is
the plant's followed by the controller's, and its feedback torque is the controller's.  ``solve``,
``simulate`` and ``state_space`` take a closed loop as they take a model; sweeps do not (they
take ``Auto()``, ``FullModel()`` or ``QuasiStaticModel()``).  :class:`Passive` is the library's
one spelling of "no feedback"; :data:`DEFAULT_PD` holds the default gains and delay.
"""

import abc
import dataclasses
import math
from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from equinox import AbstractClassVar
from jaxtyping import Array, ArrayLike, Float

from ..solver.exponential import ExpRK4
from ..solver.rosenbrock import ArrowSolve, LUSolve, Rodas5
from . import geometry as geo
from .base import AbstractAnkleModel
from .inputs import Surroundings
from .params import Params


def _concrete(value) -> bool:
    """Whether ``value`` is a concrete number (not a tracer under jit/vmap/grad) to check."""
    return isinstance(value, (int, float, np.number, np.ndarray))


def pade_coefficients(order: int) -> list[float]:
    """``c_0 .. c_n`` of the diagonal Pade approximant of ``exp(-p)`` (``D(p) = sum c_k p^k``)."""
    n = order
    return [
        math.factorial(2 * n - k)
        * math.factorial(n)
        / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k))
        for k in range(n + 1)
    ]


def pade_realisation(delay: Float[ArrayLike, ""], order: int):
    """``(A, B, C, D)`` of the order-``order`` Pade approximation of ``exp(-s delay)``:
    ``x' = A x + B s``, delayed signal ``~ C x + D s`` (module docstring; differentiable in
    ``delay``)."""
    c = pade_coefficients(order)
    beta = (c[0] / c[-1]) ** (1.0 / order)
    a = [c[k] * beta**k / (c[-1] * beta**order) for k in range(order)]  # monic denominator in q
    sign = (-1.0) ** order
    companion = jnp.diag(jnp.ones(order - 1), 1).at[-1, :].set(-jnp.asarray(a))
    B = jnp.zeros((order, 1)).at[-1, 0].set(1.0)
    C = jnp.asarray([[((-1.0) ** k - sign) * a[k] for k in range(order)]])
    scale = beta / jnp.asarray(delay, dtype=jnp.float64)
    return companion * scale, B * scale, C, jnp.asarray([[sign]])


class AbstractController(eqx.Module):
    """Feedback from the sensed orientation ``(theta, theta')`` (:meth:`sensed`) to a torque about
    both ankles, with internal states."""

    name: AbstractClassVar[str]
    """The controller's name in reports and JSON."""

    @property
    @abc.abstractmethod
    def n_states(self) -> int:
        """How many states the controller adds to the plant's."""

    @abc.abstractmethod
    def sensed(
        self, alpha, alpha_dot, surroundings: Surroundings
    ) -> tuple[Float[Array, ""], Float[Array, ""]]:
        """The orientation angle and rate the controller acts on, from the body-in-space sway
        ``(alpha, alpha')`` and the surface's and the visual scene's tilts."""

    @abc.abstractmethod
    def steady_state(self, theta, theta_dot) -> Float[Array, " c"]:
        """The controller state after a long hold at ``(theta, theta')`` (a release's
        history)."""

    @abc.abstractmethod
    def torque(self, x: Float[Array, " c"], theta, theta_dot) -> Float[Array, ""]:
        """The control torque u (N m, total about both ankles) at the sensed ``(theta, theta')``."""

    @abc.abstractmethod
    def state_rate(self, x: Float[Array, " c"], theta, theta_dot) -> Float[Array, " c"]:
        """dx/dt of the controller's states at the sensed ``(theta, theta')``."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """The controller and its parameters in SI units, for reports and JSON."""


@final
class Passive(AbstractController):
    """No neural feedback: the passive model (the default)."""

    name: ClassVar[str] = "passive"

    @property
    def n_states(self) -> int:
        return 0

    def sensed(self, alpha, alpha_dot, surroundings: Surroundings):
        return alpha, alpha_dot

    def steady_state(self, alpha, alpha_dot):
        return jnp.zeros(0)

    def torque(self, x, alpha, alpha_dot):
        return jnp.zeros(())

    def state_rate(self, x, alpha, alpha_dot):
        return jnp.zeros(0)

    def describe(self) -> dict:
        return {"name": self.name}


@final
class DelayedPD(AbstractController):
    """``u = -(K_p theta(t - tau) + K_d theta'(t - tau) + K_i int theta)`` with a Pade delay
    (module docstring), on the sensed orientation ``theta`` of Peterka's independent-channel model.

    ``stiffness`` K_p (N m/rad), ``damping`` K_d (N m s/rad), ``delay`` tau (s), ``integral`` K_i
    (N m/(rad s)) or None for none; states: the ``pade_order`` delay states, then ``int theta``
    when there is an integral term (without one, no integrator state: it would add an eigenvalue
    at 0).  ``proprioceptive_weight`` W_P and ``visual_weight`` W_V weigh the body-to-surface and
    body-to-visual-scene angles, the vestibular body-in-space angle takes ``W_G = 1 - W_P - W_V``:
    ``theta = W_G alpha + W_P (alpha - s) + W_V (alpha - v) = alpha - W_P s - W_V v`` (Peterka
    2002, J Neurophysiol 88:1097).  On a level surface before a still scene theta is the sway
    angle whatever the weights.
    """

    stiffness: Float[ArrayLike, ""]
    damping: Float[ArrayLike, ""]
    delay: Float[ArrayLike, ""]
    integral: Float[ArrayLike, ""] | None = None
    proprioceptive_weight: Float[ArrayLike, ""] = 0.0
    visual_weight: Float[ArrayLike, ""] = 0.0
    pade_order: int = eqx.field(static=True, default=4)
    name: ClassVar[str] = "pd"

    def __check_init__(self):
        if not isinstance(self.pade_order, int) or self.pade_order < 1:
            raise ValueError(f"pade_order = {self.pade_order!r}; expected a positive integer")
        # Only concrete Python/NumPy numbers are checked: under jit/vmap/grad the values are
        # tracers.
        for field, value in (
            ("stiffness", self.stiffness),
            ("damping", self.damping),
            ("delay", self.delay),
            ("integral", self.integral),
            ("proprioceptive_weight", self.proprioceptive_weight),
            ("visual_weight", self.visual_weight),
        ):
            if _concrete(value) and not np.all(np.isfinite(value)):
                raise ValueError(f"{field} = {value!r}; expected a finite number (SI units)")
        if _concrete(self.delay) and not np.all(np.asarray(self.delay) > 0):
            raise ValueError(
                f"delay = {self.delay!r} s; expected a positive delay "
                "(the Pade realisation divides by it)"
            )
        weights = (self.proprioceptive_weight, self.visual_weight)
        for field, value in zip(("proprioceptive_weight", "visual_weight"), weights):
            if _concrete(value) and not np.all((0 <= np.asarray(value)) & (value <= 1)):
                raise ValueError(f"{field} = {value!r}; expected a sensory weight in [0, 1]")
        if all(map(_concrete, weights)) and not np.all(np.add(*weights) <= 1):
            raise ValueError(
                f"proprioceptive_weight + visual_weight = {np.add(*weights)!r}; expected at most 1 "
                "(the vestibular weight is 1 minus their sum)"
            )

    @property
    def n_states(self) -> int:
        return self.pade_order + (self.integral is not None)

    def sensed(self, alpha, alpha_dot, surroundings: Surroundings):
        return (
            alpha
            - self.proprioceptive_weight * surroundings.surface
            - self.visual_weight * surroundings.visual,
            alpha_dot
            - self.proprioceptive_weight * surroundings.surface_rate
            - self.visual_weight * surroundings.visual_rate,
        )

    def _signal(self, alpha, alpha_dot):
        return self.stiffness * alpha + self.damping * alpha_dot

    def steady_state(self, alpha, alpha_dot):
        A, B, _, _ = pade_realisation(self.delay, self.pade_order)
        held = -jnp.linalg.solve(A, B[:, 0] * self._signal(alpha, alpha_dot))
        return held if self.integral is None else jnp.concatenate([held, jnp.zeros(1)])

    def torque(self, x, alpha, alpha_dot):
        _, _, C, D = pade_realisation(self.delay, self.pade_order)
        delayed = (C @ x[: self.pade_order])[0] + D[0, 0] * self._signal(alpha, alpha_dot)
        return -delayed if self.integral is None else -(delayed + self.integral * x[-1])

    def state_rate(self, x, alpha, alpha_dot):
        A, B, _, _ = pade_realisation(self.delay, self.pade_order)
        rate = A @ x[: self.pade_order] + B[:, 0] * self._signal(alpha, alpha_dot)
        return rate if self.integral is None else jnp.concatenate([rate, jnp.reshape(alpha, (1,))])

    def describe(self) -> dict:
        return {
            "name": self.name,
            "control_stiffness_Nm_per_rad": float(self.stiffness),
            "control_damping_Nms_per_rad": float(self.damping),
            "control_delay_s": float(self.delay),
            "control_integral_Nm_per_rad_s": None
            if self.integral is None
            else float(self.integral),
            "proprioceptive_weight": float(self.proprioceptive_weight),
            "visual_weight": float(self.visual_weight),
            "pade_order": self.pade_order,
        }


DEFAULT_PD = DelayedPD(stiffness=640.0, damping=250.0, delay=0.15)
"""The default delayed PD controller: K_p = 640 N m/rad (m g h = 2 g-bar of the thesis set),
K_d = 250 N m s/rad and tau = 0.15 s (within the delays of Peterka 2002), no integral term, Pade
order 4.  The command line's ``--controller pd`` fills the options not given from it."""


def closed_loop_solver(solver):
    """The solver a closed loop uses for a plant integrated by ``solver``: Rodas5 with dense LU
    where the plant uses the arrow solve (the controller's states couple to alpha and its rate,
    which breaks the arrow structure) or ExpRK4 (under noise forcing and ``DelayedPD`` Rodas5 takes
    fewer steps for the same error: ``docs/model.md``, "Solver choice")."""
    if isinstance(getattr(solver, "linear_solve", None), ArrowSolve):
        return dataclasses.replace(solver, linear_solve=LUSolve())
    if isinstance(solver, ExpRK4):
        return Rodas5(linear_solve=LUSolve())
    return solver


@final
class ClosedLoop(AbstractAnkleModel):
    """An ankle model under feedback: state ``[plant state, controller state]``.

    ``ClosedLoop(plant, Passive())`` has the plant's dynamics; its state rate is the plant's.
    """

    plant: AbstractAnkleModel
    controller: AbstractController

    @property
    def friction(self) -> bool:
        return self.plant.friction

    @property
    def name(self) -> str:
        return self.plant.name

    @property
    def n_states(self) -> int:
        return self.plant.n_states + self.controller.n_states

    @property
    def initial_step(self) -> float:
        return self.plant.initial_step

    @property
    def default_settings(self):
        """The plant's settings with the solver :func:`closed_loop_solver` of the plant's."""
        settings = self.plant.default_settings
        return dataclasses.replace(settings, solver=closed_loop_solver(settings.solver))

    def _split(self, z):
        return z[: self.plant.n_states], z[self.plant.n_states :]

    def sway(self, z):
        return self.plant.sway(self._split(z)[0])

    def state_from_sway(self, alpha, alpha_dot, params: Params):
        return jnp.concatenate(
            [
                self.plant.state_from_sway(alpha, alpha_dot, params),
                self.controller.steady_state(alpha, alpha_dot),
            ]
        )

    def full_state(self, z, params: Params):
        return self.plant.full_state(self._split(z)[0], params)

    def unit_loads(self, z, params: Params, kin: geo.UnitKinematics):
        return self.plant.unit_loads(self._split(z)[0], params, kin)

    def feedback_torque(self, z, surroundings: Surroundings) -> Float[Array, ""]:
        """The plant's feedback torque plus the controller's torque u at state ``z`` (N m, about
        both ankles), the controller acting on its sensed orientation."""
        plant, controller = self._split(z)
        sensed = self.controller.sensed(*self.plant.sway(plant), surroundings)
        return self.plant.feedback_torque(plant, surroundings) + self.controller.torque(
            controller, *sensed
        )

    def state_rate(
        self, z, params: Params, alpha_ddot, kin: geo.UnitKinematics, surroundings: Surroundings
    ):
        plant, controller = self._split(z)
        sensed = self.controller.sensed(*self.plant.sway(plant), surroundings)
        return jnp.concatenate(
            [
                self.plant.state_rate(plant, params, alpha_ddot, kin, surroundings),
                self.controller.state_rate(controller, *sensed),
            ]
        )
