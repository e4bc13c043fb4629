"""Passive, neural and total stiffness of an active fit, with standard errors.

Quiet stance determines the total stiffness about the ankles far better than its split into the
passive tissue and the neural feedback (``docs/fitting.md``, Identifiability), so active fits report
the three side by side, in N m/rad and as multiples of the gravitational stiffness m g h:

* ``passive_elastic``: the tissues' static stiffness about upright, ``K_static + m g h``, where
  ``K_static`` is the net stiffness a static torque meets
  (:func:`stance_jax.analysis.linear.static_stiffness` of the quasi-static model, which equals the
  full model's) and m g h = 2 g-bar (the ``2 g-bar sin alpha`` of the sway equation (3.15));
  3129 N m/rad for the thesis set, m g h at the critical stiffness;
* ``control``: the neural K_p; ``total``: their sum, the stiffness that holds the body up against
  m g h; ``control_damping``: K_d (reported in m g h s).

Standard errors by the delta method on the fit's covariance (in its unconstrained coordinates);
a quantity that leans on a direction the data leave undetermined gets an infinite one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from stance_jax.analysis.linear import state_space, static_stiffness
from stance_jax.model.params import Params
from stance_jax.model.quasistatic import QuasiStaticModel

QUANTITIES = {
    "passive_elastic": "N m/rad",
    "control": "N m/rad",
    "total": "N m/rad",
    "control_damping": "N m s/rad",
}


def gravitational_stiffness(params: Params) -> Float[Array, ""]:
    """m g h = 2 g-bar (N m/rad): the toppling stiffness of gravity about both ankles, (3.15)."""
    return 2.0 * jnp.asarray(params.body.gravity_coefficient)


def passive_elastic_stiffness(params: Params) -> Float[Array, ""]:
    """The tissues' static stiffness about upright (N m/rad): net static stiffness plus m g h."""
    model = QuasiStaticModel()
    ss = state_space(params, jnp.zeros(model.n_states), model=model)
    return static_stiffness(ss) + gravitational_stiffness(params)


def stiffness_decomposition(objective, u, covariance, identifiability) -> dict:
    """``{mgh_Nm_per_rad, passive_elastic, control, total, control_damping}`` of a stochastic fit
    under delayed PD feedback (each ``{value, std_error, unit, per_mgh, std_error_per_mgh}``, SI
    values; K_d per m g h is in s), from the fit's :class:`~fit.stochastic.StochasticObjective`
    (its free quantities, base parameters and controller), its estimate ``u`` in unconstrained
    coordinates, their ``covariance`` and the ``identifiability`` list of
    :func:`fit.uncertainty.summarise`."""
    space, base = objective.space, objective.base

    def quantities(u):
        v = space.to_values(u)
        passive = passive_elastic_stiffness(space.apply(base, v))
        controller = objective.controller_at(v)
        kp, kd = controller.stiffness, controller.damping
        return jnp.stack([passive, kp, passive + kp, jnp.asarray(kd, dtype=passive.dtype)])

    u = jnp.asarray(u)
    value, J = np.asarray(quantities(u)), np.asarray(jax.jacfwd(quantities)(u))
    se = np.sqrt(np.clip(np.einsum("ip,pq,iq->i", J, np.asarray(covariance), J), 0.0, None))
    for direction in identifiability:
        if not direction["determined"]:
            q = np.array([direction["direction"][n] for n in space.names])
            se = np.where(np.abs(J @ q) > 1e-6 * (np.abs(J).sum(axis=1) + 1e-300), np.inf, se)
    mgh = float(gravitational_stiffness(base))
    out = {"mgh_Nm_per_rad": mgh}
    for (name, unit), x, s in zip(QUANTITIES.items(), value, se):
        out[name] = {
            "value": float(x),
            "std_error": float(s),
            "unit": unit,
            "per_mgh": float(x) / mgh,
            "std_error_per_mgh": float(s) / mgh,
        }
    return out
