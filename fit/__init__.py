"""fit: identification of stiffness and damping groups from recorded sway (issue 5).

``fit_trace(trace, free=[...], objective="trajectory"|"stochastic")`` returns a
:class:`FitResult`; ``fit_batch`` fits many recordings at once.  See ``docs/fitting.md``.
"""

import stance_jax  # noqa: F401  (float64)

from .api import OBJECTIVES, fit_batch, fit_trace
from .groups import FitError, ParameterSpace, make_group
from .result import FitResult, NotConvergedError

__all__ = ["OBJECTIVES", "FitError", "FitResult", "NotConvergedError", "ParameterSpace", "fit_batch",
           "fit_trace", "make_group"]
