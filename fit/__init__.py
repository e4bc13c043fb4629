"""fit: identification of stiffness and damping groups from recorded sway.

``fit(objective, free, solver)`` fits the free quantities (:mod:`fit.free`) of an objective
(:class:`TrajectoryObjective` of a release, :class:`StochasticObjective` of spontaneous sway)
with a solver value (:mod:`fit.solvers`, optimistix, optax) and returns a :class:`FitResult`;
``fit_trace`` and ``fit_batch`` fit recorded traces by name.  See ``docs/fitting.md``.
"""

import stance_jax  # noqa: F401  (float64)

from .api import (OBJECTIVES as OBJECTIVES, fit_batch as fit_batch, fit_trace as fit_trace,
                  passive_stiffness_prior as passive_stiffness_prior)
from .core import fit as fit
from .free import (Bounded as Bounded, ControlGain as ControlGain, FitError as FitError,
                   Identity as Identity, Log as Log, LogBounded as LogBounded, NoiseCorner as NoiseCorner,
                   Normal as Normal, Nuisance as Nuisance, Parameter as Parameter, Scale as Scale)
from .groups import ParameterSpace as ParameterSpace
from .names import parse_free as parse_free
from .objective import (AbstractLeastSquaresObjective as AbstractLeastSquaresObjective,
                        AbstractObjective as AbstractObjective, Linearisation as Linearisation)
from .result import FitResult as FitResult, NotConvergedError as NotConvergedError, compare as compare
from .solvers import (RESULTS as RESULTS, AbstractFitSolver as AbstractFitSolver, FisherScoring as FisherScoring,
                      Optax as Optax, Optimistix as Optimistix, levenberg_marquardt as levenberg_marquardt)
from .stochastic import (LowPassNoise as LowPassNoise, StochasticData as StochasticData,
                         StochasticObjective as StochasticObjective, WhiteNoise as WhiteNoise)
from .trajectory import TrajectoryData as TrajectoryData, TrajectoryObjective as TrajectoryObjective
