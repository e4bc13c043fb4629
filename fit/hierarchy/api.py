"""``compare_groups``: trials to a hierarchical group comparison."""

from __future__ import annotations

from collections.abc import Sequence

from .report import group_report
from .sample import sample
from .table import Quantity, Trial, TrialTable
from .trials import FIT_QUANTITIES, SWAY_QUANTITIES, leg_quantities


def compare_groups(
    trials: Sequence[Trial],
    quantities: Sequence[Quantity] | None = None,
    *,
    draws: int = 2000,
    warmup: int = 1000,
    chains: int = 4,
    seed: int = 0,
) -> tuple[dict, TrialTable]:
    """The report of :func:`~fit.hierarchy.report.group_report` and the table it was fitted to.
    ``quantities`` default to the fit's, the sway metrics and the leg shares every trial has."""
    if quantities is None:
        present = [q for q in (*FIT_QUANTITIES, *SWAY_QUANTITIES) if q.name in trials[0].values]
        quantities = (*present, *leg_quantities(trials))
    table = TrialTable.from_trials(trials, quantities)
    posterior = sample(table, draws=draws, warmup=warmup, chains=chains, seed=seed)
    return group_report(table, posterior), table
