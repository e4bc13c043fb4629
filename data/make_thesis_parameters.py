"""Write ``thesis_parameters.json``: the thesis' parameter set, with units.

Values are transcribed from Appendix D of the thesis (the MATLAB global
parameter script), which agree with Table 4.4; the geometric ranges are
Table 3.3.  Run ``python data/make_thesis_parameters.py`` to regenerate.
"""

import json
import pathlib

UNITS = ("AB", "CD", "EF", "GH")

# Appendix D: anthropometry.
BODY = {
    "m": (75.0, "kg", "total body mass"),
    "h": (0.87, "m", "height of the centre of mass above the ankles"),
    "I_zz": (1.89, "kg m^2", "whole-body moment of inertia about the mass centre, sagittal"),
    "g": (9.81, "m/s^2", "gravitational acceleration"),
    "foot_height": (0.036, "m", "height of the ankle above the ground (Appendix D comment 'e')"),
}

# Appendix D: unit geometry (d, r in mm, alpha in degrees).
GEOMETRY = {
    "d": ((128.47, 74.47, 79.76, 58.37), "mm", "unit attachment distance AO from the ankle"),
    "r": ((21.2, 332.0, 32.5, 32.5), "mm", "unit attachment distance BO on the shank"),
    "alpha": ((26.88, 102.0, 55.0, 55.0), "deg", "unit angle at the ankle, (3.1)-(3.2)"),
    "rest_angle": ((0.0, 0.0, 0.0, 0.0), "deg",
                   "sway angle at which the unit has its natural length (thesis: 0)"),
}

# Appendix D / Table 4.4: tissue properties; sub-units a tendon, b muscle, c ligament.
TISSUE = {
    "m_a": ((0.054, 0.067 + 0.012, 0.084, 0.086), "kg", "tendon mass"),
    "m_b": ((0.129, 0.225 + 0.056, 0.034, 0.026), "kg", "muscle mass"),
    "m_c": ((0.004, 0.0, 0.005 + 0.031, 0.02 + 0.01 + 0.005), "kg", "ligament mass"),
    "k_a": ((43300.0, 364000.0 + 5710.0, 43300.0, 43600.0), "N/m", "tendon stiffness"),
    "k_b": ((460000.0, 440000.0 + 379000.0, 43300.0, 43300.0), "N/m", "muscle stiffness"),
    "k_c": ((142000.0, 0.0, 127000.0 + 70000.0, 70000.0 + 39100.0), "N/m", "ligament stiffness"),
    "c_a": ((48.35, 156.17 + 8.28, 60.31, 61.23), "N s/m", "tendon damping"),
    "c_b": ((243.60, 314.64 + 145.68, 38.37, 33.55), "N s/m", "muscle damping"),
    "c_c": ((23.83, 0.0, 25.20 + 46.58, 37.41 + 48.37 + 13.98), "N s/m", "ligament damping"),
}

# Section 5.5: ankle friction (5.1)-(5.2).
FRICTION = {
    "k_f": (0.01, "N s", "ankle friction coefficient, tau_f = k_f l cos(alpha) alpha_dot"),
    "friction_lever": (0.906, "m", "l, CoM height above the ground (h + foot_height)"),
}

# Table 3.3: literature ranges of the geometry.
RANGES = {
    "d": (((110.0, 128.47), (36.10, 74.47), (71.61, 79.76), (47.23, 58.37)), "mm"),
    "r": (((21.20, 34.90), (332.0, 467.0), (19.10, 32.50), (19.10, 32.50)), "mm"),
    "alpha": (((26.88, 54.66), (102.0, 152.0), (55.0, 75.0), (55.0, 75.0)), "deg"),
}


def _round(x):
    return round(x, 10)


def build():
    parameters = {}
    for name, (value, unit, text) in BODY.items():
        parameters[name] = {"value": value, "unit": unit, "description": text}
    for group in (GEOMETRY, TISSUE):
        for stem, (values, unit, text) in group.items():
            for unit_name, value in zip(UNITS, values):
                parameters[f"{stem}_{unit_name}"] = {
                    "value": _round(value), "unit": unit, "description": f"{text}, unit {unit_name}"}
    for name, (value, unit, text) in FRICTION.items():
        parameters[name] = {"value": value, "unit": unit, "description": text}
    ranges = {}
    for stem, (bounds, unit) in RANGES.items():
        for unit_name, (low, high) in zip(UNITS, bounds):
            ranges[f"{stem}_{unit_name}"] = {"min": low, "max": high, "unit": unit}
    return {
        "description": "Parameters of the 2x4 nine-element ankle model, thesis defaults.",
        "source": "Quiet-stance thesis, Appendix D (equal to Table 4.4); ranges from Table 3.3.",
        "parameters": parameters,
        "ranges_table_3_3": ranges,
    }


if __name__ == "__main__":
    path = pathlib.Path(__file__).with_name("thesis_parameters.json")
    path.write_text(json.dumps(build(), indent=2) + "\n")
    print(f"wrote {path}")
