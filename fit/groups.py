"""Free parameter groups, their unconstrained coordinates, bounds and Gaussian priors.

A fit moves a few *groups* and keeps every other parameter at its base value (thesis or
user file).  Groups are

* ``stiffness_scale``, ``damping_scale``: multipliers of every tissue stiffness / damping
  (the thesis' "% of K_o");
* ``stiffness_scale_<tissue>``, ``damping_scale_<tissue>`` with tissue ``tendon``/``a``,
  ``muscle``/``b``, ``ligament``/``c``: one sub-unit column of every unit;
* ``stiffness_scale_<unit>``, ``damping_scale_<unit>`` with unit AB, CD, EF, GH: one unit row;
* any single parameter of :data:`stance_jax.model.params.PARAMETER_NAMES` (its SI value);
* nuisances of an objective: ``alpha0`` (rad), ``alpha_dot0`` (rad/s) for release fits and
  ``noise_torque`` (N m s^1/2), ``measurement_noise`` (rad) for the stochastic model;
* neural control (stochastic fits with a delayed controller, :mod:`fit.closed_loop`):
  ``control_stiffness`` K_p (N m/rad), ``control_damping`` K_d (N m s/rad), ``control_delay``
  tau (s), ``control_integral`` K_i (N m/(rad s)) and ``noise_corner_hz`` (the corner of
  first-order low-pass torque noise).  They carry physiological default starts and bounds
  (:data:`CONTROL`), so a fit of a recording needs no user bounds.

Positive quantities are optimised as ``u = log(value)``; with bounds ``(lo, hi)`` as
``log value = log lo + (log hi - log lo) sigmoid(u)``.  Signed ones (``alpha0``,
``alpha_dot0``, ``rest_angle_*``) use ``value = u`` (or ``lo + (hi - lo) sigmoid(u)``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from stance_jax.model import params as P
from stance_jax.model.names import split_name

TISSUES = {"tendon": 0, "muscle": 1, "ligament": 2, "a": 0, "b": 1, "c": 2}
NUISANCES = {
    "alpha0": ("rad", False, 0.0), "alpha_dot0": ("rad/s", False, 0.0),
    "noise_torque": ("N m s^0.5", True, 1.0), "measurement_noise": ("rad", True, 1e-4),
}
"""Objective nuisances: unit, positive?, default value."""
CONTROL = {
    "control_stiffness": ("N m/rad", 600.0, (20.0, 5000.0)),
    "control_damping": ("N m s/rad", 200.0, (1.0, 3000.0)),
    "control_delay": ("s", 0.15, (0.02, 0.4)),
    "control_integral": ("N m/(rad s)", 10.0, (0.01, 2000.0)),
    "noise_corner_hz": ("Hz", 1.0, (0.01, 20.0)),
}
"""Control groups: unit, default start and default bounds for a 75 kg adult (m g h ~ 640 N m/rad):
total stiffness 1.2-1.7 m g h with passive 0.1-0.9 m g h (Peterka 2002; Loram & Lakie 2002), K_d
a few hundred N m s/rad, tau 0.1-0.2 s (Pasma et al. 2017); the bounds are wide around them."""
_SIGNED_STEMS = ("rest_angle",)


class FitError(ValueError):
    """A fit was asked for something impossible (unknown group, bad bound, bad start)."""


@dataclasses.dataclass(frozen=True)
class Group:
    """One free quantity: its name, kind, unit and constraints.

    ``kind`` is ``"scale"`` (a multiplier of a (4, 3) tissue table selected by ``mask``),
    ``"parameter"`` (one named model parameter) or ``"nuisance"`` (of the objective).
    """

    name: str
    kind: str
    unit: str
    positive: bool
    field: str | None = None
    mask: tuple | None = None
    bounds: tuple[float, float] | None = None
    prior: tuple[float, float] | None = None

    def to_internal(self, value: float) -> float:
        value = float(value)
        if not math.isfinite(value):
            raise FitError(f"{self.name} = {value!r}: expected a finite start value")
        if self.positive and not value > 0:
            raise FitError(f"{self.name} = {value!r}: must be positive (it is fitted on a log scale)")
        if self.bounds is not None:
            lo, hi = self.bounds
            if not lo < value < hi:
                raise FitError(f"{self.name} = {value!r} lies outside its bounds ({lo!r}, {hi!r})")
            if self.positive:
                lo, hi, value = math.log(lo), math.log(hi), math.log(value)
            s = (value - lo) / (hi - lo)
            return math.log(s / (1 - s))
        return math.log(value) if self.positive else value

    def to_value(self, u):
        if self.bounds is not None:
            lo, hi = self.bounds
            if self.positive:
                return jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * jax.nn.sigmoid(u))
            return lo + (hi - lo) * jax.nn.sigmoid(u)
        return jnp.exp(u) if self.positive else u


def _mask(rows=None, cols=None) -> tuple:
    m = np.zeros((4, 3), dtype=bool)
    m[slice(None) if rows is None else rows, slice(None) if cols is None else cols] = True
    return tuple(map(tuple, m.tolist()))


def make_group(name: str, *, bounds=None, prior=None) -> Group:
    """The :class:`Group` called ``name`` (see the module docstring), or :class:`FitError`."""
    if bounds is not None:
        lo, hi = map(float, bounds)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise FitError(f"bounds of {name}: ({lo!r}, {hi!r}) must be finite")
        if not lo < hi:
            raise FitError(f"bounds of {name}: ({lo!r}, {hi!r}) must satisfy lo < hi")
        bounds = (lo, hi)
    if prior is not None:
        mean, sd = map(float, prior)
        if not (math.isfinite(mean) and math.isfinite(sd)):
            raise FitError(f"prior of {name}: mean {mean!r} and standard deviation {sd!r} must be "
                           "finite")
        if not sd > 0:
            raise FitError(f"prior of {name}: standard deviation {sd!r} must be positive")
        prior = (mean, sd)
    common = dict(bounds=bounds, prior=prior)
    if name in NUISANCES:
        unit, positive, _ = NUISANCES[name]
        group = Group(name, "nuisance", unit, positive, **common)
    elif name in CONTROL:
        unit, _, default_bounds = CONTROL[name]
        group = Group(name, "control", unit, True, bounds=default_bounds if bounds is None else bounds, prior=prior)
    elif name in ("stiffness_scale", "damping_scale"):
        group = Group(name, "scale", "1", True, field=name.split("_")[0], mask=_mask(), **common)
    elif name.startswith(("stiffness_scale_", "damping_scale_")):
        field, _, which = name.split("_", 2)
        if which in TISSUES:
            mask = _mask(cols=TISSUES[which])
        elif which in P.UNITS:
            mask = _mask(rows=P.UNITS.index(which))
        else:
            raise FitError(f"unknown group {name!r}: after {field}_scale_ expected a tissue "
                           f"({', '.join(TISSUES)}) or a unit ({', '.join(P.UNITS)})")
        group = Group(name, "scale", "1", True, field=field, mask=mask, **common)
    elif name in P.PARAMETER_NAMES:
        stem = split_name(name)[0]
        group = Group(name, "parameter", "SI", stem not in _SIGNED_STEMS, **common)
    else:
        raise FitError(
            f"unknown free group {name!r}; expected stiffness_scale, damping_scale, "
            f"stiffness_scale_<tendon|muscle|ligament|AB|CD|EF|GH>, damping_scale_<...>, "
            f"{', '.join(NUISANCES)}, {', '.join(CONTROL)} or a parameter name such as k_b_CD")
    if bounds is not None and group.positive and not bounds[0] > 0:
        raise FitError(f"bounds of {name}: lower bound {bounds[0]!r} must be positive (log scale)")
    return group


class ParameterSpace:
    """The free groups of a fit: maps unconstrained ``u`` to values and values into ``Params``."""

    def __init__(self, groups: Sequence[Group]):
        names = [g.name for g in groups]
        if len(set(names)) != len(names):
            raise FitError(f"free groups repeat a name: {names}")
        if not groups:
            raise FitError("no free groups: name at least one (e.g. stiffness_scale)")
        self.groups = tuple(groups)
        self.names = tuple(names)
        scales = [g for g in groups if g.kind == "scale"]
        self._scale_index = np.array([names.index(g.name) for g in scales], dtype=int)
        self._scale_masks = {
            f: np.array([g.mask if g.field == f else _mask([]) for g in scales], dtype=bool).reshape(-1, 4, 3)
            for f in ("stiffness", "damping")}

    @classmethod
    def from_names(cls, names: Sequence[str], bounds: Mapping | None = None,
                   priors: Mapping | None = None) -> ParameterSpace:
        bounds, priors = dict(bounds or {}), dict(priors or {})
        for extra in set(bounds) | set(priors):
            if extra not in names:
                raise FitError(f"bound or prior given for {extra!r}, which is not free ({', '.join(names)})")
        return cls([make_group(n, bounds=bounds.get(n), prior=priors.get(n)) for n in names])

    def __len__(self) -> int:
        return len(self.groups)

    def __eq__(self, other) -> bool:  # a static field of the objectives: equal groups, one compilation
        return isinstance(other, ParameterSpace) and other.groups == self.groups

    def __hash__(self) -> int:
        return hash(self.groups)

    def __repr__(self) -> str:  # exact and address-free: part of an exported program's key (fit.programs)
        return f"ParameterSpace({list(self.groups)!r})"

    def index(self, name: str) -> int:
        return self.names.index(name)

    def default_start(self, base: P.Params) -> dict[str, float]:
        """Start values: 1 for scales, the base value for parameters, the nuisance default."""
        def value(g):
            if g.kind == "scale":
                return 1.0
            if g.kind == "parameter":
                return float(P.get(base, g.name))
            if g.kind == "control":
                return CONTROL[g.name][1]
            return NUISANCES[g.name][2]
        out = {g.name: value(g) for g in self.groups}
        for g in self.groups:  # a bounded group starts inside its bounds
            if g.bounds is not None and not g.bounds[0] < out[g.name] < g.bounds[1]:
                lo, hi = g.bounds
                out[g.name] = math.sqrt(lo * hi) if g.positive else 0.5 * (lo + hi)
        return out

    def to_internal(self, values: Mapping[str, float]) -> Float[Array, "p"]:
        unknown = [k for k in values if k not in self.names]
        if unknown:
            raise FitError(f"start value(s) for {unknown}, which are not free ({', '.join(self.names)})")
        return jnp.asarray([g.to_internal(values[g.name]) for g in self.groups])

    def to_values(self, u: Float[Array, "p"]) -> Float[Array, "p"]:
        return jnp.stack([g.to_value(u[i]) for i, g in enumerate(self.groups)])

    def as_dict(self, v) -> dict[str, float]:
        return {n: float(x) for n, x in zip(self.names, np.asarray(v))}

    def value(self, v: Float[Array, "p"], name: str, default):
        return v[self.index(name)] if name in self.names else default

    def apply(self, base: P.Params, v: Float[Array, "p"]) -> P.Params:
        """``base`` with the scale groups multiplied in and the single parameters set (traceable)."""
        scales = v[self._scale_index] if len(self._scale_index) else jnp.zeros((0,))
        factors = {f: jnp.prod(jnp.where(m, scales[:, None, None], 1.0), axis=0)
                   for f, m in self._scale_masks.items()}
        tissue = P.Tissue(base.tissue.mass, base.tissue.stiffness * factors["stiffness"],
                          base.tissue.damping * factors["damping"])
        params = P.Params(base.body, base.geometry, tissue, base.friction)
        for i, g in enumerate(self.groups):
            if g.kind == "parameter":
                params = P.set(params, g.name, v[i])
        return params

    def log_prior(self, v: Float[Array, "p"]) -> Float[Array, ""]:
        """Sum of the Gaussian prior terms -0.5 ((value - mean) / sd)^2 (0 without priors)."""
        terms = [-0.5 * ((v[i] - g.prior[0]) / g.prior[1]) ** 2
                 for i, g in enumerate(self.groups) if g.prior is not None]
        return sum(terms, jnp.zeros(()))

    def describe(self) -> list[dict]:
        return [{"name": g.name, "kind": g.kind, "unit": g.unit, "transform": "log" if g.positive else "identity",
                 "bounds": g.bounds, "prior": g.prior} for g in self.groups]
