"""Experiment design: the differentiable Fisher information of a perturbation and the stimulus
that measures the tissue best (``docs/design.md``).

``experiment(Truth(...))`` states the subject and the likelihood that will be fitted;
``line_information`` its information for a periodic stimulus, exact in the frequency domain;
``design(experiment, SurfaceTilt, Constraints(...))`` optimises a multisine with optax;
``assess`` predicts any periodic stimulus under the same limits.
"""

from .criteria import Constraints as Constraints
from .design import Assessment as Assessment
from .design import Design as Design
from .design import DesignError as DesignError
from .design import assess as assess
from .design import design as design
from .experiment import TRUTH_FIELDS as TRUTH_FIELDS
from .experiment import Experiment as Experiment
from .experiment import Truth as Truth
from .experiment import experiment as experiment
from .information import TARGETS as TARGETS
from .information import LineInformation as LineInformation
from .information import line_information as line_information
from .time_domain import time_domain_information as time_domain_information
