"""The frequency response in the report of a stochastic fit with a known stimulus.

The stimulus' period is detected from its samples (:func:`stimulus_period`); where it repeats, the
nonparametric sway-per-stimulus estimate of :func:`stance_jax.analysis.frf.frf_estimate` at the
excited harmonics is set beside the fitted closed loop's own response at those lines,

    H(i w) = C (i w I - A)^-1 (G0 + i w G1 - w^2 G2),

``A`` the closed loop about upright (without a low-pass noise state), ``G = [G0, G1, G2]`` its
input matrix (:func:`fit.perturbed.input_matrix`), ``C`` the angle, with its delta-method band
through the fit's covariance of the internal coordinates (:func:`model_frf_band`;
``docs/frequency_response.md``).
"""

import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from stance_jax.analysis.frf import frf_estimate, model_frf_band

from .perturbed import input_matrix

MIN_PERIOD_S = 2.0
"""The shortest period looked for (s)."""
REPEAT_TOLERANCE = 1e-6
"""A lag repeats the stimulus when no sample differs from its shifted self by more than this
fraction of the stimulus' range."""
CONFIDENCE = 0.95
"""The confidence of both bands."""
NO_PERIOD = (
    "the stimulus does not repeat: the frequency response needs a periodic stimulus "
    "(2 cycles or more)"
)


def stimulus_period(
    values: Float[ArrayLike, " m"], dt: float, min_period_s: float = MIN_PERIOD_S
) -> float | None:
    """The smallest lag ``L >= min_period_s`` (s, a whole number of samples, 2 cycles or more in
    the record) with ``max |u[k + L] - u[k]| <= REPEAT_TOLERANCE * range(u)`` over the overlap;
    None where there is none, or where the stimulus is constant."""
    u = np.asarray(values, dtype=np.float64)
    tolerance = REPEAT_TOLERANCE * float(np.ptp(u))
    if tolerance == 0.0:
        return None
    for lag in range(max(1, math.ceil(min_period_s / dt - 1e-9)), u.shape[0] // 2 + 1):
        if np.max(np.abs(u[lag:] - u[:-lag])) <= tolerance:
            return round(lag * dt, 9)
    return None


def realisation(
    A: Float[Array, "n n"], G: Float[Array, "n 3"]
) -> tuple[Float[Array, "n n"], Float[Array, "n 1"], Float[Array, "1 n"], Float[Array, "1 1"]]:
    """``(A, B, C, D)`` of the sway per stimulus: with ``s (sI - A)^-1 = I + A (sI - A)^-1``,
    ``C (sI - A)^-1 (G0 + s G1 + s^2 G2) = C (sI - A)^-1 (G0 + A G1 + A^2 G2) + C G1 + C A G2``
    (the term ``s C G2`` is zero: the angle's rate, the velocity state, takes no stimulus)."""
    C = jnp.zeros((1, A.shape[0])).at[0, 0].set(1.0)
    B = G[:, :1] + A @ G[:, 1:2] + A @ (A @ G[:, 2:3])
    return A, B, C, C @ G[:, 1:2] + C @ A @ G[:, 2:3]


def closed_loop(objective, u: Float[Array, " p"]):
    """:func:`realisation` of the objective's closed loop at the internal coordinates ``u``."""
    v = objective.space.to_values(u)
    params, model = objective.model_at(v)
    m = model.n_states  # a low-pass noise state comes after the model's
    A = objective.sde(v).A[:m, :m]
    return realisation(A, input_matrix(model, params, objective.stimulus.kind))


def stimulus_options(objective, period_s: float | None) -> dict:
    """``options["stimulus"]``: kind, rms (SI), unit, samples and period (None: not periodic)."""
    stimulus = objective.stimulus
    return {
        "kind": stimulus.kind.name,
        "rms": float(stimulus.rms()),
        "unit": stimulus.kind.unit,
        "samples": int(stimulus.values.shape[-1]),
        "period_s": period_s,
    }


def frf_report(objective, u: Float[ArrayLike, " p"], covariance) -> tuple[dict, dict | None]:
    """``(options["stimulus"], frf)`` of the fit at the internal coordinates ``u`` with the
    covariance ``covariance`` of ``u``: ``frf`` is None, and ``options["stimulus"]["frf_reason"]``
    says why, where the stimulus does not repeat."""
    stimulus = objective.stimulus
    dt = float(stimulus.dt)
    period = stimulus_period(stimulus.values, dt)
    options = stimulus_options(objective, period)
    if period is None:
        return options | {"frf_reason": NO_PERIOD}, None
    cycles = stimulus.values.shape[-1] // round(period / dt)
    estimate = frf_estimate(
        1.0 / dt,
        np.asarray(stimulus.values),
        np.asarray(objective.recording.y),
        period_s=period,
        confidence=CONFIDENCE,
        skip_cycles=1 if cycles >= 3 else 0,  # the first cycle holds the start's transient
    )
    band = model_frf_band(
        lambda x: closed_loop(objective, x),
        jnp.asarray(u, dtype=jnp.float64),
        jnp.asarray(covariance, dtype=jnp.float64),
        estimate.frequency_hz,
        CONFIDENCE,
    )
    return options, _frf_dict(estimate, band, stimulus.kind.unit)


def _frf_dict(estimate, band, unit: str) -> dict:
    """The report's ``frf``: the estimate and the model's band, as lists of floats.  The
    estimate's phase is put on the branch nearest the model's at each line (unwrapped along
    frequency it slips by 360 deg across lines of low coherence)."""
    model_phase = np.asarray(band.phase_deg)
    branch = 360.0 * np.round((model_phase - estimate.phase_deg) / 360.0)

    def listed(x):
        return [float(a) for a in np.asarray(x)]

    return {
        "unit": f"rad per {unit}",
        "confidence": estimate.confidence,
        "n_cycles": estimate.n_cycles,
        "frequency_hz": listed(estimate.frequency_hz),
        "gain": listed(estimate.gain),
        "phase_deg": listed(estimate.phase_deg + branch),
        "coherence": listed(estimate.coherence),
        "gain_low": listed(estimate.gain_low),
        "gain_high": listed(estimate.gain_high),
        "phase_low_deg": listed(estimate.phase_low_deg + branch),
        "phase_high_deg": listed(estimate.phase_high_deg + branch),
        "model_gain": listed(band.gain),
        "model_phase_deg": listed(model_phase),
        "model_gain_low": listed(band.gain_low),
        "model_gain_high": listed(band.gain_high),
        "model_phase_low_deg": listed(band.phase_low_deg),
        "model_phase_high_deg": listed(band.phase_high_deg),
    }
