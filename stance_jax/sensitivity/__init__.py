"""Gradient sensitivities: elasticities d ln(metric) / d ln(parameter) of sway and stability.

Every metric (:data:`METRICS`, :mod:`.metrics`) is a function of the parameter pytree; its
elasticities with respect to the parameters of :data:`PARAMETERS` come from one ``jax.jacfwd``
or ``jax.jacrev`` per family of metrics (:func:`sensitivities`, :mod:`.elasticity`).  A parameter
whose value is zero (the CD ligament of the thesis set) has elasticity 0 by definition:
``0 * exp(s)`` does not move.  The result (:class:`Sensitivities`) writes its own report
(:func:`save_report`, :mod:`.report`).  See ``docs/sensitivity.md``.
"""

from .elasticity import finite_differences as finite_differences
from .elasticity import sensitivities as sensitivities
from .metrics import METRICS as METRICS
from .metrics import PARAMETERS as PARAMETERS
from .metrics import PERTURBED_SETTINGS as PERTURBED_SETTINGS
from .metrics import SETTINGS as SETTINGS
from .metrics import Experiment as Experiment
from .metrics import Metric as Metric
from .metrics import SensitivityError as SensitivityError
from .metrics import family_metrics as family_metrics
from .metrics import make_experiment as make_experiment
from .metrics import metric_names as metric_names
from .metrics import reference_release as reference_release
from .metrics import smooth_peak as smooth_peak
from .report import REPORT_FILES as REPORT_FILES
from .report import Sensitivities as Sensitivities
from .report import save_report as save_report
