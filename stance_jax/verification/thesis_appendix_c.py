"""The thesis' hand linearisation (Appendix C), rebuilt literally from the Appendix D code.

This module exists to settle a discrepancy, not to be used for analysis: use
:func:`stance_jax.analysis.linear.state_space` (``jax.jacfwd`` of the simulated right-hand side).

The Appendix D script ("Linearisation and model reduction of original system") builds, at
``lalpha0 = 0`` and in the 18 constrained coordinates
``q = [alpha_l, x_l1, y_l1, ..., x_l4, y_l4, alpha_r, x_r1, y_r1, ...]``,

* ``M = blkdiag(Ia, Mo, Ia, Mo)``, ``C = blkdiag(0, Co, 0, Co)``, ``Ko = blkdiag(K1..K4)``;
* ``Q1`` (18 x 9), the velocity map dq = Q1 dp with the moment arms
  ``id * e = d_i r_i sin(0 -+ alpha_i) / ybr_i``, where ``ybr_i`` are the unit lengths the
  global script computed at its ``alpha = 0.01`` (not at zero);
* ``lyr_i = d_i r_i sin(alpha_i) / yro_i`` and the maps ``QL``, ``QR`` (8 x 9) of p to the
  (x, y) of each leg, used in ``GG = [0; Ko QL; 0; Ko QR]``;
* ``Gg`` (18 x 9) with ``+gg`` in rows 1 and 10 of column 1;
* ``Mb = Q1' M Q1``, ``Cb = Q1' C Q1``, ``Gb = Q1' (GG + Gg)``, and
  ``A = [0 I; -Mb^-1 Gb, -Mb^-1 Cb]``, ``B = [0; Mb^-1 b]``, ``CC = [b' 0]``.

Two entries differ from the linearisation of the model the thesis simulates (3.15):

1. ``Gg`` carries ``+gg``; the potential ``2 gg cos(alpha)`` gives ``-gg`` per leg (the
   simulation code's own ``gl(1) = -gg*sin(q(1))``).  The literal sign makes gravity
   stabilising by ``4 gg`` in the alpha row.
2. ``lyr1`` uses ``+sin(alpha1)``; unit AB's length (3.1) is ``cos(alpha - alpha1)``, whose
   slope at zero is ``-d1 r1 sin(alpha1) / yro1`` (``Q1`` has that sign).  The literal sign
   turns unit AB's elastic torque into a destabilising one.

``literal=False`` corrects both and uses the lengths at zero, which reproduces the
``jax.jacfwd`` linearisation exactly (a test checks it).  With the literal signs the sway
pair has omega^2 = 62.56 s^-2 (lengths at 0.01 rad as in the script's workspace) or 62.70
(lengths at the linearisation point), against the thesis' 63.42 in (5.5) and the corrected
42.43; see ``docs/linearisation.md``.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.params import ANGLE_SIGN, Params

APPENDIX_D_ALPHA = 0.01
"""The global script's ``alpha`` (rad), at which it computes the ``ybr_i`` reused in ``Q1``."""


def _blkdiag(*blocks):
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = jnp.zeros((rows, cols))
    i = j = 0
    for b in blocks:  # a fixed handful of blocks (static structure, not a numerical loop)
        out = out.at[i : i + b.shape[0], j : j + b.shape[1]].set(b)
        i, j = i + b.shape[0], j + b.shape[1]
    return out


def _pair_matrix(values: Float[Array, "4 3"]) -> Float[Array, "8 8"]:
    """``blkdiag([[a + b, -b], [-b, b + c]])`` over the units (``Cd_i``, ``K_i``), per leg."""
    a, b, c = values[:, 0], values[:, 1], values[:, 2]
    blocks = jnp.stack([jnp.stack([a + b, -b], -1), jnp.stack([-b, b + c], -1)], -2)  # (4, 2, 2)
    eye4 = jnp.eye(4)
    return jnp.einsum("ij,iab->iajb", eye4, blocks).reshape(8, 8)


