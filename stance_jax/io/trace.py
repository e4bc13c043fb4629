"""The common result of every reader: a uniformly sampled sagittal sway angle, and the stimulus
of a perturbed-stance recording when it has one."""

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
class Trace:
    """A sway-angle recording, uniformly sampled, in SI units.

    ``time_s`` starts at the first retained sample; ``angle_rad`` is the sagittal sway angle
    about the ankles (forward positive); ``source`` names the file; ``metadata`` records how
    the angle was obtained (format, resampling, filtering, subject height and mass, ...);
    ``stimulus`` is the recording's known stimulus, one value per angle sample, or None.
    """

    time_s: np.ndarray
    angle_rad: np.ndarray
    source: str
    metadata: dict = dataclasses.field(default_factory=dict)
    stimulus: StimulusRecord | None = None

    def __post_init__(self):
        if self.stimulus is not None and len(self.stimulus.values) != len(self.angle_rad):
            raise TraceError(
                f"{self.source}: stimulus column {self.stimulus.column!r} has "
                f"{len(self.stimulus.values)} samples, the angle {len(self.angle_rad)}; "
                "expected one stimulus value per angle sample"
            )

    @property
    def sample_rate(self) -> float:
        return float((len(self.time_s) - 1) / (self.time_s[-1] - self.time_s[0]))
