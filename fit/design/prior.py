"""A prior over truths for Bayesian design: each field of :class:`~fit.design.experiment.Truth`
fixed or drawn from a normal distribution truncated to its valid range."""

import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .design import DesignError
from .experiment import TRUTH_FIELDS, Truth, stable

WEIGHTS = ("proprioceptive_weight", "visual_weight")


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DesignError(f"prior {name!r}: {value!r}; expected a finite number")
    return float(value)


def truth_prior(spec: object, draws: int = 16, seed: int = 0) -> tuple[Truth, Truth | None]:
    """The nominal truth (fixed values and the means) and ``draws`` truths drawn from ``spec``:
    ``{name: value}`` fixes a field of :class:`Truth`, ``{name: {"mean": m, "sd": s}}`` draws it
    (rejecting draws outside its range: positive, the weights in [0, 1] summing to at most 1,
    and draws whose closed loop is unstable);
    None where nothing is drawn."""
    if not isinstance(spec, Mapping):
        raise DesignError(f"prior: {type(spec).__name__}; expected an object of {TRUTH_FIELDS}")
    unknown = [k for k in spec if k not in TRUTH_FIELDS]
    if unknown:
        raise DesignError(f"prior names {unknown}; expected some of {', '.join(TRUTH_FIELDS)}")
    nominal, spread = {}, {}
    for name, value in spec.items():
        if isinstance(value, Mapping):
            if set(value) != {"mean", "sd"}:
                raise DesignError(f"prior {name!r}: {value!r}; expected {{'mean': m, 'sd': s}}")
            nominal[name] = _number(f"{name}.mean", value["mean"])
            spread[name] = _number(f"{name}.sd", value["sd"])
            if spread[name] <= 0:
                raise DesignError(f"prior {name!r}: sd {spread[name]!r}; expected positive")
        else:
            nominal[name] = _number(name, value)
    truth = Truth(**nominal)
    _check(truth, "prior")
    if not spread:
        return truth, None
    rng = np.random.default_rng(seed)
    samples = {n: np.full(draws, float(getattr(truth, n))) for n in TRUTH_FIELDS}
    bad = np.ones(draws, dtype=bool)
    for _ in range(1000):  # rejection: redraw the draws outside the valid range
        for name, sd in spread.items():
            samples[name][bad] = rng.normal(nominal[name], sd, bad.sum())
        bad = ~_valid(samples)
        if not bad.any():
            bad = ~np.asarray(stable(jax.tree.map(jnp.asarray, Truth(**samples))))
        if not bad.any():
            break
    else:
        raise DesignError("prior: its draws fall outside the valid range too often")
    return truth, jax.tree.map(jnp.asarray, Truth(**samples))


def _valid(samples: Mapping) -> np.ndarray:
    positive = np.all([np.asarray(samples[n]) > 0 for n in TRUTH_FIELDS if n not in WEIGHTS], 0)
    weights = np.stack([np.asarray(samples[n]) for n in WEIGHTS])
    return positive & np.all(weights >= 0, 0) & (weights.sum(0) <= 1)


def _check(truth: Truth, where: str) -> None:
    samples = {n: np.atleast_1d(float(getattr(truth, n))) for n in TRUTH_FIELDS}
    if not _valid(samples).all():
        raise DesignError(
            f"{where}: {samples}; expected positive values, the weights in [0, 1] summing to "
            "at most 1"
        )