def appendix_c_matrices(params: Params, *, literal: bool = True, length_angle: float | None = None):
    """``(Mb, Cb, Gb)`` (9 x 9 each) as the Appendix D script builds them (see module docstring).

    ``length_angle`` is the angle of the unit lengths ``ybr_i`` in ``Q1``: by default
    :data:`APPENDIX_D_ALPHA` when ``literal`` (the script's workspace value) and 0 otherwise.
    """
    body, g, tissue = params.body, params.geometry, params.tissue
    d, r, a = g.d, g.r, g.alpha
    dr = d * r
    yro = jnp.sqrt(d**2 + r**2 - 2 * dr * jnp.cos(a))
    if length_angle is None:
        length_angle = APPENDIX_D_ALPHA if literal else 0.0
    ybr = jnp.sqrt(d**2 + r**2 - 2 * dr * jnp.cos(length_angle + ANGLE_SIGN * a))
    s = jnp.sin(ANGLE_SIGN * a)  # s_i = sin(lalpha0 -+ alpha_i)
    arm = dr * s / ybr  # Ed' * id * e (the factor 2 cancels)
    lyr = dr * jnp.sin(a) / yro if literal else dr * s / yro
    gg = body.gravity_coefficient * (1.0 if literal else -1.0)

    # Q1: rows per leg are [alpha, (x_i, y_i) for i = 1..4]; columns p = [alpha, x_l(4), x_r(4)].
    E = jnp.kron(jnp.eye(4), jnp.array([[1.0], [0.0]]))  # E'  (8 x 4): x_i rows
    ed_arm = jnp.kron(arm[:, None], jnp.array([[0.0], [1.0]]))  # Ed' id e (8 x 1): y_i rows
    leg_l = jnp.concatenate([ed_arm, E, jnp.zeros((8, 4))], axis=1)
    leg_r = jnp.concatenate([ed_arm, jnp.zeros((8, 4)), E], axis=1)
    first = jnp.zeros((1, 9)).at[0, 0].set(1.0)
    Q1 = jnp.concatenate([first, leg_l, first, leg_r], axis=0)  # (18, 9)

    ed_lyr = jnp.kron(lyr[:, None], jnp.array([[0.0], [1.0]]))
    QL = jnp.concatenate([ed_lyr, E, jnp.zeros((8, 4))], axis=1)  # (8, 9)
    QR = jnp.concatenate([ed_lyr, jnp.zeros((8, 4)), E], axis=1)

    mo = jnp.stack([tissue.mass[:, 0], tissue.mass[:, 1] + tissue.mass[:, 2]], -1).ravel()
    ia = body.inertia[None, None]
    M = _blkdiag(ia, jnp.diag(mo), ia, jnp.diag(mo))
    zero = jnp.zeros((1, 1))
    Co = _pair_matrix(tissue.damping)
    Ko = _pair_matrix(tissue.stiffness)
    C = _blkdiag(zero, Co, zero, Co)
    GG = jnp.concatenate([jnp.zeros((1, 9)), Ko @ QL, jnp.zeros((1, 9)), Ko @ QR], axis=0)
    Gg = jnp.zeros((18, 9)).at[0, 0].set(gg).at[9, 0].set(gg)

    Mb = Q1.T @ M @ Q1
    Cb = Q1.T @ C @ Q1
    Gb = Q1.T @ (GG + Gg)
    return Mb, Cb, Gb


def appendix_c_state_space(
    params: Params, *, literal: bool = True, length_angle: float | None = None
):
    """``(A, B, CC, D)`` of the Appendix D script: first-order form of (3.18)-(3.19).

    The state is ``[p, p_dot]`` with ``p = [alpha, x_l(4), x_r(4)]``, the same layout as
    :mod:`stance_jax.model.full`, so the result compares entry by entry with
    :func:`stance_jax.analysis.linear.state_space`.
    """
    Mb, Cb, Gb = appendix_c_matrices(params, literal=literal, length_angle=length_angle)
    b = jnp.zeros((9, 1)).at[0, 0].set(1.0)
    Mi_G = jnp.linalg.solve(Mb, Gb)
    Mi_C = jnp.linalg.solve(Mb, Cb)
    A = jnp.block([[jnp.zeros((9, 9)), jnp.eye(9)], [-Mi_G, -Mi_C]])
    B = jnp.concatenate([jnp.zeros((9, 1)), jnp.linalg.solve(Mb, b)], axis=0)
    CC = jnp.concatenate([b.T, jnp.zeros((1, 9))], axis=1)
    return A, B, CC, jnp.zeros((1, 1))
