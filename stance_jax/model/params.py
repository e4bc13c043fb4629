"""Parameter pytrees of the ankle model, their file format and their validation.

All values are SI (metres, radians, kilograms, seconds) inside.  The parameter file is
JSON with one entry ``{"value": ..., "unit": ...}`` per flat name (``k_b_CD``,
``alpha_AB``, ``m``, ...); angles carry their unit explicitly (``deg`` or ``rad``) and
lengths may be given in ``mm`` or ``m``.  The thesis defaults (Appendix D, equal to
Table 4.4) live in ``data/thesis_parameters.json``.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Mapping
from importlib import resources

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..io.files import read_json, write_text_atomic
from .names import (
    BODY_NAMES,
    GEOMETRY_STEMS,
    PARAMETER_NAMES,
    SUBUNITS,
    TISSUE_STEMS,
    UNITS,
    ParameterError,
    split_name,
)

ANGLE_SIGN = np.array([-1.0, 1.0, 1.0, 1.0])
"""Unit AB uses cos(alpha - alpha_1) (3.1); CD, EF and GH use cos(alpha + alpha_i) (3.2)."""

_UNIT_FACTORS = {
    "kg": 1.0,
    "m": 1.0,
    "mm": 1e-3,
    "kg m^2": 1.0,
    "m/s^2": 1.0,
    "N/m": 1.0,
    "N s/m": 1.0,
    "N s": 1.0,
    "rad": 1.0,
    "deg": math.pi / 180.0,
}
_EXPECTED_UNITS = {
    "m": ("kg",),
    "h": ("m", "mm"),
    "I_zz": ("kg m^2",),
    "g": ("m/s^2",),
    "foot_height": ("m", "mm"),
    "d": ("m", "mm"),
    "r": ("m", "mm"),
    "alpha": ("deg", "rad"),
    "rest_angle": ("deg", "rad"),
    "m_a": ("kg",),
    "m_b": ("kg",),
    "m_c": ("kg",),
    "k_a": ("N/m",),
    "k_b": ("N/m",),
    "k_c": ("N/m",),
    "c_a": ("N s/m",),
    "c_b": ("N s/m",),
    "c_c": ("N s/m",),
    "k_f": ("N s",),
    "friction_lever": ("m", "mm"),
}
_SI_UNITS = {
    stem: units[0] if units[0] not in ("mm", "deg") else {"mm": "m", "deg": "rad"}[units[0]]
    for stem, units in _EXPECTED_UNITS.items()
}


class Body(eqx.Module):
    """Anthropometry: mass ``m``, CoM height above the ankles ``h``, inertia ``I_zz``."""

    m: Float[Array, ""]
    h: Float[Array, ""]
    I_zz: Float[Array, ""]
    g: Float[Array, ""]
    foot_height: Float[Array, ""]

    @property
    def inertia(self) -> Float[Array, ""]:
        """Per-shank inertia I-bar = (h^2 m + I_zz) / 2, as Appendix D computes it."""
        return 0.5 * (self.h**2 * self.m + self.I_zz)

    @property
    def gravity_coefficient(self) -> Float[Array, ""]:
        """Per-shank gravity coefficient g-bar = m g h / 2 of (3.8)."""
        return 0.5 * self.m * self.g * self.h


class Geometry(eqx.Module):
    """Unit geometry of Figure 3.4, one entry per unit (AB, CD, EF, GH).

    ``rest_angle`` is the sway angle at which a unit has its natural length; the thesis
    takes it as zero for every unit, which makes alpha = 0 an equilibrium.
    """

    d: Float[Array, "4"]
    r: Float[Array, "4"]
    alpha: Float[Array, "4"]
    rest_angle: Float[Array, "4"]


class Tissue(eqx.Module):
    """Mass, stiffness and damping of each sub-unit: rows AB..GH, columns a, b, c."""

    mass: Float[Array, "4 3"]
    stiffness: Float[Array, "4 3"]
    damping: Float[Array, "4 3"]


class Friction(eqx.Module):
    """Ankle friction (5.1)-(5.2): tau_f = k_f * l * cos(alpha) * alpha_dot per shank."""

    k_f: Float[Array, ""]
    lever: Float[Array, ""]


class Params(eqx.Module):
    """All parameters of the model, as one pytree."""

    body: Body
    geometry: Geometry
    tissue: Tissue
    friction: Friction

    def scaled(self, stiffness_scale=1.0, damping_scale=1.0) -> Params:
        """Multiply every tissue stiffness and every tissue damping (the thesis' "% of K_o")."""
        tissue = Tissue(
            self.tissue.mass,
            self.tissue.stiffness * stiffness_scale,
            self.tissue.damping * damping_scale,
        )
        return eqx.tree_at(lambda p: p.tissue, self, tissue)

    def to_dict(self) -> dict[str, float]:
        """Flat ``{name: SI value}`` mapping, names as the parameter file spells them."""
        return {name: float(get(self, name)) for name in PARAMETER_NAMES}


def _locate(params: Params, name: str):
    """Return (getter of the leaf holding ``name``, index into it or None)."""
    stem, unit = split_name(name)
    if stem in BODY_NAMES:
        return (lambda p: getattr(p.body, stem)), None
    if stem == "k_f":
        return (lambda p: p.friction.k_f), None
    if stem == "friction_lever":
        return (lambda p: p.friction.lever), None
    if stem in GEOMETRY_STEMS:
        return (lambda p: getattr(p.geometry, stem)), unit
    quantity, sub = stem.split("_")
    field = {"m": "mass", "k": "stiffness", "c": "damping"}[quantity]
    return (lambda p: getattr(p.tissue, field)), (unit, SUBUNITS.index(sub))


def get(params: Params, name: str) -> Float[Array, ""]:
    """The SI value of one named parameter (``"k_b_CD"``, ``"m"``, ...)."""
    leaf, index = _locate(params, name)
    value = leaf(params)
    return value if index is None else value[index]


def set(params: Params, name: str, value) -> Params:  # noqa: A001 - mirrors ``get``
    """A copy of ``params`` with one named parameter replaced (traceable in ``value``)."""
    leaf, index = _locate(params, name)
    if index is None:
        return eqx.tree_at(leaf, params, jnp.asarray(value, dtype=jnp.float64))
    return eqx.tree_at(leaf, params, leaf(params).at[index].set(value))


def from_dict(values: Mapping[str, float]) -> Params:
    """Build ``Params`` from a complete flat mapping of SI values."""
    missing = [n for n in PARAMETER_NAMES if n not in values]
    unknown = [n for n in values if n not in PARAMETER_NAMES]
    if missing or unknown:
        raise ParameterError(f"parameter set: missing {missing}, unknown {unknown}")

    def f(name):
        return jnp.asarray(float(values[name]), dtype=jnp.float64)

    def per_unit(stem):
        return jnp.asarray([float(values[f"{stem}_{u}"]) for u in UNITS], dtype=jnp.float64)

    def table(quantity):
        return jnp.stack([per_unit(f"{quantity}_{s}") for s in SUBUNITS], axis=1)

    return Params(
        body=Body(*(f(n) for n in BODY_NAMES)),
        geometry=Geometry(*(per_unit(s) for s in GEOMETRY_STEMS)),
        tissue=Tissue(table("m"), table("k"), table("c")),
        friction=Friction(f("k_f"), f("friction_lever")),
    )


def _parse_entry(source: str, name: str, entry) -> float:
    stem, _ = split_name(name)
    if isinstance(entry, Mapping):
        if "value" not in entry or "unit" not in entry:
            raise ParameterError(f"{source}: parameter {name!r} needs 'value' and 'unit'")
        value, unit = entry["value"], entry["unit"]
    else:
        raise ParameterError(f"{source}: parameter {name!r} must be {{'value': ..., 'unit': ...}}")
    expected = _EXPECTED_UNITS[stem]
    if unit not in expected:
        raise ParameterError(
            f"{source}: parameter {name!r} has unit {unit!r}; expected one of {list(expected)}"
        )
    number = _as_float(value)
    if isinstance(value, bool) or not math.isfinite(number):
        raise ParameterError(
            f"{source}: parameter {name!r} has value {value!r:.40}; expected a finite number"
        )
    return number * _UNIT_FACTORS[unit]


def _as_float(value) -> float:
    """``value`` as a float if it is a JSON number; NaN otherwise, and infinity for an integer too
    large for a float."""
    if not isinstance(value, (int, float)):
        return math.nan
    try:
        return float(value)
    except OverflowError:  # 10**400 in the file
        return math.inf


def load(path: str | pathlib.Path) -> Params:
    """Read and validate a parameter file (JSON, see the module docstring)."""
    document = read_json(path, "parameter file", ParameterError)
    entries = document.get("parameters") if isinstance(document, Mapping) else None
    if not isinstance(entries, Mapping):
        raise ParameterError(f"{path}: expected a top-level object with a 'parameters' object")
    missing = [n for n in PARAMETER_NAMES if n not in entries]
    unknown = [n for n in entries if n not in PARAMETER_NAMES]
    if unknown:
        raise ParameterError(f"{path}: unknown parameter(s) {unknown}")
    if missing:
        raise ParameterError(f"{path}: missing parameter(s) {missing}")
    params = from_dict({n: _parse_entry(str(path), n, entries[n]) for n in PARAMETER_NAMES})
    validate(params, source=str(path))
    return params


def save(params: Params, path: str | pathlib.Path, *, overwrite: bool = False) -> None:
    """Write ``params`` as a parameter file in SI units (refuses to overwrite unless asked)."""
    entries = {}
    for name, value in params.to_dict().items():
        stem, _ = split_name(name)
        entries[name] = {"value": value, "unit": _SI_UNITS[stem]}
    write_text_atomic(
        path, json.dumps({"parameters": entries}, indent=2) + "\n", overwrite=overwrite
    )


def data_file(name: str) -> pathlib.Path:
    """A file of the project's ``data/`` folder: installed as ``stance_jax.data``, or beside
    the package in a source checkout that was not installed."""
    try:
        return pathlib.Path(str(resources.files("stance_jax.data") / name))
    except ModuleNotFoundError:
        return pathlib.Path(__file__).resolve().parents[2] / "data" / name


def thesis_parameters() -> Params:
    """The thesis parameter set (Appendix D = Table 4.4), loaded from
    ``data/thesis_parameters.json``."""
    return load(data_file("thesis_parameters.json"))


def thesis_ranges() -> dict[str, tuple[float, float]]:
    """Table 3.3 literature ranges of the geometry, ``{name: (min, max)}`` in SI units."""
    ranges = json.loads(data_file("thesis_parameters.json").read_text())["ranges_table_3_3"]
    return {
        name: (r["min"] * _UNIT_FACTORS[r["unit"]], r["max"] * _UNIT_FACTORS[r["unit"]])
        for name, r in ranges.items()
    }


def _numpy_values(params: Params) -> dict[str, float]:
    """``params.to_dict()`` read with numpy only (no JAX operation, so nothing is staged under
    ``jit``)."""
    out = {}
    for name in PARAMETER_NAMES:
        leaf, index = _locate(params, name)
        value = np.asarray(leaf(params))
        out[name] = float(value if index is None else value[index])
    return out


def is_concrete(params: Params) -> bool:
    """True unless a leaf of ``params`` is being traced (under ``jit``, ``vmap`` or ``grad``)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(params))


def validate(
    params: Params, *, angle_range: tuple[float, float] = (-0.5, 0.5), source: str = "parameters"
) -> None:
    """Raise ``ParameterError`` naming the first impossible value and what was expected.

    Checks that every value is finite; positive body mass, heights, inertia and tendon masses;
    non-negative tissue masses, stiffnesses, dampings and friction; and that every unit length
    (3.1)-(3.2) is real and positive for sway angles in ``angle_range`` (radians).
    """
    values = _numpy_values(params)
    for name, value in values.items():
        if not math.isfinite(value):
            raise ParameterError(f"{source}: {name} = {value!r} must be finite")
    for name in ("m", "h", "I_zz", "g"):
        if not values[name] > 0:
            raise ParameterError(
                f"{source}: {name} = {values[name]!r} must be positive (expected > 0)"
            )
    for name, value in values.items():
        stem, _ = split_name(name)
        if stem in ("d", "r", "m_a") and not value > 0:
            raise ParameterError(f"{source}: {name} = {value!r} must be positive (expected > 0)")
        if stem in TISSUE_STEMS + ("k_f", "friction_lever", "foot_height") and not value >= 0:
            raise ParameterError(
                f"{source}: {name} = {value!r} must not be negative (expected >= 0)"
            )
    g = params.geometry
    angles = np.linspace(*angle_range, 201)[:, None]
    d, r = np.asarray(g.d), np.asarray(g.r)
    squared = d**2 + r**2 - 2 * d * r * np.cos(angles + ANGLE_SIGN * np.asarray(g.alpha))
    rest = (
        d**2
        + r**2
        - 2 * d * r * np.cos(np.asarray(g.rest_angle) + ANGLE_SIGN * np.asarray(g.alpha))
    )
    for i, unit in enumerate(UNITS):
        if not (np.all(squared[:, i] > 1e-12) and rest[i] > 1e-12):
            raise ParameterError(
                f"{source}: unit {unit} (d={d[i]!r} m, r={r[i]!r} m, alpha={float(g.alpha[i])!r} "
                f"rad) has no real positive length for sway angles in {angle_range} rad"
            )
