"""stance_jax: a differentiable simulator of human quiet stance about the ankles.

Importing ``stance_jax`` switches JAX to 64-bit floats (``jax_enable_x64``): the model's
tendon modes are five orders of magnitude faster than its sway mode and the thesis used
1e-9 tolerances, which float32 cannot meet.  The submodules are imported on first use, so that
the ``stance`` command can configure equinox before it is imported (``stance_jax.cli``).
"""

import importlib

import jax

jax.config.update("jax_enable_x64", True)

_FROM_PARAMS = ("Params", "load", "save", "thesis_parameters")
__all__ = ["Params", "dynamics", "geometry", "load", "params", "save", "thesis_parameters"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name in _FROM_PARAMS:
        return getattr(importlib.import_module(".model.params", __name__), name)
    if name in ("geometry", "params"):
        return importlib.import_module(f".model.{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
