"""Is the passive model the wrong model?  The verdict on a passive stochastic fit that did not
converge, by the project's standard active fit of the same trace (docs/fitting.md, "When the
passive fit does not converge").

Quiet stance is actively controlled: on recordings whose sway the passive tissue cannot explain,
the passive likelihood keeps improving as the stiffness runs to infinity and the sway goes into
the measurement noise.  That is a property of the model, not a failed computation, and the answer
is the comparison with the delayed-feedback model on the same samples (``compare=True``).
"""

from __future__ import annotations

from .api import fit_trace
from .free import ControlGain, NoiseCorner, Scale
from .result import FitResult

ACTIVE_CHECK_FREE = (
    Scale("stiffness"),
    ControlGain("stiffness"),
    ControlGain("damping"),
    ControlGain("delay"),
)
"""The active fit of the check: the passive stiffness scale (with its default prior), K_p, K_d
and tau, as in the README's active force-plate fit."""

ACTIVE_CHECK_COMMAND = (
    "--controller pd --free stiffness_scale,control_stiffness,control_damping,control_delay"
)
"""The command-line options of that fit."""

DECISIVE_DELTA_AIC = -10.0
"""An active fit that did not converge still decides against the passive model below this delta
AIC (Burnham & Anderson 2002: a difference above 10 leaves the worse model essentially no
support): its log-likelihood where it stopped is a lower bound on its maximum, so the true
difference is at least as large."""


def is_passive(free, controller) -> bool:
    """A stochastic fit of ``free`` with ``controller`` is passive: no controller and no free
    control quantity (:func:`fit.active.feedback_model`)."""
    return controller is None and not any(isinstance(q, (ControlGain, NoiseCorner)) for q in free)


def model_check(trace, passive: FitResult, *, seed: int = 0, progress=None, **options) -> dict:
    """The verdict on ``passive`` (a stochastic fit of ``trace`` that did not converge): the
    active fit :data:`ACTIVE_CHECK_FREE` with the passive model refitted to the same samples.
    ``verdict`` is ``"wrong model"`` when the active model has the lower AIC and its fit converged,
    or the difference is decisive (below :data:`DECISIVE_DELTA_AIC`) though the active fit stopped
    short of its optimum; else ``"undecided"``.  ``options`` (``base``, ``body``) go to
    :func:`fit_trace`."""
    active = fit_trace(
        trace,
        list(ACTIVE_CHECK_FREE),
        "stochastic",
        seed=seed,
        compare=True,
        progress=progress,
        **options,
    )
    return verdict(passive, active)


def verdict(passive, active) -> dict:
    """The check of :func:`model_check` from its two :class:`FitResult` (``active`` with its
    ``comparison``), also of a batch: :func:`fit.fit_batch` with ``compare=True``."""
    comparison = active.comparison
    delta = comparison["delta_aic"]
    wrong = bool(delta < DECISIVE_DELTA_AIC or (active.converged and delta < 0))
    return {
        "verdict": "wrong model" if wrong else "undecided",
        "passive_message": passive.message,
        "active_fit": ACTIVE_CHECK_COMMAND,
        "active_converged": active.converged,
        "active_message": active.message,
        "active_estimates": active.estimates,
        "active_std_errors": active.std_errors,
        "active_derived": active.derived,
        "delta_aic": comparison["delta_aic"],
        "delta_bic": comparison["delta_bic"],
        "comparison": comparison,
    }


def verdict_line(check: dict) -> str:
    """One line for the command line: what the check found."""
    if check["verdict"] == "wrong model":
        active = (
            "converges on the same samples and"
            if check["active_converged"]
            else f"(its fit stopped short: {check['active_message'].split(' (')[0]}) still"
        )
        return (
            f"the passive model does not describe this recording (its fit: {_first(check)}); "
            f"the active model ({check['active_fit']}) {active} is preferred by delta AIC "
            f"{check['delta_aic']:.1f}: fit it with those options"
        )
    return (
        f"the passive fit did not converge ({_first(check)}) and the active check did "
        f"not settle it (active fit: {check['active_message']}; delta AIC "
        f"{check['delta_aic']:.1f})"
    )


def _first(check: dict) -> str:
    """The passive fit's message without its advice (the JSON has it whole)."""
    return check["passive_message"].split(" (")[0]
