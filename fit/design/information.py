"""The expected Fisher information of a periodic known stimulus, exact in the frequency domain.

About the upright equilibrium the closed loop is ``x' = A x + B sigma_w w + G [u, u', u'']``
(:mod:`fit.perturbed`), sampled every ``dt`` as ``y_k = x_0(t_k) + v_k``.  A periodic stimulus
``u(t) = sum_l Re(a_l e^{i omega_l t})`` forces the sway ``sum_l Re(h_l a_l e^{i omega_l t})``
with ``h(omega) = e_1' (i omega I - A)^{-1} G [1, i omega, -omega^2]'``; the rest is stationary
noise of per-sample spectrum ``S(omega) = C (zI - A_d)^{-1} Q_d (zI - A_d)^{-H} C' + sigma_v^2``
(``z = e^{i omega dt}``, the exact discretisation of :func:`fit.kalman.discretise`).  Over ``N``
samples the information of the free values ``v`` is (Whittle; Pintelon & Schoukens 2012, ch. 9)

    F = sum_l |a_l|^2 N Re(dh_l dh_l^H) / (2 S(omega_l))  +  1/2 sum_b dlog S_b dlog S_b',

the second sum over the DFT frequencies ``omega_b = 2 pi b / (N dt)``, ``b = 1..N-1`` (the mean
is an offset of the measurement).  It is linear in the line powers ``|a_l|^2`` and independent of
the phases, which set only the peak.  ``tests/test_design_information.py`` checks it against the
time-domain Kalman information (:mod:`fit.design.time_domain`).
"""

from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from stance_jax.stimulus import AbstractStimulus

from ..derived import gravitational_stiffness, passive_elastic_stiffness
from ..free import NOISE_NUISANCES
from ..kalman import discretise
from ..perturbed import input_matrix
from .experiment import Experiment


def _mgh(experiment: Experiment) -> Float[Array, ""]:
    return gravitational_stiffness(experiment.objective.base)


TARGETS = {
    "passive_stiffness": (
        "m g h",
        lambda e, v: (
            passive_elastic_stiffness(e.objective.space.apply(e.objective.base, v)) / _mgh(e)
        ),
    ),
    "control_stiffness": (
        "m g h",
        lambda e, v: v[e.objective.space.index("control_stiffness")] / _mgh(e),
    ),
    "control_damping": ("N m s/rad", lambda e, v: v[e.objective.space.index("control_damping")]),
    "control_delay": ("s", lambda e, v: v[e.objective.space.index("control_delay")]),
    "proprioceptive_weight": (
        "",
        lambda e, v: v[e.objective.space.index("control_proprioceptive_weight")],
    ),
    "visual_weight": ("", lambda e, v: v[e.objective.space.index("control_visual_weight")]),
}
"""The quantities a design targets and reports: (unit, value as a function of the experiment and
its free values)."""


def transfer(
    experiment: Experiment,
    v: Float[Array, " p"],
    kind: type[AbstractStimulus],
    omega: Float[Array, " k"],
) -> Complex[Array, " k"]:
    """``h(omega)``: the sway (rad) per unit stimulus (N m or rad) of kind ``kind`` at the free
    values ``v``."""
    objective = experiment.objective
    params, model = objective.model_at(v)
    A = objective.sde(v).A
    G = input_matrix(model, params, kind).astype(jnp.complex128)
    eye = jnp.eye(A.shape[0], dtype=jnp.complex128)

    def one(w):
        s = 1j * w
        return jnp.linalg.solve(s * eye - A, G @ jnp.stack([1.0 + 0j, s, s * s]))[0]

    return jax.vmap(one)(omega)


def noise_spectrum(
    experiment: Experiment, v: Float[Array, " p"], omega: Float[Array, " k"]
) -> Float[Array, " k"]:
    """``S(omega)``: the per-sample two-sided spectrum (rad^2) of the sampled sway and
    measurement noise at the free values ``v``."""
    objective = experiment.objective
    space = objective.space
    noise, meas = (v[space.index(n)] for n in NOISE_NUISANCES)
    Ad, Qd = discretise(objective.sde(v), noise, objective.data.dt)
    eye = jnp.eye(Ad.shape[0], dtype=jnp.complex128)
    Ad = Ad.astype(jnp.complex128)

    def one(w):
        row = jnp.linalg.solve((jnp.exp(1j * w * objective.data.dt) * eye - Ad).T, eye[0])
        return jnp.real(row @ Qd @ jnp.conj(row)) + meas**2

    return jax.vmap(one)(omega)


