"""The figure of a design: its line amplitudes beside the flat multisine's, and the standard
errors each stimulus predicts (``matplotlib.figure.Figure``, no pyplot)."""

import math

import numpy as np
from matplotlib.figure import Figure

from .design import Assessment, Design


def design_figure(design: Design, flat: Assessment, prts: Assessment) -> Figure:
    """Two panels: the designed and the flat multisine's amplitude per line (stimulus units of
    the command line: N m, or deg for a tilt), and the predicted standard errors of the targets
    relative to their values for the design, the flat multisine and the PRTS."""
    tilt = design.kind.name != "torque"
    unit = "deg" if tilt else "N m"
    fig = Figure(figsize=(8, 6.5))
    top, bottom = fig.subplots(2, 1)
    for assessment, label, marker in ((design.assessment, "designed", "o"), (flat, "flat", "s")):
        f, X = assessment.signal.spectrum()
        a = np.degrees(np.abs(X)) if tilt else np.abs(X)
        top.semilogy(f, np.where(a > 0, a, np.nan), marker, label=label, ms=4)
    top.set_xlabel("frequency (Hz)")
    top.set_ylabel(f"line amplitude ({unit})")
    top.legend()
    names = list(design.assessment.std_errors)
    x = np.arange(len(names))
    for i, (assessment, label) in enumerate(
        ((design.assessment, "designed"), (flat, "flat multisine"), (prts, "PRTS"))
    ):
        se = np.array([assessment.std_errors[n] for n in names])
        bottom.bar(x + (i - 1) * 0.27, np.where(np.isfinite(se), se, np.nan), 0.27, label=label)
    bottom.set_yscale("log")
    bottom.set_xticks(x, [n.replace("_", " ") for n in names], rotation=15, fontsize=8)
    bottom.set_ylabel("predicted standard error")
    bottom.legend(fontsize=8)
    a = design.assessment
    fig.suptitle(
        f"{design.kind.name}: {design.duration_s:g} s, sway "
        f"{math.degrees(a.sway_rms):.2f} deg rms; target {', '.join(design.targets)}",
        fontsize=10,
    )
    fig.tight_layout()
    return fig
