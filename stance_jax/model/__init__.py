"""The ankle model: parameters, geometry, the full and quasi-static models, equilibrium, inputs.

Models are values with one interface (:class:`AbstractAnkleModel`): :class:`FullModel` (the
18-state reduced dynamics (3.15)) and :class:`QuasiStaticModel` (tendon modes folded into each
unit, 2 states); :class:`Auto` lets sweeps and fits choose between them after a check;
:class:`ClosedLoop` puts a controller (:class:`Passive`, :class:`DelayedPD`, default gains
:data:`DEFAULT_PD`) around either.
"""

from .base import AbstractAnkleModel as AbstractAnkleModel
from .base import Auto as Auto
from .conditions import CONDITIONS as CONDITIONS
from .conditions import Condition as Condition
from .conditions import condition as condition
from .control import DEFAULT_PD as DEFAULT_PD
from .control import AbstractController as AbstractController
from .control import ClosedLoop as ClosedLoop
from .control import DelayedPD as DelayedPD
from .control import Passive as Passive
from .full import FullModel as FullModel
from .inputs import ConstantTorque as ConstantTorque
from .inputs import TabulatedTorque as TabulatedTorque
from .inputs import ZeroTorque as ZeroTorque
from .names import PARAMETER_NAMES as PARAMETER_NAMES
from .names import ParameterError as ParameterError
from .params import Params as Params
from .params import load as load
from .params import save as save
from .params import thesis_parameters as thesis_parameters
from .perturbation import AbstractPerturbation as AbstractPerturbation
from .perturbation import NoisePerturbation as NoisePerturbation
from .perturbation import ThesisPerturbation as ThesisPerturbation
from .perturbation import band_limited_noise as band_limited_noise
from .perturbation import thesis_perturbation as thesis_perturbation
from .quasistatic import QuasiStaticModel as QuasiStaticModel
