"""The model choice of a sweep: which plant simulates it, and the full-model check behind a
quasi-static choice.

:class:`~stance_jax.model.Auto` (the default) takes the quasi-static tendon model from
``min_points`` points on if it agrees with the full model at a few grid points
(:func:`check_points`) to ``tolerance`` rad; each checked point runs under its controller and the
sweep's stimulus.  An explicit ``QuasiStaticModel()`` is held to :data:`QUASISTATIC_CHECK`.
"""

from __future__ import annotations

import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io.files import json_ready
from ..model import Auto, FullModel, QuasiStaticModel
from ..model.base import AbstractAnkleModel
from ..model.control import ClosedLoop, Passive
from ..model.inputs import SummedInputs
from ..model.params import Params
from ..simulate import solve
from ..solver import AbstractIntegrator
from .grid import Plan

CHECK_POINTS = 4
"""How many grid points a quasi-static sweep is checked at (:func:`check_points`)."""
QUASISTATIC_CHECK = Auto()
"""The check an explicitly requested ``QuasiStaticModel()`` is held to (``tolerance`` rad); above it
the sweep warns (:class:`ModelCheckWarning`) and keeps the quasi-static model."""


class ModelCheckWarning(UserWarning):
    """An explicitly requested quasi-static sweep failed its full-model check."""


def check_points(plan: Plan, count: int = CHECK_POINTS) -> list[int]:
    """Flat indices of the points a quasi-static sweep is checked at: the first and last point, then
    those with the smallest and largest damping scale, stiffness scale, swept parameter values and
    swept controller gains."""
    picks = [0, plan.size - 1]
    for column in (plan.damping, plan.stiffness, *plan.values.T, *plan.control_values.T):
        picks += [int(np.argmin(column)), int(np.argmax(column))]
    return list(dict.fromkeys(picks))[:count]


@eqx.filter_jit
def _model_differences(
    params, torques, controllers, stimulus, alpha0, ts, full, quasistatic, qs_settings, falls
):
    """max |alpha_full - alpha_quasistatic| per point over the samples before either fell by
    ``falls`` (NaN where either solve failed, inf where only one fell), each under its controller
    and ``stimulus``."""

    def one(p, u, c):
        first, second = _closed(full, c), _closed(quasistatic, c)
        u = u if stimulus is None else SummedInputs((stimulus, u))
        a = solve(first, p, first.initial_state(alpha0, p), ts, u, falls=falls)
        b = solve(
            second,
            p,
            second.initial_state(alpha0, p),
            ts,
            u,
            settings=qs_settings,
            falls=falls,
        )
        both = a.standing & b.standing
        diff = jnp.where(
            a.fell == b.fell, jnp.max(jnp.where(both, jnp.abs(a.alpha - b.alpha), 0.0)), jnp.inf
        )
        return jnp.where(a.ok & b.ok, diff, jnp.nan)

    return jax.vmap(one)(params, torques, controllers)


def choose_model(
    model,
    plan: Plan,
    base: Params,
    torques_of,
    alpha0,
    ts,
    settings,
    falls,
    controller=Passive(),
    stimulus=None,
) -> tuple[AbstractAnkleModel, dict]:
    """Which plant simulates the sweep, and the record of the full-model check behind a
    quasi-static choice (each checked point under its controller and the stimulus)."""
    auto = model if isinstance(model, Auto) else QUASISTATIC_CHECK
    full, quasistatic = (
        FullModel(friction=model.friction),
        QuasiStaticModel(friction=model.friction),
    )
    record = {
        "requested": "auto" if isinstance(model, Auto) else model.name,
        "used": "full",
        "points": [],
        "max_abs_diff_rad": None,
        "tolerance_rad": auto.tolerance,
    }
    if isinstance(model, FullModel):
        return full, record | {"reason": "full model requested"}
    if isinstance(model, Auto) and plan.size < model.min_points:
        return full, record | {"reason": f"{plan.size} points < {model.min_points}: full model"}
    index = np.asarray(check_points(plan))
    qs_settings = default_settings(quasistatic, controller) if settings is None else settings
    diffs = np.asarray(
        _model_differences(
            plan.parameters(base, index),
            torques_of(plan.seeds[index]),
            plan.controllers(controller, index),
            stimulus,
            jnp.asarray(alpha0, dtype=jnp.float64),
            ts,
            full,
            quasistatic,
            qs_settings,
            falls,
        )
    )
    worst = float(np.max(diffs)) if np.all(np.isfinite(diffs)) else math.inf
    labels = [
        json_ready(plan.label(int(i)) | {"max_abs_diff_rad": d}, "string")
        for i, d in zip(index, diffs)
    ]
    within = worst <= auto.tolerance
    reason = (
        f"checked {len(index)} point(s) against the full model: "
        f"max |alpha_full - alpha_quasistatic| = {worst:.3g} rad "
        f"{'<=' if within else '>'} {auto.tolerance:g} rad"
    )
    record |= {"points": labels, "max_abs_diff_rad": worst}
    if within:
        return quasistatic, record | {"used": "quasistatic", "reason": reason}
    if isinstance(model, Auto):
        return full, record | {"reason": reason + "; falling back to the full model"}
    reason += "; quasi-static model requested, kept"
    warnings.warn(f"quasi-static sweep: {reason}", ModelCheckWarning, stacklevel=3)
    return quasistatic, record | {"used": "quasistatic", "reason": reason}


def _closed(plant: AbstractAnkleModel, controller) -> AbstractAnkleModel:
    """``plant`` itself under ``Passive()``, else ``ClosedLoop(plant, controller)``."""
    return plant if isinstance(controller, Passive) else ClosedLoop(plant, controller)


def default_settings(plant: AbstractAnkleModel, controller) -> AbstractIntegrator:
    """The plant's default settings, the closed loop's under a controller other than Passive()."""
    return _closed(plant, controller).default_settings
