"""Elasticities by automatic differentiation, and by finite differences as a check.

A metric's elasticities with respect to parameters ``p_j`` are the derivatives at ``s = 0`` of
``ln metric(p(s))`` with ``p_j(s) = p_j exp(s_j)``: one ``jax.jacfwd`` (through the linearisation)
or ``jax.jacrev`` (through the diffrax solve) per family of metrics, so each family costs one
vectorised evaluation, never a loop over parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, Int

from ..model.names import PARAMETER_NAMES
from ..model.params import Params, get, is_concrete, validate
from .metrics import (
    FAMILIES,
    METRICS,
    PARAMETERS,
    Experiment,
    SensitivityError,
    family_metrics,
    make_experiment,
    metric_names,
)
from .report import Sensitivities


def _where(params: Params, names: Sequence[str]) -> Int[Array, " k"]:
    """Positions of the named parameters in ``ravel_pytree(params)``."""
    flat, unravel = ravel_pytree(params)
    ids = unravel(jnp.arange(flat.size, dtype=flat.dtype))
    return jnp.asarray([int(get(ids, n)) for n in names])


def log_scaled(params: Params, where: Int[Array, " k"], s: Float[Array, " k"]) -> Params:
    """``params`` with the parameters at ``where`` multiplied by ``exp(s)`` (traceable)."""
    flat, unravel = ravel_pytree(params)
    return unravel(flat * jnp.exp(jnp.zeros_like(flat).at[where].set(s)))


@eqx.filter_jit
def _family_jacobian(
    family: str, params: Params, experiment: Experiment | None, where: Int[Array, " k"]
):
    """Values, ``d values / d s`` at ``s = 0`` and validity of a family."""
    fn, mode = FAMILIES[family]

    def f(s):
        values, ok = fn(log_scaled(params, where, s), experiment)
        return values, (values, ok)

    jac = jax.jacfwd if mode == "fwd" else jax.jacrev
    derivative, (values, ok) = jac(f, has_aux=True)(jnp.zeros(where.shape))
    return values, derivative, ok


@eqx.filter_jit
def _family_values(
    family: str,
    params: Params,
    experiment: Experiment | None,
    where: Int[Array, " k"],
    s: Float[Array, "m k"],
):
    """Values and validity of a family at each row of log-scales ``s``."""
    return jax.vmap(lambda si: FAMILIES[family][0](log_scaled(params, where, si), experiment))(s)


def _check_parameters(parameters: Sequence[str]) -> tuple[str, ...]:
    parameters = tuple(parameters)
    if len(set(parameters)) != len(parameters):
        raise SensitivityError(f"parameters repeat a name: {parameters}")
    unknown = [p for p in parameters if p not in PARAMETER_NAMES]
    if unknown:
        raise SensitivityError(f"unknown parameter(s) {unknown}; expected names such as k_b_CD")
    return parameters


def _experiment_of(family: str, experiment: Experiment | None) -> Experiment | None:
    """The experiment a family simulates, None for those that do not (one compilation each)."""
    return experiment if FAMILIES[family][1] == "rev" else None


def _needs_experiment(metrics: Sequence[str]) -> bool:
    return any(FAMILIES[METRICS[m].family][1] == "rev" for m in metrics)


def sensitivities(
    params: Params,
    metrics: Sequence[str] | None = None,
    *,
    parameters: Sequence[str] = PARAMETERS,
    experiment: Experiment | None = None,
    progress: Callable[[str], None] | None = None,
) -> Sensitivities:
    """Elasticities of ``metrics`` (default all of :data:`METRICS`) w.r.t. ``parameters``.

    One Jacobian evaluation per family of metrics.  A metric whose solve failed, whose value is
    not finite or is zero, or whose derivative is not finite is listed in ``undefined`` with
    the reason, and its row is NaN.  ``progress(message)`` is called before each family.  An
    impossible parameter set raises ``ParameterError`` (:func:`~stance_jax.model.params.validate`).
    """
    if is_concrete(params):
        validate(params, source="sensitivities")
    metrics = metric_names(metrics)
    parameters = _check_parameters(parameters)
    if experiment is None and _needs_experiment(metrics):
        experiment = make_experiment()
    where = _where(params, parameters)
    values = np.full(len(metrics), np.nan)
    elasticity = np.full((len(metrics), len(parameters)), np.nan)
    undefined = {}
    sway = None
    for family in dict.fromkeys(METRICS[m].family for m in metrics):
        if progress is not None:
            progress(f"differentiating the {family} metrics ({FAMILIES[family][1]}-mode) ...")
        v, d, ok = _family_jacobian(family, params, _experiment_of(family, experiment), where)
        v, d, ok = np.asarray(v), np.asarray(d), bool(ok)
        if family == "linear":
            sway = _sway_eigenvalue(v[0], v[1])
        for k, name in enumerate(family_metrics(family)):
            if name not in metrics:
                continue
            i = metrics.index(name)
            values[i] = v[k]
            reason = _undefined_reason(family, ok, v[k], d[k])
            if reason:
                undefined[name] = reason
            else:
                elasticity[i] = d[k] / v[k]
    return Sensitivities(metrics, parameters, values, elasticity, undefined, sway)


def _sway_eigenvalue(modulus: float, damping_ratio: float) -> complex | None:
    """The sway eigenvalue (upper half plane) from |lambda| and -Re(lambda)/|lambda|; None if not
    finite."""
    if not (math.isfinite(modulus) and math.isfinite(damping_ratio)):
        return None
    real = -damping_ratio * modulus
    return complex(real, math.sqrt(max(modulus**2 - real**2, 0.0)))


def _undefined_reason(family: str, ok: bool, value: float, derivative: np.ndarray) -> str | None:
    if not ok:
        return (
            "no stability boundary for stiffness scales in (0.001, 1): the set must be "
            "asymptotically stable at scale 1 and unstable at 0.001 (an undamped set is only "
            "marginally stable)"
            if family == "stability"
            else "the solve failed or gave non-finite values"
        )
    if not math.isfinite(value):
        return f"the metric is not finite ({value!r})"
    if abs(value) < 1e-12:
        return f"the metric is zero ({value:.3g}), so its logarithm is undefined"
    if not np.all(np.isfinite(derivative)):
        return "the derivative is not finite"
    return None


def finite_differences(
    params: Params,
    family: str,
    parameters: Sequence[str] = PARAMETERS,
    *,
    experiment: Experiment | None = None,
    step: float = 1e-3,
) -> np.ndarray:
    """Central-difference elasticities of a family's metrics (rows as :func:`family_metrics`).

    The fourth-order stencil ``(8 [L(h) - L(-h)] - [L(2h) - L(-2h)]) / 12h`` of
    ``L(s) = ln|M(p e^s)|``, all perturbed sets in one vmapped evaluation (a check, not the
    method: it costs four evaluations per parameter).
    """
    parameters = _check_parameters(parameters)
    where = _where(params, parameters)
    eye = step * jnp.eye(len(parameters))
    steps = jnp.concatenate([eye, -eye, 2 * eye, -2 * eye])
    values, ok = _family_values(family, params, _experiment_of(family, experiment), where, steps)
    if not bool(jnp.all(ok)):
        raise SensitivityError(f"finite differences of {family}: a perturbed evaluation failed")
    plus, minus, plus2, minus2 = np.split(np.log(np.abs(np.asarray(values))), 4)
    return ((8 * (plus - minus) - (plus2 - minus2)) / (12 * step)).T
