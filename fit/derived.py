"""Passive, neural and total stiffness of an active fit, with standard errors (issue 11, item 7).

Quiet stance determines the total stiffness about the ankles far better than its split into the
passive tissue and the neural feedback (``docs/fitting.md``, Identifiability), so active fits report
the three side by side, in N m/rad and as multiples of the gravitational stiffness m g h:

* ``passive_elastic``: the tissues' static stiffness about upright, ``K_static + m g h``, where
  ``K_static`` is the net stiffness a static torque meets (:func:`stance_jax.linear.static_stiffness`
  of the quasi-static model, which equals the full model's) and m g h = 2 g-bar (the ``2 g-bar sin alpha``
  of the sway equation (3.15)); 3129 N m/rad for the thesis set, m g h at the critical stiffness;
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

from stance_jax.linear import state_space, static_stiffness
from stance_jax.model.params import Params
from stance_jax.model.quasistatic import QuasiStaticModel

from .groups import ParameterSpace

QUANTITIES = {"passive_elastic": "N m/rad", "control": "N m/rad", "total": "N m/rad", "control_damping": "N m s/rad"}


def gravitational_stiffness(params: Params) -> Float[Array, ""]:
    """m g h = 2 g-bar (N m/rad): the toppling stiffness of gravity about both ankles, (3.15)."""
    return 2.0 * jnp.asarray(params.body.gravity_coefficient)


def passive_elastic_stiffness(params: Params) -> Float[Array, ""]:
    """The tissues' static stiffness about upright (N m/rad): net static stiffness plus m g h."""
    model = QuasiStaticModel()
    ss = state_space(params, jnp.zeros(model.n_states), model=model)
    return static_stiffness(ss) + gravitational_stiffness(params)


def _inside(bounds, value: float) -> float:
    """``value`` moved inside its (log-scaled) bounds by 1e-9 of their log-range: an estimate that ran to a
    bound (reported as such by the fit) still has coordinates."""
    if bounds is None:
        return value
    lo, hi = (float(b) for b in bounds)
    margin = 1e-9 * np.log(hi / lo)
    return float(np.clip(value, lo * np.exp(margin), hi * np.exp(-margin)))


def stiffness_decomposition(result, base: Params) -> dict | None:
    """``{mgh_Nm_per_rad, passive_elastic, control, total, control_damping}`` of an active stochastic fit
    (each ``{value, std_error, unit, per_mgh, std_error_per_mgh}``, SI values; K_d per m g h is in s), None
    for other fits.
    ``base`` is the parameter set the fit started from."""
    controller = result.options.get("controller") or {}
    if controller.get("name") != "pd":
        return None
    groups = {g["name"]: g for g in result.groups}
    space = ParameterSpace.from_names(result.free, {n: g["bounds"] for n, g in groups.items() if g["bounds"]},
                                      {n: g["prior"] for n, g in groups.items() if g["prior"]})
    u = space.to_internal({n: _inside(groups[n]["bounds"], result.estimates[n]) for n in result.free})
    fixed = (controller["control_stiffness_Nm_per_rad"], controller["control_damping_Nms_per_rad"])

    def quantities(u):
        v = space.to_values(u)
        params = space.apply(base, v)
        passive = passive_elastic_stiffness(params)
        kp = space.value(v, "control_stiffness", fixed[0])
        return jnp.stack([passive, kp, passive + kp, space.value(v, "control_damping", fixed[1])])

    value, J = np.asarray(quantities(u)), np.asarray(jax.jacfwd(quantities)(u))
    se = np.sqrt(np.clip(np.einsum("ip,pq,iq->i", J, np.asarray(result.covariance_log), J), 0.0, None))
    for direction in result.identifiability:
        if not direction["determined"]:
            q = np.array([direction["direction"][n] for n in result.free])
            se = np.where(np.abs(J @ q) > 1e-6 * (np.abs(J).sum(axis=1) + 1e-300), np.inf, se)
    mgh = float(gravitational_stiffness(base))
    out = {"mgh_Nm_per_rad": mgh}
    for (name, unit), x, s in zip(QUANTITIES.items(), value, se):
        out[name] = {"value": float(x), "std_error": float(s), "unit": unit, "per_mgh": float(x) / mgh,
                     "std_error_per_mgh": float(s) / mgh}
    return out
