"""The known-input likelihood's information against the analytic Fisher information of a linear
response: for a passive two-state body driven by a known torque and observed with white
measurement noise only, the mean sway ``mu(theta)`` carries all the information,
``F = J' J / sigma^2`` with ``J = d mu / d theta`` (about its mean: the mean angle is an offset).
``J`` here comes from scipy's linear simulation (``scipy.signal.lsim``, linear interpolation of the
input, exact for it) of the model's linearisation at parameters moved by central differences; the
objective gets its information by forward-mode derivatives through the input matrix, the
first-order-hold response and the Kalman filter.  What the filter leaves out besides, its broad
start on the initial state and the first two innovations, is worth a few samples of a 2000-sample
record.  The forced sway is small (0.1 deg rms), so the model's own response, linear or not,
is the linearisation's to well within the tolerance."""

import jax
import jax.numpy as jnp
import numpy as np
import scipy.signal

from fit.free import Scale
from fit.groups import ParameterSpace
from fit.stochastic import StochasticObjective
from stance_jax.analysis.linear import state_space
from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.model import QuasiStaticModel
from stance_jax.model.params import thesis_parameters
from stance_jax.stimulus import Multisine

RECORDING_HZ = 100.0
LIKELIHOOD_HZ = 10.0
DURATION_S = 200.0
SIGMA_V = 1e-5  # rad
TRUTH = {"stiffness_scale": 1.0, "damping_scale": 100.0}
"""Tissue stiffness at the thesis values (3129 N m/rad against m g h = 640: stable), damping 100x
(about 160 N m s/rad: the sway mode decays in under a second)."""


def mean_sway(params, t, u):
    ss = state_space(params, jnp.zeros(2), model=QuasiStaticModel())
    A, B = np.asarray(ss.A), np.asarray(ss.B)[:, :1]
    system = scipy.signal.StateSpace(A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    return scipy.signal.lsim(system, u, t)[1]


def test_the_information_of_a_known_torque_is_j_transpose_j_over_sigma_squared():
    base = thesis_parameters()
    t = np.arange(int(DURATION_S * RECORDING_HZ)) / RECORDING_HZ
    u = np.asarray(Multisine.design(20.0, 0.05, 3.0, rms=5.0)(jnp.asarray(t)))  # N m
    stride = round(RECORDING_HZ / LIKELIHOOD_HZ)
    at = lambda s, c: base.scaled(s, c)  # noqa: E731
    truth = (TRUTH["stiffness_scale"], TRUTH["damping_scale"])
    y = mean_sway(at(*truth), t, u)
    assert 50 * SIGMA_V < np.std(y) < np.radians(0.2)  # small, far above the noise

    J = []
    for i, h in enumerate((1e-4, 1e-2)):
        up, down = list(truth), list(truth)
        up[i] += h
        down[i] -= h
        J.append((mean_sway(at(*up), t, u) - mean_sway(at(*down), t, u)) / (2 * h))
    J = np.stack(J, axis=1)[::stride]
    J = J - J.mean(axis=0)
    analytic = J.T @ J / SIGMA_V**2

    trace = Trace(t, y, "known torque", stimulus=StimulusRecord("torque", u, "torque_Nm"))
    objective = StochasticObjective.from_trace(
        trace, model=QuasiStaticModel(), base=base, sample_rate=LIKELIHOOD_HZ
    )
    assert objective.data.y.shape == (len(t) // stride,)
    space = ParameterSpace(objective.free_quantities([Scale("stiffness"), Scale("damping")]))
    objective = objective.bind(space)
    values = dict(TRUTH, noise_torque=1e-9, measurement_noise=SIGMA_V)
    x = space.to_internal(values)
    lin = objective.linearise(x)
    assert bool(lin.ok)
    np.testing.assert_allclose(
        np.asarray(space.to_values(x)), [values[n] for n in space.names], rtol=1e-12
    )
    d = np.asarray(jax.jacfwd(space.to_values)(x)).diagonal()  # d value / d internal
    scales = [space.index(n) for n in TRUTH]
    F = np.asarray(lin.information)[np.ix_(scales, scales)] / np.outer(d[scales], d[scales])
    np.testing.assert_allclose(F, analytic, rtol=0.01)
