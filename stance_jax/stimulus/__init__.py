"""Stimuli as values: signals (:mod:`~stance_jax.stimulus.signals`) carried by the three kinds
of input (:mod:`~stance_jax.stimulus.kinds`): an external torque, a support-surface tilt and a
visual-surround tilt.  ``docs/stimuli.md`` gives their equations and spectra."""

from .kinds import KINDS as KINDS
from .kinds import AbstractStimulus as AbstractStimulus
from .kinds import ExternalTorque as ExternalTorque
from .kinds import SurfaceTilt as SurfaceTilt
from .kinds import VisualTilt as VisualTilt
from .kinds import from_record as from_record
from .multisine import Multisine as Multisine
from .multisine import schroeder_phases as schroeder_phases
from .sequences import ternary_m_sequence as ternary_m_sequence
from .signals import PRTS as PRTS
from .signals import AbstractSignal as AbstractSignal
from .signals import RecordedSignal as RecordedSignal
