"""Matplotlib figures (written to files; the Agg backend needs no display)."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .model.params import UNITS  # noqa: E402


def simulation_figure(solution, path) -> None:
    """Angle, internal and gravitational torque, and unit torques (left shank) over time."""
    t = np.asarray(solution.t)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
