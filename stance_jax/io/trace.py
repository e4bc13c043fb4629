"""The common result of every reader: a uniformly sampled sagittal sway angle."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Trace:
    """A sway-angle recording, uniformly sampled, in SI units.

    ``time_s`` starts at the first retained sample; ``angle_rad`` is the sagittal sway angle
    about the ankles (forward positive); ``source`` names the file; ``metadata`` records how
    the angle was obtained (format, resampling, filtering, subject height and mass, ...).
    """

    time_s: np.ndarray
    angle_rad: np.ndarray
    source: str
    metadata: dict = dataclasses.field(default_factory=dict)

    @property
    def sample_rate(self) -> float:
        return float((len(self.time_s) - 1) / (self.time_s[-1] - self.time_s[0]))
