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
``x = (k_b / K_ab) y + ((c_b K_ab - k_b C_ab) / K_ab^2) y'``, so a :class:`~stance_jax.simulate.Solution`
with the full 18-entry state can be returned.  Error and speed against the full model:
``docs/benchmarks.md``.  It is used where that error is below the data's noise, always checked
against the full model and saying so in the output: trajectory fits (``fit.fit_trace(model=...)``,
``docs/fitting.md``) and sweeps of >= 256 points (``stance_jax.sweep.sweep(model=...)``,
``docs/sweeps.md``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import full as dyn
from . import geometry as geo
from .inputs import ZeroTorque
from .params import Params
from ..simulate import Solution, SolverSettings, integrate

N_STATES = 2
DEFAULT_SETTINGS = SolverSettings(method="tsit5", rtol=1e-8, atol=1e-11)
"""The reduced model is not stiff: an explicit solver is the right tool."""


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


def _moving_mass(params: Params, impedance: UnitImpedance) -> Float[Array, "4"]:
    """Mass moving with the unit length: muscle + ligament (3.15) plus the impedance term M."""
    return params.tissue.mass[:, 1] + params.tissue.mass[:, 2] + impedance.mass


def _forces(alpha, alpha_dot, params: Params, impedance: UnitImpedance):
    g = params.geometry
    arm = geo.moment_arms(alpha, g)
    force = impedance.stiffness * geo.elongations(alpha, g) + impedance.damping * arm * alpha_dot
    return arm, force


def acceleration(t, w: Float[Array, "2"], params: Params, torque=ZeroTorque(), friction: bool = False):
    """alpha'' of the quasi-static model (both legs alike, external torque about the left ankle)."""
    alpha, alpha_dot = w[0], w[1]
    impedance = unit_impedance(params)
    arm, force = _forces(alpha, alpha_dot, params, impedance)
    slope = geo.moment_arm_slopes(alpha, params.geometry)
    mu = _moving_mass(params, impedance)
    inertia = 2 * params.body.inertia + 2 * jnp.sum(mu * arm**2)
    coriolis = 2 * jnp.sum(mu * arm * slope) * alpha_dot**2
    generalised = torque(t) + 2 * params.body.gravity_coefficient * jnp.sin(alpha) - 2 * jnp.sum(arm * force)
    if friction:
        generalised = generalised - 2 * params.friction.k_f * params.friction.lever * jnp.cos(alpha) * alpha_dot
    return (generalised - coriolis) / inertia


def rhs(t, w: Float[Array, "2"], params: Params, torque=ZeroTorque(), friction: bool = False) -> Float[Array, "2"]:
    """d/dt of ``w = (alpha, alpha')``."""
    return jnp.stack([w[1], acceleration(t, w, params, torque, friction)])


def full_state(w: Float[Array, "2"], params: Params) -> Float[Array, "18"]:
    """The 18-entry state of :mod:`stance_jax.model.full` with x, x' from the low-frequency expansion."""
    alpha, alpha_dot = w[0], w[1]
    k, c = params.tissue.stiffness, params.tissue.damping
    kab, cab = k[:, 0] + k[:, 1], c[:, 0] + c[:, 1]
    g = params.geometry
    y = geo.elongations(alpha, g)
    y_dot = geo.moment_arms(alpha, g) * alpha_dot
    x = k[:, 1] / kab * y + (c[:, 1] * kab - k[:, 1] * cab) / kab**2 * y_dot
    x_dot = k[:, 1] / kab * y_dot
    return dyn.join_state(alpha, jnp.broadcast_to(x, (2, 4)), alpha_dot, jnp.broadcast_to(x_dot, (2, 4)))


def unit_torques(t, w: Float[Array, "2"], params: Params, torque=ZeroTorque(), friction: bool = False):
    """Torque of each unit on each shank (N m, positive towards +alpha), (2, 4), as in the full model."""
    impedance = unit_impedance(params)
    alpha, alpha_dot = w[0], w[1]
    arm, force = _forces(alpha, alpha_dot, params, impedance)
    alpha_ddot = acceleration(t, w, params, torque, friction)
    y_ddot = geo.moment_arm_slopes(alpha, params.geometry) * alpha_dot**2 + arm * alpha_ddot
    per_unit = -arm * (force + _moving_mass(params, impedance) * y_ddot)
    return jnp.broadcast_to(per_unit, (2, 4))


def solve(params: Params, alpha0, ts: Float[Array, "n"], torque=ZeroTorque(), *, friction: bool = False,
          settings: SolverSettings = DEFAULT_SETTINGS) -> Solution:
    """Integrate the quasi-static model from rest at ``alpha0``; pure (jit/vmap/grad), like
    :func:`stance_jax.simulate.solve`, and returns the same :class:`Solution` (full-state layout)."""
    w0 = jnp.stack([jnp.asarray(alpha0, dtype=jnp.float64), jnp.asarray(0.0)])
    sol = integrate(lambda t, w, args: rhs(t, w, args[0], args[1], friction), w0, ts,
                    (params, torque), settings, dt0=1e-3)
    ws = sol.ys
    units = jax.vmap(lambda t, w: unit_torques(t, w, params, torque, friction))(ts, ws)
    return Solution(
        t=ts, state=jax.vmap(lambda w: full_state(w, params))(ws), unit_torque=units,
        internal_torque=units.sum(axis=-1),
        gravity_torque=params.body.gravity_coefficient * jnp.sin(ws[:, 0]),
        num_steps=sol.stats["num_steps"], result=sol.result, settings=settings,
    )


def jacobian(params: Params, alpha_eq: float = 0.0) -> Float[Array, "2 2"]:
    """State matrix of the quasi-static model at rest at ``alpha_eq`` (``jax.jacfwd`` of :func:`rhs`)."""
    w = jnp.stack([jnp.asarray(alpha_eq, dtype=jnp.float64), jnp.asarray(0.0)])
    return jax.jacfwd(lambda w: rhs(0.0, w, params))(w)
