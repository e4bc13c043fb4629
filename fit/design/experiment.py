"""The closed loop an experiment is designed for: a truth, the likelihood that will be fitted,
and the values of its free quantities at that truth.

A :class:`Truth` states the subject in the field's units (passive elastic stiffness and K_p in
m g h, K_d, tau, Peterka's sensory weights, the quiet sway and the measurement noise); an
:class:`Experiment` is the known-input likelihood of :mod:`fit.perturbed` (the quasi-static plant
under delayed PD feedback, white torque noise, samples at ``rate_hz``) with the values ``v`` of
its free quantities at that truth.  Both are pytrees, so a prior over truths is a vmap.
"""

from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from stance_jax.analysis.linear import state_space
from stance_jax.model import QuasiStaticModel
from stance_jax.model import params as P
from stance_jax.model.control import ClosedLoop, DelayedPD

from ..active import STIMULUS_RATE_HZ
from ..derived import gravitational_stiffness, passive_elastic_stiffness
from ..free import ControlGain, FitError, Scale
from ..groups import ParameterSpace
from ..stochastic import StochasticData, StochasticObjective, WhiteNoise

FREE = (
    Scale("stiffness"),
    ControlGain("stiffness"),
    ControlGain("damping"),
    ControlGain("delay"),
    ControlGain("proprioceptive_weight"),
    ControlGain("visual_weight"),
)
"""The quantities a perturbed-stance fit frees (``noise_torque`` and ``measurement_noise`` are
added): the passive stiffness scale, K_p, K_d, tau and the two sensory weights."""


@final
class Truth(eqx.Module):
    """A subject: passive elastic stiffness and K_p in m g h, K_d (N m s/rad), tau (s), the
    proprioceptive and visual weights, the rms of its quiet sway (deg; sets the white torque
    noise) and the measurement noise (rad); a prior's draws carry a leading axis.  Defaults:
    the lumped comparison of ``docs/identifiability_stimuli.md`` (Peterka's weights at small
    stimuli)."""

    passive_stiffness_mgh: Float[ArrayLike, "*draws"] | float = 0.73
    control_stiffness_mgh: Float[ArrayLike, "*draws"] | float = 0.63
    control_damping: Float[ArrayLike, "*draws"] | float = 250.0
    control_delay: Float[ArrayLike, "*draws"] | float = 0.15
    proprioceptive_weight: Float[ArrayLike, "*draws"] | float = 0.7
    visual_weight: Float[ArrayLike, "*draws"] | float = 0.2
    quiet_sway_deg: Float[ArrayLike, "*draws"] | float = 0.23
    measurement_noise: Float[ArrayLike, "*draws"] | float = 1e-4


TRUTH_FIELDS = tuple(Truth.__dataclass_fields__)
"""The names a truth or a prior file states."""


@final
class Experiment(eqx.Module):
    """The known-input likelihood (``objective``, bound to its free quantities; its data only
    fix the sample interval ``1 / rate_hz``) and the values ``v`` of its free quantities at the
    truth."""

    objective: StochasticObjective
    values: Float[Array, " p"]
    rate_hz: float = eqx.field(static=True)

    @property
    def names(self) -> tuple[str, ...]:
        return self.objective.space.names

    def samples(self, duration_s: float) -> int:
        """The likelihood's samples in ``duration_s``."""
        return int(round(duration_s * self.rate_hz))

    def value(self, name: str) -> Float[Array, ""]:
        return self.values[self.objective.space.index(name)]


def _stationary_variance(A: Float[Array, "n n"], B: Float[Array, "n 1"]) -> Float[Array, ""]:
    """``P[0, 0]`` of ``A P + P A' + B B' = 0`` (a Kronecker solve: traceable, differentiable)."""
    n = A.shape[0]
    eye = jnp.eye(n)
    vec = jnp.linalg.solve(jnp.kron(eye, A) + jnp.kron(A, eye), -(B @ B.T).reshape(-1))
    return vec.reshape(n, n)[0, 0]


def _closed_loop(truth: Truth, base: P.Params, pade_order: int = 4):
    """The stiffness scale, the controller and the linearised closed loop of ``truth``."""
    mgh = gravitational_stiffness(base)
    scale = truth.passive_stiffness_mgh * mgh / passive_elastic_stiffness(base)
    controller = DelayedPD(
        truth.control_stiffness_mgh * mgh,
        truth.control_damping,
        truth.control_delay,
        pade_order=pade_order,
        proprioceptive_weight=truth.proprioceptive_weight,
        visual_weight=truth.visual_weight,
    )
    model = ClosedLoop(QuasiStaticModel(), controller)
    ss = state_space(base.scaled(scale, 1.0), jnp.zeros(model.n_states), model=model)
    return scale, controller, model, ss


def experiment(
    truth: Truth = Truth(),
    *,
    base: P.Params | None = None,
    rate_hz: float = STIMULUS_RATE_HZ,
    free=FREE,
    pade_order: int = 4,
) -> Experiment:
    """The :class:`Experiment` of ``truth`` on the body of ``base`` (thesis parameters by
    default): ``stiffness_scale`` from the passive elastic stiffness
    (:func:`fit.derived.passive_elastic_stiffness` is linear in it), the torque noise that gives
    the quiet sway (the closed loop's Lyapunov equation), likelihood samples at ``rate_hz``.  An
    unstable truth is refused (a prior's draws are checked by :func:`stable`)."""
    base = P.thesis_parameters() if base is None else base
    scale, controller, model, ss = _closed_loop(truth, base, pade_order)
    if not isinstance(ss.A, jax.core.Tracer) and not np.all(np.linalg.eigvals(ss.A).real < 0):
        raise FitError(f"the truth {truth} is an unstable closed loop: no quiet stance to perturb")
    noise = jnp.radians(truth.quiet_sway_deg) / jnp.sqrt(_stationary_variance(ss.A, ss.B))
    data = StochasticData(jnp.zeros(2), jnp.asarray(1.0 / rate_hz), jnp.ones(2))
    probe = StochasticObjective(None, base, data, model=model, noise=WhiteNoise())
    space = ParameterSpace(probe.free_quantities(free))
    at = {
        "stiffness_scale": scale,
        "control_stiffness": controller.stiffness,
        "control_damping": controller.damping,
        "control_delay": controller.delay,
        "control_proprioceptive_weight": controller.proprioceptive_weight,
        "control_visual_weight": controller.visual_weight,
        "noise_torque": noise,
        "measurement_noise": truth.measurement_noise,
    }
    missing = [n for n in space.names if n not in at]
    if missing:
        raise FitError(f"experiment design frees {missing}, which a Truth does not state")
    values = jnp.stack([jnp.asarray(at[n], dtype=jnp.float64) for n in space.names])
    return Experiment(probe.bind(space), values, rate_hz)


def stable(truth: Truth, base: P.Params | None = None) -> Bool[Array, " draws"]:
    """Whether each of a batch of truths has a stable closed loop (Pade delay) about upright."""
    base = P.thesis_parameters() if base is None else base

    def abscissa(t):
        return jnp.max(jnp.linalg.eigvals(_closed_loop(t, base)[3].A).real)

    return jax.vmap(abscissa)(truth) < 0
