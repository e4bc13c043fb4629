"""Figure of a simulation: sway angle, torques and unit torques over time."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..model.names import UNITS
from ._save import PathLike, save


def simulation_figure(solution, path: PathLike | None = None) -> Figure:
    """Angle, internal and gravitational torque, and unit torques (left shank) of a ``Solution``
    over time, with the fall marked if there was one; written to ``path`` when given."""
    t = np.asarray(solution.t)
    fig = Figure(figsize=(8, 8))
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t, np.asarray(solution.alpha))
    axes[0].set_ylabel("sway angle alpha (rad)")
    axes[1].plot(t, np.asarray(solution.internal_torque[:, 0]), label="internal")
    axes[1].plot(t, np.asarray(solution.gravity_torque), label="gravitational")
    axes[1].set_ylabel("torque per shank (N m)")
    axes[1].legend(loc="upper right")
    for i, unit in enumerate(UNITS):
        axes[2].plot(t, np.asarray(solution.unit_torque[:, 0, i]), label=unit)
    axes[2].set_ylabel("unit torque, left shank (N m)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", ncol=4)
    if bool(solution.fell):
        for ax in axes:
            ax.axvline(float(solution.fall_time), color="k", linestyle="--", linewidth=1)
        axes[0].set_title(f"fell at t = {float(solution.fall_time):.3g} s")
    fig.tight_layout()
    if path is not None:
        save(fig, path, dpi=120)
    return fig
