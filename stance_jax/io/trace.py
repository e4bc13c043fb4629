"""The common result of every reader: a uniformly sampled sagittal sway angle, the stimulus of a
perturbed-stance recording when it has one, and each leg's plate when the recording has them."""

from __future__ import annotations

import dataclasses

import numpy as np

from .table import TraceError

STIMULUS_KINDS = ("torque", "surface", "visual")
"""External torque about the ankles (N m), support-surface tilt (rad), visual-surround tilt
(rad)."""


@dataclasses.dataclass(frozen=True)
class StimulusRecord:
    """A known stimulus sampled on its trace's time grid, in SI units.

    ``kind`` is one of :data:`STIMULUS_KINDS`; ``values`` are N m (torque) or rad (tilts), with
    the senses of ``shared/DESIGN.md``; ``column`` names the column they were read from.
    """

    kind: str
    values: np.ndarray
    column: str

    def __post_init__(self):
        if self.kind not in STIMULUS_KINDS:
            raise ValueError(
                f"stimulus column {self.column!r}: kind {self.kind!r}; expected one of "
                f"{STIMULUS_KINDS}"
            )

    @property
    def unit(self) -> str:
        return "N m" if self.kind == "torque" else "rad"


@dataclasses.dataclass(frozen=True)
class LegRecord:
    """One leg's force plate on its trace's time grid, in SI units (docs/legs.md).

    ``name`` is the plate's column prefix (``dominant``, ``paretic``, ...); ``vertical_force_n``
    the vertical ground reaction (N), ``cop_m`` the plate's AP centre of pressure (m, the plates'
    axis), ``ankle_torque_nm`` the ground reaction's torque about this leg's ankle, the torque on
    the shank positive toward forward lean (``shared/DESIGN.md``); ``columns`` the file's columns.
    """

    name: str
    vertical_force_n: np.ndarray
    cop_m: np.ndarray
    ankle_torque_nm: np.ndarray
    columns: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Trace:
    """A sway-angle recording, uniformly sampled, in SI units.

    ``time_s`` starts at the first retained sample; ``angle_rad`` is the sagittal sway angle
    about the ankles (forward positive); ``source`` names the file; ``metadata`` records how
    the angle was obtained (format, resampling, filtering, subject height and mass, ...);
    ``stimulus`` is the recording's known stimulus, one value per angle sample, or None;
    ``legs`` each leg's plate (:class:`LegRecord`) by name, empty unless read from force plates.
    """

    time_s: np.ndarray
    angle_rad: np.ndarray
    source: str
    metadata: dict = dataclasses.field(default_factory=dict)
    stimulus: StimulusRecord | None = None
    legs: dict[str, LegRecord] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        for leg in self.legs.values():
            for what in ("vertical_force_n", "cop_m", "ankle_torque_nm"):
                if len(getattr(leg, what)) != len(self.angle_rad):
                    raise TraceError(
                        f"{self.source}: leg {leg.name!r}: {what} has "
                        f"{len(getattr(leg, what))} samples, the angle {len(self.angle_rad)}; "
                        "expected one value per angle sample"
                    )
        if self.stimulus is not None and len(self.stimulus.values) != len(self.angle_rad):
            raise TraceError(
                f"{self.source}: stimulus column {self.stimulus.column!r} has "
                f"{len(self.stimulus.values)} samples, the angle {len(self.angle_rad)}; "
                "expected one stimulus value per angle sample"
            )

    @property
    def sample_rate(self) -> float:
        return float((len(self.time_s) - 1) / (self.time_s[-1] - self.time_s[0]))
