"""The quasi-static tendon model: a non-stiff 2-state model of the sway angle alone.

In the full model (3.15) each tendon coordinate obeys
``m_a x'' + (c_a + c_b) x' + (k_a + k_b) x = c_b y' + k_b y`` with modes at 550-4700 rad/s,
far above the sway (6.5 rad/s).  Dropping the tendon inertia, x follows its static balance
``(c_a + c_b) x' + (k_a + k_b) x = c_b y' + k_b y``; because of the dampers this is still a
first-order filter of y, so eliminating x exactly is not algebraic.  The unit then acts on its
length y through the impedance (Laplace variable s, ``K_ab = k_a + k_b``, ``C_ab = c_a + c_b``)

    N(s) / Y(s) = (k_b + k_c) + (c_b + c_c) s - (k_b + c_b s)^2 / (K_ab + C_ab s + m_a s^2),

and for |s| far below the tendon corner ``K_ab / C_ab`` (~1,900 rad/s) its expansion
``N ~ K y + C y' + M y''`` keeps the fast modes' contribution to stiffness, damping and inertia:

* ``K = k_a k_b / (k_a + k_b) + k_c`` (tendon in series with muscle, ligament in parallel),
* ``C = (c_a k_b^2 + c_b k_a^2) / (k_a + k_b)^2 + c_c``,
* ``M = -[c_b^2 - 2 k_b c_b C_ab / K_ab + k_b^2 (C_ab^2 / K_ab - m_a) / K_ab] / K_ab``
  (tiny: ~1e-4 of the body inertia at thesis values; kept because it is free).

K is exact for static balance with the nonlinear geometry, so equilibria and the static
stiffness are those of the full model; the neglected terms are O((s C_ab / K_ab)^3), which at
the sway frequency is ~1e-8.  The muscle and ligament masses move with y as in (3.15).  The
tendon coordinates are reconstructed from the same expansion,
``x = (k_b / K_ab) y + ((c_b K_ab - k_b C_ab) / K_ab^2) y'``, so a
:class:`~stance_jax.simulate.Solution` with the full 18-entry state can be returned.  The sway-angle
equation is the full model's (:func:`~stance_jax.model.base.sway_acceleration`).  Error and speed
against the full model: ``docs/benchmarks.md``.  It is used where that error is below the data's
noise, always checked against the full model and saying so in the output: trajectory fits and sweeps
of >= 256 points choose it through :class:`~stance_jax.model.base.Auto` (``docs/fitting.md``,
``docs/sweeps.md``).
"""

from __future__ import annotations

from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..solver.settings import QUASISTATIC
from . import full
from . import geometry as geo
from .base import AbstractAnkleModel
from .inputs import Surroundings
from .params import Params

N_STATES = 2


class UnitImpedance(eqx.Module):
    """Low-frequency impedance ``N = K y + C y' + M y''`` of each unit (N/m, N s/m, kg), (4,)."""

    stiffness: Float[Array, "4"]
    damping: Float[Array, "4"]
    mass: Float[Array, "4"]


def unit_impedance(params: Params) -> UnitImpedance:
    """K, C and M of the module docstring for every unit."""
    k, c, m = params.tissue.stiffness, params.tissue.damping, params.tissue.mass
    ka, kb, kc = k[:, 0], k[:, 1], k[:, 2]
    ca, cb, cc = c[:, 0], c[:, 1], c[:, 2]
    kab, cab = ka + kb, ca + cb
    stiffness = ka * kb / kab + kc
    damping = (ca * kb**2 + cb * ka**2) / kab**2 + cc
    mass = -(cb**2 - 2 * kb * cb * cab / kab + kb**2 * (cab**2 / kab - m[:, 0]) / kab) / kab
    return UnitImpedance(stiffness, damping, mass)


@final
class QuasiStaticModel(AbstractAnkleModel):
    """The quasi-static tendon model: 2 states ``w = (alpha, alpha')``, not stiff."""

    friction: bool = eqx.field(static=True, default=False)
    name: ClassVar[str] = "quasistatic"
    n_states: ClassVar[int] = N_STATES
    initial_step: ClassVar[float] = 1e-3

    def sway(self, w):
        return w[0], w[1]

    def state_from_sway(self, alpha, alpha_dot, params: Params) -> Float[Array, "2"]:
        return jnp.stack(
            [jnp.asarray(alpha, dtype=jnp.float64), jnp.asarray(alpha_dot, dtype=jnp.float64)]
        )

    def full_state(self, w, params: Params) -> Float[Array, "18"]:
        """The 18-entry state with x, x' from the low-frequency expansion (module docstring)."""
        alpha, alpha_dot = w[0], w[1]
        k, c = params.tissue.stiffness, params.tissue.damping
        kab, cab = k[:, 0] + k[:, 1], c[:, 0] + c[:, 1]
        g = params.geometry
        y = geo.elongations(alpha, g)
        y_dot = geo.moment_arms(alpha, g) * alpha_dot
        x = k[:, 1] / kab * y + (c[:, 1] * kab - k[:, 1] * cab) / kab**2 * y_dot
        x_dot = k[:, 1] / kab * y_dot
        return full.join_state(
            alpha, jnp.broadcast_to(x, (2, 4)), alpha_dot, jnp.broadcast_to(x_dot, (2, 4))
        )

    def unit_loads(self, w, params: Params, kin: geo.UnitKinematics):
        """``N = K y + C y'`` of each unit (both legs alike) and muscle + ligament (3.15) plus the
        impedance term M."""
        impedance = unit_impedance(params)
        force = impedance.stiffness * kin.elongation + impedance.damping * kin.rate
        mass = params.tissue.mass[:, 1] + params.tissue.mass[:, 2] + impedance.mass
        return jnp.broadcast_to(force, (2, 4)), mass

    def state_rate(
        self, w, params: Params, alpha_ddot, kin: geo.UnitKinematics, surroundings: Surroundings
    ) -> Float[Array, "2"]:
        return jnp.stack([w[1], alpha_ddot])

    def feedback_torque(self, z, surroundings: Surroundings) -> Float[Array, ""]:
        """Zero: no controller."""
        return jnp.zeros(())

    @property
    def default_settings(self):
        """Tsit5: the reduced model is not stiff, an explicit solver is the right tool."""
        return QUASISTATIC
