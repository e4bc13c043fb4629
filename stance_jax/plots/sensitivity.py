"""Figures of a sensitivity report (``stance_jax.sensitivity.Sensitivities``): ranked bars and a
parameter x metric heat map.  Each function returns the figure and writes it to ``path`` when
given."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..model.names import UNITS, describe_parameter
from ._save import PathLike, save

GROUP_COLOURS = {
    "body": "0.35",
    "AB": "tab:blue",
    "CD": "tab:red",
    "EF": "tab:green",
    "GH": "tab:purple",
}
_KIND_ORDER = ("m", "h", "I_zz", "d", "r", "alpha")
_TISSUE_ORDER = ("tendon", "muscle", "ligament")
_QUANTITY_ORDER = ("mass", "stiffness", "damping")


def grouped_order(parameters) -> list[int]:
    """Indices of ``parameters`` grouped: body first, then per unit geometry, then tissue by
    type."""

    def key(i):
        group, kind = describe_parameter(parameters[i])
        g = 0 if group == "body" else 1 + UNITS.index(group)
        if kind in _KIND_ORDER:
            k = _KIND_ORDER.index(kind)
        else:
            tissue, quantity = kind.split()
            k = 10 + 3 * _QUANTITY_ORDER.index(quantity) + _TISSUE_ORDER.index(tissue)
        return g, k

    return sorted(range(len(parameters)), key=key)


def bar_chart(result, path: PathLike | None = None, top: int = 12) -> Figure:
    """One panel per defined metric: its ``top`` largest elasticities, coloured by unit."""
    metrics = [m for m in result.metrics if m not in result.undefined]
    if not metrics:
        metrics = list(result.metrics)
    cols = min(3, len(metrics))
    rows = -(-len(metrics) // cols)
    fig = Figure(figsize=(4.6 * cols, 0.28 * top * rows + 1.2 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, metric in zip(axes.ravel(), metrics):
        ranked = result.ranked(metric)[:top] if metric not in result.undefined else []
        names = [p for p, _ in ranked][::-1]
        values = [e for _, e in ranked][::-1]
        colours = [GROUP_COLOURS[describe_parameter(p)[0]] for p in names]
        ax.barh(range(len(names)), values, color=colours)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_title(metric, fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    for ax in axes.ravel()[len(metrics) :]:
        ax.axis("off")
    handles = [Rectangle((0, 0), 1, 1, color=c) for c in GROUP_COLOURS.values()]
    fig.legend(handles, list(GROUP_COLOURS), loc="lower center", ncol=5, fontsize=8)
    fig.suptitle("largest elasticities d ln metric / d ln parameter", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    if path is not None:
        save(fig, path, dpi=110)
    return fig


def heat_map(result, path: PathLike | None = None) -> Figure:
    """Parameters (rows, grouped by unit and tissue type) x metrics (columns), symmetric colours."""
    order = grouped_order(result.parameters)
    data = result.elasticity[:, order].T
    names = [result.parameters[i] for i in order]
    finite = np.abs(data[np.isfinite(data)])
    limit = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    fig = Figure(figsize=(1.6 + 0.55 * len(result.metrics), 0.19 * len(names) + 2.2))
    ax = fig.subplots()
    ax.set_facecolor("0.55")  # undefined (NaN) entries
    image = ax.imshow(
        np.ma.masked_invalid(data), cmap="RdBu_r", vmin=-limit, vmax=limit, aspect="auto"
    )
    ax.set_yticks(range(len(names)), names, fontsize=6)
    for label, name in zip(ax.get_yticklabels(), names):
        label.set_color(GROUP_COLOURS[describe_parameter(name)[0]])
    ax.set_xticks(range(len(result.metrics)), result.metrics, rotation=60, ha="right", fontsize=7)
    groups = [describe_parameter(n)[0] for n in names]
    for i in range(1, len(groups)):
        if groups[i] != groups[i - 1]:
            ax.axhline(i - 0.5, color="k", lw=0.8)
    fig.colorbar(image, ax=ax, label="elasticity", shrink=0.6)
    ax.set_title("elasticities (dark grey: undefined)", fontsize=9)
    fig.tight_layout()
    if path is not None:
        save(fig, path, dpi=110)
    return fig
