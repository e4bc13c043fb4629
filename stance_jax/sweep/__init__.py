"""Vectorised sweeps: simulate and linearise every point of a parameter grid with one ``vmap``.

A sweep is the outer product of named axes (:mod:`~stance_jax.sweep.grid`), evaluated chunk by
chunk by one pure, ``vmap``-ed point function sharded over the local devices
(:mod:`~stance_jax.sweep.evaluate`) in the loop of :mod:`~stance_jax.sweep.run`, and stored as a
labelled ``xarray.Dataset`` that is checkpointed while it runs and saved as NetCDF or CSV
(:mod:`~stance_jax.sweep.store`)::

    from stance_jax import sweep as sw
    from stance_jax.model import Auto, FullModel
    from stance_jax.model.perturbation import ThesisPerturbation

    ds = sw.sweep({"condition": ["damped-100", "stiffness-only"], "seed": range(8)}, duration=100.0,
                  alpha0=2e-4, perturbation=ThesisPerturbation(), model=Auto(), path="chapter7.nc")

Failed points (solver failure, non-finite state, equilibrium not found) keep ``ok = False``
and NaN metrics; they are counted in ``attrs["failed_points"]``, never dropped.  See
``docs/sweeps.md``.
"""

from .evaluate import evaluate_point as evaluate_point
from .evaluate import point_torques as point_torques
from .grid import SweepError as SweepError
from .grid import linspace_axis as linspace_axis
from .grid import point_parameters as point_parameters
from .grid import validate_axes as validate_axes
from .model_choice import CHECK_POINTS as CHECK_POINTS
from .model_choice import QUASISTATIC_CHECK as QUASISTATIC_CHECK
from .model_choice import ModelCheckWarning as ModelCheckWarning
from .model_choice import check_points as check_points
from .run import sweep as sweep
from .store import FLAGS as FLAGS
from .store import load as load
from .store import metadata as metadata
from .store import points as points
from .store import save as save
from .store import to_table as to_table
