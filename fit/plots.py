"""Figures of a fit: measured vs model (trace or spectrum) and the convergence history.

Built on ``matplotlib.figure.Figure`` directly (no pyplot), so no backend is chosen or changed.
"""

import numpy as np
from matplotlib.figure import Figure


def fit_figure(result, path=None) -> Figure:
    """Trajectory fits: trace, model and residuals; stochastic fits: Welch and model spectra.
    The last panel is the objective per iteration.  Saved to ``path`` when given."""
    c = result.curves
    fig = Figure(figsize=(8, 9))
    axes = fig.subplots(3, 1)
    if result.objective == "trajectory":
        t = np.asarray(c["time_s"])
        measured, model = np.asarray(c["measured_rad"]), np.asarray(c["model_rad"])
        axes[0].plot(t, measured, ".", ms=2, label="measured")
        axes[0].plot(t, model, "-", lw=1, label="model")
        axes[0].set_ylabel("sway angle (rad)")
        axes[0].legend(loc="upper right")
        axes[1].plot(t, measured - model, lw=0.8)
        axes[1].set_ylabel("residual (rad)")
        axes[1].set_xlabel("time (s)")
        axes[0].set_title(f"RMSE {result.goodness['rmse_rad']:.3g} rad, R^2 {result.goodness['r2']:.5f}")
    else:
        f = np.asarray(c["frequency_Hz"])
        axes[0].loglog(f, c["measured_psd"], label="measured (Welch)")
        axes[0].loglog(f, c["model_psd"], label="model")
        axes[0].set_ylabel("PSD (rad^2/Hz)")
        axes[0].set_xlabel("frequency (Hz)")
        axes[0].legend(loc="lower left")
        axes[1].semilogx(f, np.log10(np.asarray(c["measured_psd"]) / np.asarray(c["model_psd"])))
        axes[1].axhline(0.0, color="k", lw=0.5)
        axes[1].set_ylabel("log10 measured / model")
        axes[1].set_xlabel("frequency (Hz)")
        axes[0].set_title(f"spectrum misfit {result.goodness['spectrum_log10_rms_ratio']:.2f} (rms log10)")
    history = np.asarray(result.history, dtype=float)
    if history.size:
        axes[2].plot(np.arange(1, history.size + 1), history - history.min() + 1e-3, "o-", ms=3)
        axes[2].set_yscale("log")
    axes[2].set_xlabel("iteration")
    axes[2].set_ylabel("objective - min + 1e-3")
    text = ", ".join(f"{n} = {result.estimates[n]:.4g} ± {result.std_errors[n]:.2g}" for n in result.free)
    fig.suptitle(f"{result.objective} fit: {text}", fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
