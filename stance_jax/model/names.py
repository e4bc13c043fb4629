"""The model's vocabulary, in one place: units, tissues, parameter and state names.

A parameter is spelled as in the parameter file: a body or friction name (``m``, ``k_f``), or a
stem and a unit, ``<stem>_<unit>`` (``d_AB``, ``k_b_CD``: the muscle (b) stiffness of unit CD).
"""

from __future__ import annotations

UNITS = ("AB", "CD", "EF", "GH")
"""The four units of each ankle (Figure 3.4): anterior, posterior (calf), lateral, medial."""
SUBUNITS = ("a", "b", "c")
"""Sub-units of each unit: a tendon, b muscle, c ligament (Figure 3.5)."""
TISSUE_NAMES = {"a": "tendon", "b": "muscle", "c": "ligament"}
QUANTITY_NAMES = {"m": "mass", "k": "stiffness", "c": "damping"}

BODY_NAMES = ("m", "h", "I_zz", "g", "foot_height")
GEOMETRY_STEMS = ("d", "r", "alpha", "rest_angle")
TISSUE_STEMS = tuple(f"{q}_{s}" for q in QUANTITY_NAMES for s in SUBUNITS)
FRICTION_NAMES = ("k_f", "friction_lever")
PARAMETER_NAMES = (
    BODY_NAMES
    + tuple(f"{stem}_{u}" for stem in GEOMETRY_STEMS for u in UNITS)
    + tuple(f"{stem}_{u}" for stem in TISSUE_STEMS for u in UNITS)
    + FRICTION_NAMES
)
"""Every parameter, as the parameter file spells it."""

_COORDINATES = ("alpha",) + tuple(f"x_{leg}_{u}" for leg in "lr" for u in UNITS)
STATE_NAMES = _COORDINATES + tuple(f"{name}_dot" for name in _COORDINATES)
"""The 18 states of the full model (3.15): alpha, the tendon coordinates, their rates."""


class ParameterError(ValueError):
    """A parameter value, name or file is invalid; the message says which and why."""


def split_name(name: str) -> tuple[str, int | None]:
    """``(stem, unit index)`` of a parameter name; the index is None for body and friction names."""
    if name in BODY_NAMES or name in FRICTION_NAMES:
        return name, None
    stem, _, unit = name.rpartition("_")
    if unit in UNITS and (stem in GEOMETRY_STEMS or stem in TISSUE_STEMS):
        return stem, UNITS.index(unit)
    raise ParameterError(
        f"unknown parameter name {name!r}; expected one of: {', '.join(PARAMETER_NAMES)}"
    )


def describe_parameter(name: str) -> tuple[str, str]:
    """``(group, kind)``: group ``body`` or a unit; kind ``m``/``h``/``I_zz``,
    ``d``/``r``/``alpha``, or ``<tendon|muscle|ligament> <mass|stiffness|damping>``."""
    stem, unit = split_name(name)
    if unit is None:
        return "body", name
    if stem in GEOMETRY_STEMS:
        return UNITS[unit], stem
    quantity, sub = stem.split("_")
    return UNITS[unit], f"{TISSUE_NAMES[sub]} {QUANTITY_NAMES[quantity]}"
