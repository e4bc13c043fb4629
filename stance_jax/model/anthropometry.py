"""The subject's own body: the thesis body scaled to a subject's mass, height and sex.

:func:`subject_params` scales the thesis body (Appendix D: m = 75 kg, h = 0.87 m, I_zz = 1.89
kg m^2) to a :class:`SubjectBody` (``docs/subjects.md``):

* ``m`` = the subject's mass;
* ``h = (f_com - f_ankle) H``, the whole-body CoM height less the ankle height, as fractions of
  the stature H (``f_com`` = :data:`COM_FRACTION` = 0.55, which the force-plate reader's angle
  uses too; ``f_ankle`` = :data:`ANKLE_FRACTION` = 0.039, Winter 2009, Fig. 4.1), or the CoM
  height the recording measured (markers; the reader's own);
* ``I_zz`` scales as m H^2 from the base's own;
* the unit attachment distances ``d``, ``r`` and ``foot_height`` scale as H (Winter's foot length
  0.152 H: lengths of one body scale together), ``friction_lever = h + foot_height``;
* the tissue parameters and the unit angles stay the base's.

H of the base is the stature that reproduces its ``h`` (1.7025 m for the thesis), so the thesis
subject gives back the thesis body.  Scaling the lever arms by s = H / H_base scales every unit's
length change and moment arm by s: the passive ankle stiffness scales as s^2 (at equal tissue
stiffness), m g h as m H.

Sex: de Leva's (1996, J Biomech 29:1223, Table 4) segments stacked upright put the whole-body CoM
at 0.553 H (women) and 0.570 H (men); ``f_com`` keeps 0.55 as the mean of the two and takes their
ratio from de Leva (0.5414 H women, 0.5586 H men).  Every other fraction is sex-neutral.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from .names import ParameterError
from .params import Params, thesis_parameters

COM_FRACTION = 0.55
"""Centre-of-mass height as a fraction of body height (standing adult)."""
ANKLE_FRACTION = 0.039
"""Ankle (lateral malleolus) height as a fraction of body height (Winter, *Biomechanics and
Motor Control of Human Movement*, 4th ed., 2009, Fig. 4.1)."""
MASS_RANGE_KG = (15.0, 300.0)
HEIGHT_RANGE_M = (0.9, 2.5)
HEIGHTS_FILE = "heights_m.tsv"
"""The force-plate reader's table of subject heights beside the recordings (docs/io.md)."""
SEXES = (None, "female", "male")
HEIGHT_SOURCES = {HEIGHTS_FILE: HEIGHTS_FILE, "height_m": "given"}
"""The force-plate reader's ``height_source`` in the words of :attr:`SubjectBody.source`."""
DE_LEVA = {
    # segment: (copies, length mm F, M; mass % F, M; CoM % from the upper end F, M), Table 4
    "head": (1, 200.2, 203.3, 6.68, 6.94, 58.94, 59.76),
    "trunk": (1, 529.3, 531.9, 42.57, 43.46, 41.51, 44.86),
    "upper arm": (2, 275.1, 281.7, 2.55, 2.71, 57.54, 57.72),
    "forearm": (2, 264.3, 268.9, 1.38, 1.62, 45.59, 45.74),
    "hand": (2, 78.0, 86.2, 0.56, 0.61, 74.74, 79.00),
    "thigh": (2, 368.5, 422.2, 14.78, 14.16, 36.12, 40.95),
    "shank": (2, 432.3, 434.0, 4.81, 4.33, 44.16, 44.59),
    "foot": (2, 228.3, 258.1, 1.29, 1.37, 40.14, 44.15),
}
"""de Leva (1996) Table 4, women then men: segment lengths (mm, at the mean statures of
:data:`DE_LEVA_STATURE_MM`), masses (% body mass) and CoM positions (% length from the upper
end; the foot's from the heel)."""
DE_LEVA_STATURE_MM = {"female": 1735.0, "male": 1741.0}
SHOULDER_FRACTION = 0.818
"""Shoulder joint height / stature (Winter 2009, Fig. 4.1): where the hanging arms start."""


