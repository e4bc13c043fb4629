"""Linearisation of the simulated right-hand side with ``jax.jacfwd`` (section 3.5).

The input is a disturbance torque u about the left ankle and the output the left ankle
angle, as in (3.18)-(3.19); A and B are Jacobians of :func:`stance_jax.dynamics.rhs` itself.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import dynamics as dyn
from .equilibrium import equilibrium
from .inputs import ConstantTorque
from .params import Params


class StateSpace(eqx.Module):
    """``dz = A z + B u``, ``y = C z + D u`` about an equilibrium ``z_eq`` (names as python-control)."""

    A: Float[Array, "18 18"]
    B: Float[Array, "18 1"]
    C: Float[Array, "1 18"]
    D: Float[Array, "1 1"]
    z_eq: Float[Array, "18"]


def state_space(params: Params, z_eq: Float[Array, "18"] | None = None, *, friction: bool = False) -> StateSpace:
    """Jacobians of the right-hand side at ``z_eq`` (default: the static equilibrium)."""
    if z_eq is None:
        z_eq = equilibrium(params)

    def f(z, u):
        return dyn.rhs(0.0, z, params, ConstantTorque(u), friction)

    u0 = jnp.asarray(0.0)
    A = jax.jacfwd(f, argnums=0)(z_eq, u0)
    B = jax.jacfwd(f, argnums=1)(z_eq, u0)[:, None]
    C = jnp.zeros((1, dyn.N_STATES)).at[0, 0].set(1.0)
    return StateSpace(A=A, B=B, C=C, D=jnp.zeros((1, 1)), z_eq=z_eq)
