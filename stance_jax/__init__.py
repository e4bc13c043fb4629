"""stance_jax: a differentiable simulator of human quiet stance about the ankles.

Importing ``stance_jax`` switches JAX to 64-bit floats (``jax_enable_x64``): the model's
tendon modes are five orders of magnitude faster than its sway mode and the thesis used
1e-9 tolerances, which float32 cannot meet.

The public API is the table below.  Its names are imported on first use, so that the ``stance``
command can configure equinox before equinox is imported (``stance_jax.cli``) and a command
loads only what it runs; type checkers and IDEs see them through the ``TYPE_CHECKING`` imports.
``simulate`` and ``sweep`` are modules (``stance_jax.simulate.simulate``,
``stance_jax.sweep.sweep``).
"""

import importlib
from typing import TYPE_CHECKING

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

_PUBLIC = {
    # parameters, models and inputs (stance_jax.model)
    "Params": "model.params",
    "load": "model.params",
    "save": "model.params",
    "thesis_parameters": "model.params",
    "ParameterError": "model.names",
    "AbstractAnkleModel": "model.base",
    "FullModel": "model.full",
    "QuasiStaticModel": "model.quasistatic",
    "Auto": "model.base",
    "ClosedLoop": "model.control",
    "DelayedPD": "model.control",
    "Passive": "model.control",
    "CONDITIONS": "model.conditions",
    "condition": "model.conditions",
    "equilibrium": "model.equilibrium",
    "ZeroTorque": "model.inputs",
    "ConstantTorque": "model.inputs",
    "TabulatedTorque": "model.inputs",
    "ThesisPerturbation": "model.perturbation",
    "NoisePerturbation": "model.perturbation",
    "thesis_perturbation": "model.perturbation",
    "band_limited_noise": "model.perturbation",
    # stimuli (stance_jax.stimulus)
    "PRTS": "stimulus",
    "Multisine": "stimulus",
    "RecordedSignal": "stimulus",
    "ExternalTorque": "stimulus",
    "SurfaceTilt": "stimulus",
    "VisualTilt": "stimulus",
    # integration (stance_jax.simulate, stance_jax.solver)
    "solve": "simulate",
    "Solution": "simulate",
    "SolverError": "simulate",
    "sample_times": "simulate",
    "SolverSettings": "solver.settings",
    "solver_settings": "solver.settings",
    # linear analysis (stance_jax.analysis.linear)
    "state_space": "analysis.linear",
    "StateSpace": "analysis.linear",
    "modes": "analysis.linear",
    "critical_stiffness_scale": "analysis.linear",
    # recordings (stance_jax.io)
    "read_trace": "io",
    "Trace": "io",
    "TraceError": "io",
}
_SUBPACKAGES = (
    "analysis",
    "cli",
    "io",
    "model",
    "plots",
    "sensitivity",
    "simulate",
    "solver",
    "stimulus",
    "sweep",
    "verification",
)
__all__ = sorted(_PUBLIC) + list(_SUBPACKAGES)

if TYPE_CHECKING:
    from .analysis.linear import StateSpace as StateSpace
    from .analysis.linear import critical_stiffness_scale as critical_stiffness_scale
    from .analysis.linear import modes as modes
    from .analysis.linear import state_space as state_space
    from .io import Trace as Trace
    from .io import TraceError as TraceError
    from .io import read_trace as read_trace
    from .model import CONDITIONS as CONDITIONS
    from .model import AbstractAnkleModel as AbstractAnkleModel
    from .model import Auto as Auto
    from .model import ClosedLoop as ClosedLoop
    from .model import ConstantTorque as ConstantTorque
    from .model import DelayedPD as DelayedPD
    from .model import FullModel as FullModel
    from .model import NoisePerturbation as NoisePerturbation
    from .model import ParameterError as ParameterError
    from .model import Params as Params
    from .model import Passive as Passive
    from .model import QuasiStaticModel as QuasiStaticModel
    from .model import TabulatedTorque as TabulatedTorque
    from .model import ThesisPerturbation as ThesisPerturbation
    from .model import ZeroTorque as ZeroTorque
    from .model import band_limited_noise as band_limited_noise
    from .model import condition as condition
    from .model import load as load
    from .model import save as save
    from .model import thesis_parameters as thesis_parameters
    from .model import thesis_perturbation as thesis_perturbation
    from .model.equilibrium import equilibrium as equilibrium
    from .simulate import Solution as Solution
    from .simulate import SolverError as SolverError
    from .simulate import sample_times as sample_times
    from .simulate import solve as solve
    from .solver import SolverSettings as SolverSettings
    from .solver import solver_settings as solver_settings
    from .stimulus import PRTS as PRTS
    from .stimulus import ExternalTorque as ExternalTorque
    from .stimulus import Multisine as Multisine
    from .stimulus import RecordedSignal as RecordedSignal
    from .stimulus import SurfaceTilt as SurfaceTilt
    from .stimulus import VisualTilt as VisualTilt


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