def de_leva_com_fraction(sex: str) -> float:
    """Whole-body CoM height / stature of de Leva's segments stacked upright: ankle at
    ``ANKLE_FRACTION`` H, shank, thigh, trunk up from it, the head down from the vertex, the arms
    hanging from ``SHOULDER_FRACTION`` H, each foot's CoM at half the ankle height."""
    k = {"female": 0, "male": 1}[sex]
    stature = DE_LEVA_STATURE_MM[sex]
    rows = {
        name: (row[0], row[1 + k], row[3 + k], row[5 + k] / 100) for name, row in DE_LEVA.items()
    }
    tops = {"head": stature, "upper arm": SHOULDER_FRACTION * stature}
    tops["forearm"] = tops["upper arm"] - rows["upper arm"][1]
    tops["hand"] = tops["forearm"] - rows["forearm"][1]
    tops["shank"] = ANKLE_FRACTION * stature + rows["shank"][1]
    tops["thigh"] = tops["shank"] + rows["thigh"][1]
    tops["trunk"] = tops["thigh"] + rows["trunk"][1]
    heights = {n: tops[n] - c * length for n, (_, length, _, c) in rows.items() if n != "foot"}
    heights["foot"] = 0.5 * ANKLE_FRACTION * stature
    mass = sum(n * m for n, _, m, _ in rows.values())
    return sum(n * m * heights[name] for name, (n, _, m, _) in rows.items()) / mass / stature


_DE_LEVA_COM = {sex: de_leva_com_fraction(sex) for sex in ("female", "male")}
COM_FRACTIONS = {None: COM_FRACTION} | {
    sex: COM_FRACTION * f / (sum(_DE_LEVA_COM.values()) / 2) for sex, f in _DE_LEVA_COM.items()
}
"""Whole-body CoM height / stature by sex (module docstring)."""


RANGES = {"mass": (MASS_RANGE_KG, "kg"), "height": (HEIGHT_RANGE_M, "m")}
"""The masses and heights of a standing subject the readers accept."""


def check_range(what: str, value, source: str) -> float:
    """``value`` as a float, or ``ParameterError`` naming it when it is outside ``RANGES[what]``."""
    (low, high), unit = RANGES[what]
    number = float(value) if isinstance(value, (int, float)) else math.nan
    if not low <= number <= high:
        raise ParameterError(
            f"subject {what} {value!r} {unit} ({source}): expected {low:g} to {high:g} {unit}"
        )
    return number


@dataclasses.dataclass(frozen=True)
class SubjectBody:
    """A subject's mass (kg), stature (m), sex (None, "female", "male"), where they came from
    (``source``: "force plates + heights_m.tsv", "given", ...) and, where the recording measured
    it, the CoM height above the ankles (m; None: from the stature)."""

    mass_kg: float
    height_m: float
    sex: str | None = None
    source: str = "given"
    com_height_m: float | None = None

    def __post_init__(self):
        check_range("mass", self.mass_kg, self.source)
        check_range("height", self.height_m, self.source)
        if self.sex not in SEXES:
            raise ParameterError(f"subject sex {self.sex!r}: expected None, 'female' or 'male'")
        h = self.com_height_m
        if h is not None and not (math.isfinite(h) and 0.25 * self.height_m < h < self.height_m):
            raise ParameterError(
                f"subject CoM height {h!r} m ({self.source}): expected a quarter to all of the "
                f"height {self.height_m:g} m"
            )

    @property
    def com_height(self) -> float:
        """CoM height above the ankles (m): the measured one, else (f_com - f_ankle) H."""
        if self.com_height_m is not None:
            return float(self.com_height_m)
        return (COM_FRACTIONS[self.sex] - ANKLE_FRACTION) * self.height_m


