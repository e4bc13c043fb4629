"""The free quantities of a fit together: unconstrained coordinates, values, parameters, priors.

:class:`ParameterSpace` holds the free quantities of :mod:`fit.free` in order; a vector ``u``
holds their unconstrained coordinates, ``v = to_values(u)`` their values, and ``apply(base, v)``
the model parameters at those values (traceable, vmappable).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from stance_jax.model import params as P

from .free import AbstractFree, FitError, Normal, Scale


class ParameterSpace:
    """The free quantities of a fit: maps unconstrained ``u`` to values and values into
    ``Params``."""

    def __init__(self, groups: Sequence):
        not_free = [g for g in groups if not isinstance(g, AbstractFree)]
        if not_free:
            raise FitError(
                f"{not_free[0]!r} is not a free quantity: expected Scale(...), "
                "Parameter(...), ControlGain(...), NoiseCorner() or Nuisance(...) "
                "from fit"
            )
        names = [g.name for g in groups]
        if len(set(names)) != len(names):
            raise FitError(f"free groups repeat a name: {names}")
        if not groups:
            raise FitError("no free quantities: give at least one (e.g. Scale('stiffness'))")
        self.groups = tuple(groups)
        self.names = tuple(names)
        # scales multiply first; a parameter given by value is then set over them
        self._order = sorted(range(len(groups)), key=lambda i: not isinstance(groups[i], Scale))

    def __len__(self) -> int:
        return len(self.groups)

    def __eq__(
        self, other
    ) -> bool:  # a static field of the objectives: equal groups, one compilation
        return isinstance(other, ParameterSpace) and other.groups == self.groups

    def __hash__(self) -> int:
        return hash(self.groups)

    def __repr__(self) -> str:  # exact and address-free: part of an exported program's key
        return f"ParameterSpace({list(self.groups)!r})"

    def index(self, name: str) -> int:
        return self.names.index(name)

    def default_start(self, base: P.Params) -> dict[str, float]:
        """Start values (each quantity's default), moved inside their bounds where needed."""
        out = {g.name: g.default_start(base) for g in self.groups}
        for g in self.groups:
            if g.bounds is not None and not g.bounds[0] < out[g.name] < g.bounds[1]:
                lo, hi = g.bounds
                out[g.name] = math.sqrt(lo * hi) if g.positive else 0.5 * (lo + hi)
        return out

    def check_start(self, names, also: Sequence[str] = ()) -> None:
        """:class:`FitError` unless every name of ``names`` is free (or one of ``also``)."""
        unknown = [k for k in names if k not in self.names and k not in also]
        if unknown:
            raise FitError(
                f"start value(s) for {unknown}, which are not free ({', '.join(self.names)})"
            )

    def to_internal(self, values: Mapping[str, float]) -> Float[Array, " p"]:
        self.check_start(values)
        return jnp.asarray([g.to_internal(values[g.name]) for g in self.groups])

    def to_values(self, u: Float[Array, " p"]) -> Float[Array, " p"]:
        return jnp.stack([g.to_value(u[i]) for i, g in enumerate(self.groups)])

    def as_dict(self, v) -> dict[str, float]:
        return {n: float(x) for n, x in zip(self.names, np.asarray(v))}

    def value(self, v: Float[Array, " p"], name: str, default):
        return v[self.index(name)] if name in self.names else default

    def apply(self, base: P.Params, v: Float[Array, " p"]) -> P.Params:
        """``base`` with the scales multiplied in and the single parameters set (traceable)."""
        params = base
        for i in self._order:
            params = self.groups[i].apply(params, v[i])
        return params

    def log_prior(self, v: Float[Array, " p"], base: P.Params | None = None) -> Float[Array, ""]:
        """Sum of the prior terms, e.g. Gaussian -0.5 ((value - mean) / sd)^2 (0 without priors), in
        a fit on ``base`` (a prior stated per body reads it: :class:`fit.active.PassivePrior`)."""
        terms = [
            g.prior.log_density_on(v[i], base)
            for i, g in enumerate(self.groups)
            if g.prior is not None
        ]
        return sum(terms, jnp.zeros(()))

    def describe(self) -> list[dict]:
        return [
            {
                "name": g.name,
                "kind": g.kind,
                "unit": g.unit,
                "transform": "log" if g.positive else "identity",
                "bounds": g.bounds,
                "prior": (g.prior.mean, g.prior.sd) if isinstance(g.prior, Normal) else None,
            }
            for g in self.groups
        ]
