"""stance_jax: a differentiable simulator of human quiet stance about the ankles.

Importing ``stance_jax`` switches JAX to 64-bit floats (``jax_enable_x64``): the model's
tendon modes are five orders of magnitude faster than its sway mode and the thesis used
1e-9 tolerances, which float32 cannot meet.
"""

import jax

jax.config.update("jax_enable_x64", True)

from . import dynamics, geometry, params  # noqa: E402
from .params import Params, load, save, thesis_parameters  # noqa: E402

__all__ = ["Params", "dynamics", "geometry", "load", "params", "save", "thesis_parameters"]
__version__ = "0.1.0"
