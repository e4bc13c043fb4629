"""Free quantities by name: the grammar of ``stance fit --free``, ``--bounds`` and ``--prior``.

The library takes free quantities as values (:mod:`fit.free`); this is the command line's
grammar that turns names into those values:

* ``stiffness_scale``, ``damping_scale``: :class:`~fit.free.Scale` of every tissue entry;
* ``stiffness_scale_<tissue>``, ``damping_scale_<tissue>`` with tissue ``tendon``/``a``,
  ``muscle``/``b``, ``ligament``/``c``; ``..._<unit>`` with unit AB, CD, EF, GH;
* any parameter of :data:`stance_jax.model.params.PARAMETER_NAMES`: :class:`~fit.free.Parameter`;
* ``alpha0``, ``alpha_dot0``, ``noise_torque``, ``measurement_noise``: :class:`~fit.free.Nuisance`;
* ``control_stiffness``, ``control_damping``, ``control_delay``, ``control_integral``:
  :class:`~fit.free.ControlGain`; ``noise_corner_hz``: :class:`~fit.free.NoiseCorner`.
"""

import dataclasses
import math
from collections.abc import Mapping, Sequence

from fit.free import (
    CONTROL,
    NUISANCES,
    TISSUES,
    AbstractFree,
    Bounded,
    ControlGain,
    FitError,
    Flat,
    LogBounded,
    LogNormal,
    NoiseCorner,
    Normal,
    Nuisance,
    Parameter,
    Scale,
)

from ..model import params as P

CONTROL_NAMES = tuple(f"control_{g}" for g in CONTROL) + ("noise_corner_hz",)
"""The names of the controller's free quantities."""


def parse_free(name: str, *, bounds=None, prior=None) -> AbstractFree:
    """The free quantity called ``name`` with optional ``bounds`` ``(lo, hi)`` and ``prior``
    ``(mean, sd)`` (Gaussian) or ``("lognormal", mean, sd)``, or :class:`~fit.free.FitError` naming
    what is wrong."""
    if bounds is not None:
        lo, hi = map(float, bounds)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise FitError(f"bounds of {name}: ({lo!r}, {hi!r}) must be finite")
        if not lo < hi:
            raise FitError(f"bounds of {name}: ({lo!r}, {hi!r}) must satisfy lo < hi")
        bounds = (lo, hi)
    if prior is not None:
        kind, *values = prior if len(prior) == 3 else ("normal", *prior)
        mean, sd = map(float, values)
        if not (math.isfinite(mean) and math.isfinite(sd)):
            raise FitError(
                f"prior of {name}: mean {mean!r} and standard deviation {sd!r} must be finite"
            )
        if not sd > 0:
            raise FitError(f"prior of {name}: standard deviation {sd!r} must be positive")
        prior = (LogNormal if kind == "lognormal" else Normal)(mean, sd)
    free = _unconstrained(name)
    if bounds is not None:
        if free.positive and not bounds[0] > 0:
            raise FitError(
                f"bounds of {name}: lower bound {bounds[0]!r} must be positive (log scale)"
            )
        transform = LogBounded(*bounds) if free.positive else Bounded(*bounds)
        free = dataclasses.replace(free, transform=transform)
    return free if prior is None else dataclasses.replace(free, prior=prior)


def parse_free_list(
    names: Sequence[str],
    bounds: Mapping | None = None,
    priors: Mapping | None = None,
    implicit: Sequence[str] = (),
) -> list[AbstractFree]:
    """The free quantities called ``names`` with ``bounds`` ``{name: (lo, hi)}`` and ``priors``
    ``{name: (mean, sd)}`` (``None``: :class:`~fit.free.Flat`, no prior, not even a default one).
    ``implicit`` names the quantities the fit adds itself (a release's ``alpha0``, the stochastic
    noise): bounds and priors may name them too, and they follow ``names`` in the list."""
    names = list(dict.fromkeys(names))
    names += [n for n in implicit if n not in names]
    bounds, priors = dict(bounds or {}), dict(priors or {})
    for extra in set(bounds) | set(priors):
        if extra not in names:
            raise FitError(
                f"bound or prior given for {extra!r}, which is not free ({', '.join(names)})"
            )
    free = []
    for n in names:
        q = parse_free(n, bounds=bounds.get(n), prior=priors.get(n))
        free.append(
            dataclasses.replace(q, prior=Flat()) if n in priors and priors[n] is None else q
        )
    return free


def _unconstrained(name: str) -> AbstractFree:
    if name in NUISANCES:
        return Nuisance(name)
    if name in CONTROL_NAMES:
        return NoiseCorner() if name == "noise_corner_hz" else ControlGain(name[len("control_") :])
    if name in ("stiffness_scale", "damping_scale"):
        return Scale(name.split("_")[0])
    if name.startswith(("stiffness_scale_", "damping_scale_")):
        field, _, which = name.split("_", 2)
        if which in TISSUES:
            return Scale(field, tissue=which)
        if which in P.UNITS:
            return Scale(field, unit_row=which)
        raise FitError(
            f"unknown group {name!r}: after {field}_scale_ expected a tissue "
            f"({', '.join(TISSUES)}) or a unit ({', '.join(P.UNITS)})"
        )
    if name in P.PARAMETER_NAMES:
        return Parameter(name)
    raise FitError(
        f"unknown free group {name!r}; expected stiffness_scale, damping_scale, "
        f"stiffness_scale_<tendon|muscle|ligament|AB|CD|EF|GH>, damping_scale_<...>, "
        f"{', '.join(NUISANCES)}, {', '.join(CONTROL_NAMES)} or a parameter name such as k_b_CD"
    )
