"""What fits under neural feedback start from: the model and noise of the free quantities
given, the default prior of the passive stiffness, the delay's extra starts, the likelihood's
sample rate."""

import dataclasses

import numpy as np

from stance_jax.model import FullModel, QuasiStaticModel
from stance_jax.model import params as P
from stance_jax.model.control import DEFAULT_PD, ClosedLoop, DelayedPD, Passive

from .derived import gravitational_stiffness, passive_elastic_stiffness
from .free import CONTROL, ControlGain, FitError, LogNormal, NoiseCorner
from .stochastic import LowPassNoise, WhiteNoise

ACTIVE_RATE_HZ = 5.0
"""Likelihood sample rate of active fits and comparisons (the readers' 10 Hz low-pass;
docs/fitting.md)."""
STIMULUS_RATE_HZ = 10.0
"""Likelihood sample rate of fits of a trace that carries a known stimulus: its Nyquist frequency
(5 Hz) lies above the 0.5-3 Hz band where the feedback delay's phase tells the passive from the
neural stiffness (``docs/fitting.md``)."""
PASSIVE_STIFFNESS_PRIOR_MGH = (0.6, 0.45)
"""Default prior (mean, sd) of the passive elastic stiffness in active fits with
``stiffness_scale`` free, in m g h, as a log-normal (:class:`LogNormal`: median 0.48, 95 % within
0.13-1.78 m g h): quiet stance does not separate passive from neural stiffness (docs/fitting.md);
the literature puts the passive share at 0.07-0.14 (Pasma et al. 2017), 0.67 (Loram et al. 2007,
small rotations) and 0.91 +/- 0.23 m g h (Loram & Lakie 2002), all positive and spread over a
factor of ten, so the prior is on the log scale: a fit whose data fix only the total keeps the
passive share interior instead of running it to zero.  Also the start of ``stiffness_scale``."""
DELAY_RESTARTS = (0.08, 0.25)
"""Extra starts of the delay (s) in active fits, besides the controller's own."""


@dataclasses.dataclass(frozen=True)
class PassivePrior(LogNormal):
    """:class:`LogNormal` of the passive elastic stiffness in m g h of the fit's own body (``mean``
    and ``sd`` in m g h), as the prior of ``stiffness_scale``: the scale ``v`` on ``base`` is
    ``v * passive_elastic_stiffness(base) / gravitational_stiffness(base)`` m g h.  The body enters
    traced, so one prior serves a vmapped batch of subjects, each on its own body."""

    def log_density_on(self, value, base):
        per_scale = passive_elastic_stiffness(base) / gravitational_stiffness(base)
        return self.log_density(value * per_scale)


def passive_stiffness_prior(base: P.Params) -> tuple[float, float]:
    """:data:`PASSIVE_STIFFNESS_PRIOR_MGH` as the (mean, sd) of ``stiffness_scale`` on ``base``
    (of a :class:`LogNormal`)."""
    per_scale = float(passive_elastic_stiffness(base)) / float(gravitational_stiffness(base))
    mean, sd = PASSIVE_STIFFNESS_PRIOR_MGH
    return mean / per_scale, sd / per_scale


def feedback_model(free, controller, noise_corner_hz=None):
    """The model and torque noise of a stochastic fit of the free quantities ``free`` (values of
    :mod:`fit.free`): ``FullModel()`` and white noise without feedback (no controller, no free
    :class:`~fit.free.ControlGain` or :class:`~fit.free.NoiseCorner`), else
    ``ClosedLoop(QuasiStaticModel(), controller)`` (``controller`` None:
    :data:`~stance_jax.model.control.DEFAULT_PD`, with the default integral gain where
    ``ControlGain("integral")`` is free) and low-pass noise where ``NoiseCorner()`` is free or
    ``noise_corner_hz`` given."""
    control_free = [q.name for q in free if isinstance(q, (ControlGain, NoiseCorner))]
    corner_free = any(isinstance(q, NoiseCorner) for q in free)
    if noise_corner_hz is not None and not (
        np.isfinite(float(noise_corner_hz)) and float(noise_corner_hz) > 0
    ):
        raise FitError(
            f"noise_corner_hz = {noise_corner_hz!r}: expected a positive finite frequency (Hz)"
        )
    if noise_corner_hz is not None and controller is None and not control_free:
        raise FitError("noise_corner_hz applies to fits under neural feedback: give a controller")
    if controller is None and not control_free:
        return FullModel(), WhiteNoise()
    if isinstance(controller, Passive):
        if control_free:
            raise FitError(
                f"{control_free} are free but the controller is Passive(): use DelayedPD(...)"
            )
        return FullModel(), WhiteNoise()
    if controller is None:
        controller = DEFAULT_PD
    if not isinstance(controller, DelayedPD):
        raise FitError(f"controller {controller!r}; expected DelayedPD(...), Passive() or None")
    integral_free = any(isinstance(q, ControlGain) and q.gain == "integral" for q in free)
    if integral_free and controller.integral is None:
        controller = dataclasses.replace(controller, integral=CONTROL["integral"][1])
    gains = {
        "control_stiffness": controller.stiffness,
        "control_damping": controller.damping,
        "control_delay": controller.delay,
        "control_integral": controller.integral or 0.0,
    }
    for name, value in gains.items():
        if (
            not np.isfinite(float(value))
            or float(value) < 0
            or (name == "control_delay" and not float(value) > 0)
        ):
            raise FitError(
                f"controller {name} = {float(value)!r}: expected a finite "
                + ("positive" if name == "control_delay" else "non-negative")
                + " number"
            )
    low_pass = corner_free or noise_corner_hz is not None
    corner = 1.0 if corner_free or noise_corner_hz is None else float(noise_corner_hz)
    return ClosedLoop(QuasiStaticModel(), controller), LowPassNoise(
        corner
    ) if low_pass else WhiteNoise()
