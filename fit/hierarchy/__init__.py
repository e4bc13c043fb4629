"""Hierarchical group comparisons: per-trial estimates of every subject's trials combined in a
three-level normal model (trials within subjects within groups), sampled by NUTS (numpyro)."""

from .api import compare_groups as compare_groups
from .model import log_likelihood as log_likelihood
from .model import subject_log_density as subject_log_density
from .model import subject_posterior as subject_posterior
from .sample import Posterior as Posterior
from .sample import sample as sample
from .simulate import simulated_study as simulated_study
from .table import GroupError as GroupError
from .table import Quantity as Quantity
from .table import Trial as Trial
from .table import TrialTable as TrialTable
from .trials import SUBJECT_PATTERN as SUBJECT_PATTERN
from .trials import subject_of as subject_of
from .trials import trial as trial