@final
class LineInformation(eqx.Module):
    """The information of a stimulus over the lines ``frequencies_hz`` as a function of their
    amplitudes ``a`` (N m or rad): ``noise + sum_l a_l^2 lines[l]`` (values coordinates), with
    the forced sway per unit stimulus ``transfer``, the targets' gradients ``targets`` and
    values ``target_values``.  ``held`` marks free values no data inform (a weight whose channel
    the stimulus does not move): they are held known."""

    frequencies_hz: Float[Array, " k"]
    noise: Float[Array, "p p"]
    lines: Float[Array, "k p p"]
    transfer: Complex[Array, " k"]
    targets: Float[Array, "t p"]
    target_values: Float[Array, " t"]
    held: Float[Array, " p"]

    def only(self, targets: tuple[str, ...]) -> "LineInformation":
        """The information with the targets ``targets`` (names of :data:`TARGETS`) alone."""
        rows = np.array([list(TARGETS).index(t) for t in targets])
        return eqx.tree_at(
            lambda i: (i.targets, i.target_values),
            self,
            (self.targets[..., rows, :], self.target_values[..., rows]),
        )

    def information(self, amplitudes: Float[Array, " k"]) -> Float[Array, "p p"]:
        F = self.noise + jnp.einsum("l,lpq->pq", amplitudes**2, self.lines)
        return F + jnp.diag(self.held)

    def covariance(self, amplitudes: Float[Array, " k"]) -> Float[Array, "t t"]:
        """The targets' covariance, ``T F^-1 T'``."""
        F = self.information(amplitudes)
        return self.targets @ jnp.linalg.solve(F, self.targets.T)

    def std_errors(self, amplitudes: Float[Array, " k"]) -> Float[Array, " t"]:
        """The targets' standard errors; infinite for a target that leans on a held value."""
        se = jnp.sqrt(jnp.diagonal(self.covariance(amplitudes)))
        return jnp.where(jnp.abs(self.targets) @ self.held > 0, jnp.inf, se)

    def sway_rms(self, amplitudes: Float[Array, " k"]) -> Float[Array, ""]:
        """The forced sway's rms (rad) in the periodic steady state."""
        return jnp.sqrt(jnp.sum(jnp.abs(self.transfer * amplitudes) ** 2) / 2)


@eqx.filter_jit
def line_information(
    experiment: Experiment,
    kind: type[AbstractStimulus],
    frequencies_hz: Float[Array, " k"],
    duration_s: float,
) -> LineInformation:
    """The :class:`LineInformation` of stimuli of ``kind`` on the lines ``frequencies_hz`` over
    ``duration_s`` (``N = duration_s / dt`` samples) at the experiment's truth, every target of
    :data:`TARGETS` in its order
    (``jax.jacfwd`` of :func:`transfer` and :func:`noise_spectrum`; vmappable over
    experiments)."""
    v = experiment.values
    dt = experiment.objective.data.dt
    n = experiment.samples(duration_s)
    omega = 2 * jnp.pi * jnp.asarray(frequencies_hz, dtype=jnp.float64)
    grid = 2 * jnp.pi * jnp.arange(1, n) / (n * dt)

    dh, h = jax.jacfwd(
        lambda x: (lambda h: (h, h))(transfer(experiment, x, kind, omega)), has_aux=True
    )(v)  # (k, p) and (k,)
    S_lines = noise_spectrum(experiment, v, omega)
    lines = n * jnp.real(dh[:, :, None] * jnp.conj(dh[:, None, :])) / (2 * S_lines)[:, None, None]
    dlogS = jax.jacfwd(lambda x: jnp.log(noise_spectrum(experiment, x, grid)))(v)  # (n-1, p)
    noise = 0.5 * dlogS.T @ dlogS
    T = jnp.stack([jax.grad(lambda x, f=f: f(experiment, x))(v) for _, f in TARGETS.values()])
    values = jnp.stack([f(experiment, v) for _, f in TARGETS.values()])
    F = noise + jnp.sum(lines, axis=0)
    return LineInformation(
        jnp.asarray(frequencies_hz, dtype=jnp.float64),
        noise,
        lines,
        h,
        T,
        values,
        jnp.where(jnp.diagonal(F) == 0, 1.0, 0.0),
    )
