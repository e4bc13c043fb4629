"""A known stimulus in the closed-loop likelihood: its input matrix and its forced response.

About the upright equilibrium the closed loop is ``x' = A x + B sigma_w w + G [u, u', u'']`` with
``G`` the Jacobian (``jax.jacfwd``) of the model's right-hand side with respect to the stimulus,
its rate and its acceleration as the stimulus kind makes them enter the
:class:`~stance_jax.model.inputs.Surroundings`: an external torque through the input torque, a
surface tilt through the body-to-foot angle and rate (tissue, friction, the sensed orientation of
the proprioceptive channel) and the surface inertia, a visual tilt through the sensed orientation
of the visual channel.

The system is linear, so ``x = x_u + x_w``: the forced response ``x_u`` to the known stimulus and
the stochastic sway ``x_w``.  The forced response is computed on the recording's own grid
(interval ``dt``) by the exact first-order-hold recursion of :mod:`fit.known_input` (the readers
interpolate a stimulus linearly, so this is the signal the angle responded to, filtered alike),
from rest; the Kalman filter of :mod:`fit.kalman` then runs on ``y - alpha_u`` at the
likelihood's coarser grid, which gives the same innovations as a filter with the input term.
Both series are taken about their weighted means (the mean angle of a recording is an offset of
the measurement).  At 0.44 deg rms of forced sway the linear response differs from the nonlinear
model's by 1 % of its rms (``tests/test_fit_perturbed.py``); replacing it by the nonlinear
model's own response (RK4 on the recording's grid) moved a 120 s fit's estimates by less than
0.01 standard errors at twice the cost (``docs/fitting.md``), so the likelihood keeps the linear
one.
"""

from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from stance_jax.model import AbstractAnkleModel
from stance_jax.model.inputs import HeldSurroundings
from stance_jax.model.params import Params
from stance_jax.stimulus import KINDS, AbstractStimulus

from .known_input import AbstractHold, FirstOrderHold, drive


@final
class KnownInput(eqx.Module):
    """The stimulus of a trace for the likelihood: ``values`` (N m or rad) at the recording's
    interval ``dt``, of stimulus class ``kind``; the likelihood's sample ``k`` is the recording's
    sample ``k * stride``.  A batch carries a leading axis on ``values`` and ``dt``."""

    values: Float[Array, "*batch m"]
    dt: Float[Array, "*batch"]
    kind: type[AbstractStimulus] = eqx.field(static=True)
    stride: int = eqx.field(static=True)
    hold: AbstractHold = FirstOrderHold()

    def padded(self, n: int) -> "KnownInput":
        """The stimulus held at its last value to cover ``n`` likelihood samples."""
        extra = n * self.stride - self.values.shape[-1]
        return eqx.tree_at(
            lambda k: k.values, self, jnp.pad(self.values, (0, max(extra, 0)), mode="edge")
        )

    def rms(self) -> Float[Array, ""]:
        """The stimulus' root-mean-square about its mean."""
        return jnp.std(self.values)


def known_input(record, t: np.ndarray, stride: int) -> KnownInput | None:
    """The :class:`KnownInput` of a trace's stimulus ``record`` (``kind``, ``values``: a
    :class:`~stance_jax.io.trace.StimulusRecord`, or None) at the sample times ``t`` (s), the
    likelihood taking every ``stride``-th sample."""
    if record is None:
        return None
    return KnownInput(
        jnp.asarray(record.values, dtype=jnp.float64),
        jnp.asarray(t[1] - t[0]),
        kind=KINDS[record.kind],
        stride=stride,
    )


def input_matrix(
    model: AbstractAnkleModel, params: Params, kind: type[AbstractStimulus]
) -> Float[Array, "n 3"]:
    """``G``: ``d(rhs)/d(u, u', u'')`` at the upright equilibrium, the stimulus entering as
    ``kind`` makes it (``jax.jacfwd`` of ``model.rhs``)."""
    z = jnp.zeros(model.n_states)

    def rate(entry):
        held = HeldSurroundings(kind.surroundings_of(entry[0], entry[1], entry[2]))
        return model.rhs(0.0, z, params, held)

    return jax.jacfwd(rate)(jnp.zeros(3))


def response(
    A: Float[Array, "n n"], G: Float[Array, "n 3"], stimulus: KnownInput
) -> Float[Array, " m"]:
    """The sway ``alpha_u`` of ``x' = A x + G [u, u', u'']`` from rest at every recording sample:
    the exact first-order-hold recursion of :mod:`fit.known_input`."""
    Ad = jsl.expm(A * stimulus.dt)
    d = drive(stimulus.hold.gains(A, G, stimulus.dt), stimulus.values)

    def step(x, dk):
        return Ad @ x + dk, x[0]

    return jax.lax.scan(step, jnp.zeros(A.shape[0]), d)[1]


def residual(
    y: Float[Array, " n"],
    weight: Float[Array, " n"],
    A: Float[Array, "s s"],
    G: Float[Array, "s 3"],
    stimulus: KnownInput,
) -> Float[Array, " n"]:
    """``y - alpha_u`` at the likelihood's samples, both about their ``weight``-ed means."""
    alpha = response(A, G, stimulus)[:: stimulus.stride][: y.shape[0]]
    r = y - alpha
    return r - jnp.sum(weight * r) / jnp.sum(weight)
