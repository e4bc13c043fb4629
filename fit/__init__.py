"""fit: identification of stiffness and damping groups from recorded sway (issue 5).

``fit_trace(trace, free=[...], objective="trajectory"|"stochastic", model=Auto(), method=None)``
returns a :class:`FitResult`; ``fit_batch`` fits many recordings at once.  See ``docs/fitting.md``.
"""

import stance_jax  # noqa: F401  (float64)

from .api import OBJECTIVES as OBJECTIVES, fit_batch as fit_batch, fit_trace as fit_trace
from .groups import FitError as FitError, ParameterSpace as ParameterSpace, make_group as make_group
from .closed_loop import ClosedLoopSpec as ClosedLoopSpec
from .result import FitResult as FitResult, NotConvergedError as NotConvergedError, compare as compare
from .solvers import FisherScoring as FisherScoring, levenberg_marquardt as levenberg_marquardt
from .stochastic import StochasticData as StochasticData, StochasticObjective as StochasticObjective
from .trajectory import TrajectoryData as TrajectoryData, TrajectoryObjective as TrajectoryObjective
