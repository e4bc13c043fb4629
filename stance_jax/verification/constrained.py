"""The 18-coordinate constrained form (3.10)-(3.12), used to cross-check ``model/full.py``.

Coordinates (3.9): ``q = [alpha_l, x_l1, y_l1, ..., x_l4, y_l4, alpha_r, x_r1, y_r1, ...]``.
The reduction of section 3.4 is carried out numerically: ``p = (alpha_l, x_l, x_r, f(q))``,
``Q = (dp/dq)^-1`` by automatic differentiation, and M1, C1, G1, C2, G2 as printed below
(3.17); the Lagrange multipliers are (3.16) and the unit torques ``-d_i r_i s_i lambda_{r,i}``
are those of the Appendix D block ``F'lambda``.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model import geometry as geo
from ..model.params import ANGLE_SIGN, Params


def _blocks(table: Float[Array, "4 3"]) -> Float[Array, "8 8"]:
    """Block-diagonal [[a + b, -b], [-b, b + c]] per unit: K0 or C0 of (3.10)."""
    a, b, c = table[:, 0], table[:, 1], table[:, 2]
    block = jnp.stack([jnp.stack([a + b, -b], -1), jnp.stack([-b, b + c], -1)], -2)
    return jax.scipy.linalg.block_diag(*block)


class ConstrainedForm(eqx.Module):
    """M, C and the stiffness block of (3.10) for given parameters (constant matrices)."""

    M: Float[Array, "18 18"]
    C: Float[Array, "18 18"]
    K: Float[Array, "18 18"]

    def __init__(self, params: Params):
        t = params.tissue
        m0 = jnp.stack([t.mass[:, 0], t.mass[:, 1] + t.mass[:, 2]], -1).ravel()
        inertia = params.body.inertia[None]
        self.M = jnp.diag(jnp.concatenate([inertia, m0, inertia, m0]))
        zero = jnp.zeros((1, 1))
        self.C = jax.scipy.linalg.block_diag(zero, _blocks(t.damping), zero, _blocks(t.damping))
        self.K = jax.scipy.linalg.block_diag(zero, _blocks(t.stiffness), zero, _blocks(t.stiffness))


def gravity_vector(q: Float[Array, "18"], params: Params) -> Float[Array, "18"]:
    """G(q) of (3.10): elastic forces plus -g-bar sin(alpha_v) on each angle."""
    k = ConstrainedForm(params).K
    g = jnp.zeros(18).at[0].set(-params.body.gravity_coefficient * jnp.sin(q[0]))
    g = g.at[9].set(-params.body.gravity_coefficient * jnp.sin(q[9]))
    return k @ q + g


def constraints(q: Float[Array, "18"], params: Params) -> Float[Array, "9"]:
    """The reduced constraint vector f of (3.12): alpha_l - alpha_r, f_lr (4), f_r (4)."""
    g = params.geometry
    y0 = geo.natural_lengths(g)
    y_l, y_r = q[2:9:2], q[11:18:2]
    alpha_r = q[9]
    f_r = (
        (y_r + y0) ** 2 - g.d**2 - g.r**2 + 2 * g.d * g.r * jnp.cos(alpha_r + ANGLE_SIGN * g.alpha)
    )
    return jnp.concatenate([(q[0] - alpha_r)[None], y_l - y_r, f_r])


def coordinates(p1: Float[Array, "9"], params: Params) -> Float[Array, "18"]:
    """Inverse mapping q = p^-1(p) with p2 = 0 (Appendix B)."""
    alpha, x_l, x_r = p1[0], p1[1:5], p1[5:9]
    y = geo.elongations(alpha, params.geometry)
    leg_l = jnp.stack([x_l, y], -1).ravel()
    leg_r = jnp.stack([x_r, y], -1).ravel()
    return jnp.concatenate([alpha[None], leg_l, alpha[None], leg_r])


def _p_of_q(q, params):
    return jnp.concatenate([q[0:1], q[1:9:2], q[10:18:2], constraints(q, params)])


def transformation(p1: Float[Array, "9"], params: Params) -> Float[Array, "18 18"]:
    """Q = (dp/dq)^-1 at the configuration p1 (section 3.4)."""
    q = coordinates(p1, params)
    return jnp.linalg.inv(jax.jacfwd(_p_of_q)(q, params))


class Reduction(eqx.Module):
    """The reduced equations (3.15)-(3.16) at one state, built from the constrained form."""

    p_ddot: Float[Array, "9"]
    lam: Float[Array, "9"]
    q: Float[Array, "18"]
    q_dot: Float[Array, "18"]
    q_ddot: Float[Array, "18"]


def reduce(z: Float[Array, "18"], params: Params, torque: float = 0.0) -> Reduction:
    """Solve (3.15) for p'' and evaluate lambda by (3.16) at state ``z``.

    ``torque`` is a torque about the left ankle, added to the alpha_l entry of (3.10).
    """
    p1, p1_dot = z[:9], z[9:]
    form = ConstrainedForm(params)
    Q = transformation(p1, params)
    Q1, Q2 = Q[:, :9], Q[:, 9:]
    Q1_dot = jax.jvp(lambda p: transformation(p, params)[:, :9], (p1,), (p1_dot,))[1]
    q = coordinates(p1, params)
    G = gravity_vector(q, params) - jnp.zeros(18).at[0].set(torque)
    M, C = form.M, form.C
    M1 = Q1.T @ M @ Q1
    C1 = Q1.T @ (C @ Q1 + M @ Q1_dot)
    G1 = Q1.T @ G
    p_ddot = jnp.linalg.solve(M1, -(C1 @ p1_dot + G1))
    projector = jnp.eye(18) - M @ Q1 @ jnp.linalg.solve(M1, Q1.T)
    C2 = Q2.T @ projector @ M @ Q1_dot + Q2.T @ C @ Q1 - Q2.T @ M @ Q1 @ jnp.linalg.solve(M1, C1)
    G2 = Q2.T @ projector @ G
    return Reduction(
        p_ddot=p_ddot,
        lam=C2 @ p1_dot + G2,
        q=q,
        q_dot=Q1 @ p1_dot,
        q_ddot=Q1_dot @ p1_dot + Q1 @ p_ddot,
    )


def constraint_jacobian(q: Float[Array, "18"], params: Params) -> Float[Array, "9 18"]:
    """F = df/dq of (3.10)."""
    return jax.jacfwd(constraints)(q, params)


def unit_torques_from_multipliers(
    z: Float[Array, "18"], lam: Float[Array, "9"], params: Params
) -> Float[Array, "4"]:
    """Appendix D's ``zunits = -d_i r_i s_i lambda_{r,i}``: the torque of each unit per shank."""
    g = params.geometry
    s = jnp.sin(z[0] + ANGLE_SIGN * g.alpha)
    return -g.d * g.r * s * lam[5:9]
