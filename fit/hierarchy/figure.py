"""The figure of a group comparison: per quantity, each subject's mean of trials beside its shrunk
estimate with its 95 % interval, and each group's mean and between-subject distribution
(``matplotlib.figure.Figure``, no pyplot)."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from stance_jax.plots._save import save

from .table import TrialTable

SHOWN = 4
"""Panels: the first quantities of the table (the controller and the total stiffness)."""


def group_figure(report: dict, table: TrialTable, path) -> None:
    """Write the figure to ``path``: one panel per quantity, subjects along x grouped by group; open
    circles the trial means, filled the shrunk estimates with intervals, the band the group's mean
    interval, the dashes its mean +/- one between-subject spread (back-transformed)."""
    quantities = table.quantities[:SHOWN]
    fig = Figure(figsize=(3.2 * len(quantities), 4.2), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(quantities)))
    for ax, q in zip(axes, quantities, strict=True):
        x = 0
        for k, (name, group) in enumerate(report["groups"].items()):
            colour = f"C{k}"
            start = x
            for subject in group["subjects"].values():
                entry = subject[q.name]
                lo, hi = entry["interval_95"]
                ax.plot([x, x], [lo, hi], color=colour, lw=1)
                ax.plot(x, entry["estimate"], "o", color=colour, ms=4)
                if entry["trial_mean"] is not None:
                    ax.plot(x + 0.3, entry["trial_mean"], "o", mfc="none", color=colour, ms=4)
                x += 1
            mean = group["mean"][q.name]
            ax.axhspan(*mean["interval_95"], xmin=0, xmax=1, color=colour, alpha=0.12)
            centre, spread = mean["estimate"], group["spread"][q.name]["estimate"]
            band = (
                (centre * math.exp(-spread), centre * math.exp(spread))
                if q.scale == "log"
                else (centre - spread, centre + spread)
            )
            for y in band:
                ax.plot([start - 0.5, x - 0.5], [y, y], "--", color=colour, lw=0.8)
            ax.text(start, ax.get_ylim()[1], name, color=colour, va="top", fontsize=8)
            x += 1
        ax.set_title(f"{q.name.replace('_', ' ')} ({q.unit})", fontsize=9)
        ax.set_xticks([])
        ax.set_xlabel("subjects (filled: shrunk, open: trial mean)", fontsize=8)
    save(fig, path, dpi=120)
