"""Solvers and solver settings: the Rosenbrock and exponential methods for diffrax, the fixed-step
exponential Adams method for sweeps, and how a model is integrated (:class:`AbstractIntegrator`)."""

from .exponential import ExpRK4 as ExpRK4
from .exponential_adams import ExpAB2 as ExpAB2
from .integrator import AbstractIntegrator as AbstractIntegrator
from .integrator import Samples as Samples
from .rosenbrock import ArrowSolve as ArrowSolve
from .rosenbrock import LUSolve as LUSolve
from .rosenbrock import Rodas4 as Rodas4
from .rosenbrock import Rodas5 as Rodas5
from .settings import DEFAULT as DEFAULT
from .settings import FORWARD as FORWARD
from .settings import QUASISTATIC as QUASISTATIC
from .settings import SOLVER_NAMES as SOLVER_NAMES
from .settings import SolverSettings as SolverSettings
from .settings import solver_settings as solver_settings
