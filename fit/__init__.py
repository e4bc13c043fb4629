"""fit: identification of stiffness and damping groups from recorded sway.

``fit(objective, free, solver)`` fits the free quantities (:mod:`fit.free`) of an objective
(:class:`TrajectoryObjective` of a release, :class:`StochasticObjective` of spontaneous sway)
with a solver value (:mod:`fit.solvers`, optimistix, optax) and returns a :class:`FitResult`;
``fit_trace`` and ``fit_batch`` fit recorded traces, free quantities given as values too
(``stance fit --free NAME,...`` is the command line's grammar of their names).
See ``docs/fitting.md``.
"""

import stance_jax  # noqa: F401  (float64)

from .active import passive_stiffness_prior as passive_stiffness_prior
from .api import OBJECTIVES as OBJECTIVES
from .api import fit_batch as fit_batch
from .api import fit_trace as fit_trace
from .core import fit as fit
from .free import Bounded as Bounded
from .free import ControlGain as ControlGain
from .free import FitError as FitError
from .free import Flat as Flat
from .free import Identity as Identity
from .free import Log as Log
from .free import LogBounded as LogBounded
from .free import LogNormal as LogNormal
from .free import NoiseCorner as NoiseCorner
from .free import Normal as Normal
from .free import Nuisance as Nuisance
from .free import Parameter as Parameter
from .free import Scale as Scale
from .groups import ParameterSpace as ParameterSpace
from .objective import AbstractLeastSquaresObjective as AbstractLeastSquaresObjective
from .objective import AbstractObjective as AbstractObjective
from .objective import Linearisation as Linearisation
from .result import FitResult as FitResult
from .result import NotConvergedError as NotConvergedError
from .result import compare as compare
from .solvers import RESULTS as RESULTS
from .solvers import AbstractFitSolver as AbstractFitSolver
from .solvers import FisherScoring as FisherScoring
from .solvers import Optax as Optax
from .solvers import Optimistix as Optimistix
from .solvers import levenberg_marquardt as levenberg_marquardt
from .stochastic import LowPassNoise as LowPassNoise
from .stochastic import StochasticData as StochasticData
from .stochastic import StochasticObjective as StochasticObjective
from .stochastic import WhiteNoise as WhiteNoise
from .trajectory import TrajectoryData as TrajectoryData
from .trajectory import TrajectoryObjective as TrajectoryObjective