def reference_body(params: Params, source: str = "thesis") -> SubjectBody:
    """The sex-neutral body of ``params`` itself: its mass, the stature of its ``h``."""
    return SubjectBody(float(params.body.m), stature_of(float(params.body.h)), None, source)


def stature_of(com_height_m: float, sex: str | None = None) -> float:
    """The stature (m) whose tabulated CoM height above the ankles is ``com_height_m``."""
    return float(com_height_m) / (COM_FRACTIONS[sex] - ANKLE_FRACTION)


def subject_params(base: Params, body: SubjectBody) -> Params:
    """``base`` with the body of ``body`` (module docstring): m, h, I_zz ~ m H^2, d, r and
    foot_height ~ H, friction lever h + foot_height; tissue and angles unchanged."""
    b, g = base.body, base.geometry
    s = body.height_m / stature_of(float(b.h))
    m, h = jnp.asarray(float(body.mass_kg)), jnp.asarray(body.com_height)
    foot = b.foot_height * s
    return dataclasses.replace(
        base,
        body=dataclasses.replace(b, m=m, h=h, I_zz=b.I_zz * (m / b.m) * s**2, foot_height=foot),
        geometry=dataclasses.replace(g, d=g.d * s, r=g.r * s),
        friction=dataclasses.replace(base.friction, lever=h + foot),
    )


def describe(params: Params, source: str, body: SubjectBody | None = None) -> dict:
    """The JSON ``body`` of a fit on ``params``: ``{mass_kg, height_m, sex, mgh_Nm_per_rad,
    com_height_m, inertia_kg_m2, source}`` (the stature is the one reproducing ``h`` where no
    ``body`` gives it; ``inertia_kg_m2`` is I_zz, about the CoM)."""
    b = params.body
    m, h = float(b.m), float(b.h)
    return {
        "mass_kg": m,
        "height_m": body.height_m if body is not None else stature_of(h),
        "sex": body.sex if body is not None else None,
        "mgh_Nm_per_rad": m * float(b.g) * h,
        "com_height_m": h,
        "inertia_kg_m2": float(b.I_zz),
        "source": source,
    }


def body_of(trace, sex: str | None = None) -> SubjectBody | None:
    """The body ``trace.metadata`` knows: ``mass_kg`` with ``height_m``, or with the CoM height
    the markers measured (mocap, c3d: the stature from it by :func:`stature_of`); None where it
    lacks the mass or both heights.  The force-plate reader's ``com_height_m`` is the ``h`` its
    angle used, so the model takes it too."""
    metadata = getattr(trace, "metadata", None) or {}
    mass, height = metadata.get("mass_kg"), metadata.get("height_m")
    com = metadata.get("com_height_m")
    if mass is None or (height is None and com is None):
        return None
    plates = metadata.get("format") == "forceplate"
    parts = [
        "force plates" if plates and mass == metadata.get("mass_from_force_kg") else "given",
        HEIGHT_SOURCES.get(metadata.get("height_source"), "given")
        if height is not None
        else "CoM height from the markers",
    ]
    return SubjectBody(
        float(mass),
        float(height) if height is not None else stature_of(com, sex),
        sex,
        " + ".join(dict.fromkeys(parts)),
        None if com is None else float(com),
    )


def fit_body(base: Params | None, body: SubjectBody | None, trace) -> tuple[Params, dict]:
    """The parameters of a fit of ``trace`` and their :func:`describe`: ``base`` as given (source
    "given") without a ``body``; else ``base`` (None: the thesis) with the body ``body`` or, that
    None, :func:`body_of` ``trace``; the thesis where neither knows one (source "thesis")."""
    if base is not None and body is None:
        return base, describe(base, "given")
    base = thesis_parameters() if base is None else base
    body = body_of(trace) if body is None else body
    if body is None:
        return base, describe(base, "thesis")
    params = base if body == reference_body(base) else subject_params(base, body)
    return params, describe(params, body.source, body)
