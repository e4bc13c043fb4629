"""The expected Fisher information of the time-domain known-input likelihood, for checking.

The loop is linear, so at the truth the innovations' parameter derivatives split into a
deterministic part (the filter applied to the forced response's derivative) and a zero-mean part
linear in the noise; their cross term vanishes in expectation and

    F = sum_k de_u' de_u / S_k  +  E[sum_k de_w' de_w / S_k]  +  sum_k dS' dS / (2 S_k^2),

the first and last terms from one evaluation of :meth:`~fit.stochastic.StochasticObjective`'s
innovations on the noise-free forced response (recorded at ``recording_hz``, the likelihood at the
experiment's rate, as a fit of a recording runs), the middle term the mean over exact
simulations of the quiet sway.  This is what :mod:`fit.design.information` computes in the
frequency domain, with the filter's broad start and the response from rest.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jaxtyping import Array, Float

from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.stimulus import AbstractStimulus

from ..kalman import LinearSDE, discretise
from ..perturbed import KnownInput, input_matrix, response
from ..stochastic import StochasticData, StochasticObjective
from .experiment import Experiment


@eqx.filter_jit
def information_terms(
    objective: StochasticObjective, u: Float[Array, " p"]
) -> tuple[Float[Array, "p p"], Float[Array, "p p"]]:
    """``sum w de' de / S`` and ``sum w dS' dS / (2 S^2)`` of the objective's innovations at the
    unconstrained ``u`` (the two parts of :meth:`StochasticObjective.linearise`'s information)."""
    (de, dS), (e, S) = jax.jacfwd(
        lambda x: (lambda es: (es, es))(objective.innovations(x)), has_aux=True
    )(u)
    w = objective.weights()
    return (de * (w / S)[:, None]).T @ de, (dS * (w * 0.5 / S**2)[:, None]).T @ dS


def quiet_sway(sde: LinearSDE, noise, meas, dt, n: int, key) -> Float[Array, " n"]:
    """``n`` exact samples at interval ``dt`` of the stable linear SDE's sway, started in its
    stationary distribution, with white measurement noise of SD ``meas``."""
    Ad, Qd = discretise(sde, noise, dt)
    m = Ad.shape[0]
    P = scipy.linalg.solve_discrete_lyapunov(np.asarray(Ad), np.asarray(Qd))
    L0 = jnp.linalg.cholesky(jnp.asarray(P) + 1e-30 * jnp.eye(m))
    Lq = jnp.linalg.cholesky(Qd + 1e-30 * jnp.eye(m))
    k0, k1, k2 = jax.random.split(key, 3)

    def step(x, e):
        return Ad @ x + Lq @ e, x[0]

    _, alpha = jax.lax.scan(step, L0 @ jax.random.normal(k0, (m,)), jax.random.normal(k1, (n, m)))
    return alpha + meas * jax.random.normal(k2, (n,))


def time_domain_information(
    experiment: Experiment,
    stimulus: AbstractStimulus | None,
    duration_s: float,
    *,
    recording_hz: float = 100.0,
    realisations: int = 4,
    seed: int = 0,
) -> Float[np.ndarray, "p p"]:
    """The expected information (values coordinates) of the known-input Kalman likelihood for
    ``duration_s`` of ``stimulus`` (None: quiet stance) at the experiment's truth; the noise's
    share is the mean over ``realisations`` simulations of the quiet sway."""
    probe = experiment.objective
    space, v = probe.space, experiment.values
    u = space.to_internal(space.as_dict(v))
    dv_du = np.asarray(jax.jacfwd(space.to_values)(u))
    params, model = probe.model_at(v)
    sde = probe.sde(v)
    dt = 1.0 / experiment.rate_hz
    n = experiment.samples(duration_s)
    noise, meas = (
        float(experiment.value("noise_torque")),
        float(experiment.value("measurement_noise")),
    )

    F = np.zeros((len(v), len(v)))
    for r in range(realisations):
        y = np.asarray(quiet_sway(sde, noise, meas, dt, n, jax.random.PRNGKey(seed + r)))
        data = StochasticData(jnp.asarray(y - y.mean()), jnp.asarray(dt), jnp.ones(n))
        Fe, FS = information_terms(eqx.tree_at(lambda o: o.data, probe, data), u)
        F += np.asarray(Fe) / realisations
    if stimulus is None:
        F += np.asarray(FS)
    else:
        t = np.arange(int(round(duration_s * recording_hz))) / recording_hz
        values = np.asarray(stimulus.signal(jnp.asarray(t)))
        kind = type(stimulus)
        known = KnownInput(jnp.asarray(values), jnp.asarray(1 / recording_hz), kind=kind, stride=1)
        alpha = np.asarray(response(sde.A, input_matrix(model, params, kind), known))
        trace = Trace(t, alpha, "design", stimulus=StimulusRecord(kind.name, values, kind.name))
        forced = StochasticObjective.from_trace(
            trace, model=probe.model, sample_rate=1 / dt, base=probe.base
        ).bind(space)
        Fe, FS = information_terms(forced, u)
        F += np.asarray(Fe) + np.asarray(FS)
    inverse = np.linalg.inv(dv_du)
    return inverse.T @ F @ inverse
