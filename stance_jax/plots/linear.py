"""Figures of the linear analysis (section 5.6-5.7): Bode, Nyquist (3.21), pole map, Figure 5.10.

Each function returns the figure and writes it to ``path`` when one is given.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ._save import PathLike, save


def bode_figure(omega, responses: dict, path: PathLike | None = None) -> Figure:
    """Magnitude (dB) and unwrapped phase (deg) of each ``{label: G(j omega)}`` against Hz."""
    f = np.asarray(omega) / (2 * np.pi)
    fig = Figure(figsize=(8, 6))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    for label, g in responses.items():
        g = np.asarray(g)
        ax_m.semilogx(f, 20 * np.log10(np.abs(g)), label=label)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(g))), label=label)
    ax_m.set_ylabel("|alpha / u| (dB rad per N m)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_m.legend(loc="lower left")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    if path is not None:
        save(fig, path, dpi=120)
    return fig


def nyquist_figure(
    curves: dict, path: PathLike | None = None, title: str = "pseudo-open-loop (3.21)"
) -> Figure:
    """Nyquist plots ``{label: L(j omega)}`` (positive and mirrored negative
    frequencies), with -1."""
    fig = Figure(figsize=(11, 5))
    ax_full, ax_zoom = fig.subplots(1, 2)
    for label, g in curves.items():
        g = np.asarray(g)
        for ax in (ax_full, ax_zoom):
            (line,) = ax.plot(g.real, g.imag, label=label)
            ax.plot(g.real, -g.imag, color=line.get_color(), linestyle=":")
    for ax in (ax_full, ax_zoom):
        ax.plot([-1], [0], "r+", markersize=12, markeredgewidth=2)
        ax.set_xlabel("real")
        ax.set_ylabel("imaginary")
        ax.grid(True, alpha=0.3)
    ax_zoom.set_xlim(-1.5, -0.5)
    ax_zoom.set_ylim(-0.5, 0.5)
    ax_zoom.set_title("around -1 (cf. Figure 5.11 B)")
    ax_full.set_title(title)
    ax_full.legend(loc="best")
    fig.tight_layout()
    if path is not None:
        save(fig, path, dpi=120)
    return fig


def pole_map_figure(eigenvalues, path: PathLike | None = None, highlight=None) -> Figure:
    """Eigenvalues of A in the complex plane (symmetric-log real axis); ``highlight`` the sway
    pair."""
    lam = np.asarray(eigenvalues)
    fig = Figure(figsize=(7, 5))
    ax = fig.subplots()
    ax.plot(lam.real, lam.imag, "x", label="eigenvalues of A")
    if highlight is not None:
        h = np.atleast_1d(np.asarray(highlight))
        ax.plot(h.real, h.imag, "o", mfc="none", markersize=10, label="sway mode")
        ax.plot(h.real, -h.imag, "o", mfc="none", markersize=10, color="C1")
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_xscale("symlog", linthresh=0.01)
    ax.set_yscale("symlog", linthresh=1.0)
    top = 2 * max(float(np.max(np.abs(lam.imag))), 1.0)
    ax.set_ylim(-top, top)
    ax.set_xlim(-2 * float(np.max(np.abs(lam.real))), max(1.0, 2 * float(np.max(lam.real))))
    ax.set_xlabel("real part (rad/s)")
    ax.set_ylabel("imaginary part (rad/s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    if path is not None:
        save(fig, path, dpi=120)
    return fig


def response_comparison_figure(
    t, responses: dict, path: PathLike | None = None, title: str = "step response"
) -> Figure:
    """Figure 5.10: the same response from several models ``{label: alpha(t)}`` and their
    differences."""
    t = np.asarray(t)
    labels = list(responses)
    ref = np.asarray(responses[labels[0]])
    fig = Figure(figsize=(8, 6))
    ax, ax_err = fig.subplots(2, 1, sharex=True)
    for label in labels:
        ax.plot(t, np.asarray(responses[label]), label=label)
    for label in labels[1:]:
        ax_err.plot(t, np.asarray(responses[label]) - ref, label=f"{label} - {labels[0]}")
    ax.set_ylabel("sway angle change (rad)")
    ax.set_title(title)
    ax.legend(loc="upper right")
    ax_err.set_ylabel("difference (rad)")
    ax_err.set_xlabel("time (s)")
    ax_err.legend(loc="upper right")
    fig.tight_layout()
    if path is not None:
        save(fig, path, dpi=120)
    return fig
