"""Figures of a fit: measured vs model (trace or spectrum), the sway metrics of a stochastic fit,
the Bode plot of a fit with a periodic stimulus and the convergence history.

Built on ``matplotlib.figure.Figure`` directly (no pyplot), so no backend is chosen or changed.
"""

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from stance_jax.analysis.sway_metrics import METRICS


def fit_figure(result, path=None, *, passive=None) -> Figure:
    """Trajectory fits: trace, model and residuals; stochastic fits: Welch and model spectra, their
    log ratio and the sway metrics of the model over the recording's (``goodness["sway_metrics"]``).
    For an active fit with a ``comparison``, the passive model's spectrum and metrics are drawn too:
    from the passive :class:`~fit.result.FitResult` ``passive`` when given, else from
    ``curves["passive_model_psd"]`` and ``comparison["passive"]["sway_metrics"]`` where the result
    carries them.  A fit with a frequency response (``result.frf``) adds its Bode plot
    (:func:`bode`).  The last panel is the objective per iteration.  Saved to ``path`` when
    given."""
    metrics = result.goodness.get("sway_metrics") if result.objective == "stochastic" else None
    frf = getattr(result, "frf", None)
    rows = (4 if metrics else 3) + (2 if frf else 0)
    fig = Figure(figsize=(8, 3 * rows))
    axes = fig.subplots(rows, 1)
    if result.objective == "trajectory":
        _trajectory(axes[0], axes[1], result)
    else:
        psd, passive_metrics = _passive_parts(result, passive)
        _spectra(axes[0], axes[1], result, psd)
        if metrics:
            _sway_metrics(
                axes[2], metrics, passive_metrics, "active model" if result.comparison else "model"
            )
        if frf:
            bode(axes[-3], axes[-2], frf)
    _history(axes[-1], result)
    parts = [f"{n} = {result.estimates[n]:.4g} ± {result.std_errors[n]:.2g}" for n in result.free]
    text = "\n".join(", ".join(parts[i : i + 3]) for i in range(0, len(parts), 3))
    fig.suptitle(f"{result.objective} fit: {text}", fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _passive_parts(result, passive):
    """The passive model's PSD and sway metrics of a comparison (None, None where there are
    none)."""
    if not result.comparison:
        return None, None
    if passive is not None:
        return passive.curves["model_psd"], passive.goodness.get("sway_metrics")
    return result.curves.get("passive_model_psd"), result.comparison["passive"].get("sway_metrics")


def _trajectory(top, bottom, result):
    c = result.curves
    t = np.asarray(c["time_s"])
    measured, model = np.asarray(c["measured_rad"]), np.asarray(c["model_rad"])
    top.plot(t, measured, ".", ms=2, label="measured")
    top.plot(t, model, "-", lw=1, label="model")
    top.set_ylabel("sway angle (rad)")
    top.legend(loc="upper right")
    bottom.plot(t, measured - model, lw=0.8)
    bottom.set_ylabel("residual (rad)")
    bottom.set_xlabel("time (s)")
    top.set_title(f"RMSE {result.goodness['rmse_rad']:.3g} rad, R^2 {result.goodness['r2']:.5f}")


def _spectra(top, bottom, result, passive_psd):
    """Welch spectrum against the model(s), and log10 measured / model."""
    c, g = result.curves, result.goodness
    f, measured = np.asarray(c["frequency_Hz"]), np.asarray(c["measured_psd"])
    models = [("active model" if result.comparison else "model", np.asarray(c["model_psd"]))]
    if passive_psd is not None:
        models.append(("passive model", np.asarray(passive_psd)))
    top.loglog(f, measured, "k", label="measured (Welch)")
    for label, psd in models:
        top.loglog(f, psd, label=label)
        bottom.semilogx(f, np.log10(measured / psd), label=label)
    top.set_ylabel("PSD (rad^2/Hz)")
    top.set_xlabel("frequency (Hz)")
    top.legend(loc="lower left")
    bottom.axhline(0.0, color="k", lw=0.5)
    bottom.set_ylabel("log10 measured / model")
    bottom.set_xlabel("frequency (Hz)")
    title = f"spectrum misfit {g['spectrum_log10_rms_ratio']:.2f} (rms log10)"
    if "spectrum_log10_rms_floor_below_1Hz" in g:
        title += (
            f"; below 1 Hz {g['spectrum_log10_rms_ratio_below_1Hz']:.2f}, Welch scatter floor "
            f"{g['spectrum_log10_rms_floor_below_1Hz']:.2f}"
        )
    top.set_title(title, fontsize=9)


def _sway_metrics(ax, metrics, passive_metrics, label):
    """Grouped bars: each model's mean metric over the recording's (error bars: SD over the
    replicates)."""
    recording = metrics["recording"]
    models = [(label, metrics)] + ([("passive model", passive_metrics)] if passive_metrics else [])
    x = np.arange(len(METRICS))
    width = 0.8 / len(models)
    for j, (name, m) in enumerate(models):
        if m["model_mean"] is None:
            ax.text(
                0.02, 0.9 - 0.1 * j, f"{name}: {m['reason']}", transform=ax.transAxes, fontsize=7
            )
            continue
        at = x + (j - (len(models) - 1) / 2) * width
        ratio = np.array([m["model_mean"][k] / recording[k] for k in METRICS])
        spread = np.array([m["model_sd"][k] / recording[k] for k in METRICS])
        bars = ax.bar(
            at, ratio, width, yerr=spread, capsize=2, label=f"{name} (measurement noise included)"
        )
        ax.plot(
            at,
            [m["latent_mean"][k] / recording[k] for k in METRICS],
            "D",
            ms=5,
            mec="k",
            mfc=bars.patches[0].get_facecolor(),
            label=f"{name} without measurement noise",
        )
    if any(m["model_mean"] is not None for _, m in models):
        ax.legend(loc="upper left", fontsize=7)
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_yscale("log")
    for axis in (ax.yaxis.set_major_formatter, ax.yaxis.set_minor_formatter):
        axis(FuncFormatter(lambda value, _: f"{value:g}"))
    ax.set_xticks(x, [k.replace("_", "\n") for k in METRICS], fontsize=7)
    ax.set_ylabel("model / recording")
    ax.set_title(
        f"sway metrics (Prieto et al. 1996): mean ± SD of {metrics['replicates']} model traces "
        "over the recording's",
        fontsize=9,
    )


def bode(gain_ax, phase_ax, frf: dict):
    """Gain and phase of ``frf`` (a report's) against log frequency: the nonparametric estimate
    with its confidence disc's bands as error bars, the model's curve with its delta-method
    band shaded."""
    f = np.asarray(frf["frequency_hz"])
    level = f"{100 * frf['confidence']:.0f} %"
    for ax, key, low, high in (
        (gain_ax, "gain", "gain_low", "gain_high"),
        (phase_ax, "phase_deg", "phase_low_deg", "phase_high_deg"),
    ):
        value = np.asarray(frf[key])
        spread = [value - np.asarray(frf[low]), np.asarray(frf[high]) - value]
        ax.errorbar(f, value, yerr=spread, fmt="o", ms=3, capsize=2, label=f"measured ({level})")
        ax.plot(f, frf[f"model_{key}"], "-", label="model")
        ax.fill_between(f, frf[f"model_{low}"], frf[f"model_{high}"], alpha=0.3, label=level)
        ax.set_xscale("log")
        for axis in (ax.xaxis.set_major_formatter, ax.xaxis.set_minor_formatter):
            axis(FuncFormatter(lambda value, _: f"{value:g}"))
        ax.set_xlabel("frequency (Hz)")
    gain_ax.set_yscale("log")
    gain_ax.set_ylabel(f"gain ({frf['unit']})")
    gain_ax.legend(loc="lower left", fontsize=7)
    gain_ax.set_title(f"sway per stimulus over {frf['n_cycles']} cycles", fontsize=9)
    phase_ax.set_ylabel("phase (deg)")


def _history(ax, result):
    history = np.asarray(result.history, dtype=float)
    if history.size:
        ax.plot(np.arange(1, history.size + 1), history - history.min() + 1e-3, "o-", ms=3)
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("objective - min + 1e-3")
