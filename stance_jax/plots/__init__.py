"""Matplotlib figures of simulations, the linear analysis and sensitivity reports.

Figures are built as ``matplotlib.figure.Figure`` objects, never through ``pyplot``, so importing
or calling these functions leaves the user's backend alone.  Each returns its figure and writes
it to ``path`` (atomically, in the format of the suffix) when one is given.
"""

from .linear import bode_figure as bode_figure
from .linear import nyquist_figure as nyquist_figure
from .linear import pole_map_figure as pole_map_figure
from .linear import response_comparison_figure as response_comparison_figure
from .sensitivity import bar_chart as bar_chart
from .sensitivity import grouped_order as grouped_order
from .sensitivity import heat_map as heat_map
from .simulation import simulation_figure as simulation_figure
