"""A known input to the linear stochastic sway, sampled exactly.

``x' = A x + B sigma_w w + G0 u + G1 u' + G2 u''`` with ``u`` a known scalar stimulus sampled at
``t_k = k dt`` (``G = [G0 G1 G2]``; the rate terms come from a surface tilt, which enters through
the body-to-surface angle and its rate, and from a visual tilt, through the sensed rate).  Between
the samples ``u`` follows a hold.  The substitution

    x = z + L u + G2 u',    L = G1 + A G2,    H = G0 + A G1 + A^2 G2

turns the system into ``z' = A z + B sigma_w w + H u``: ``z`` is continuous whatever the hold, and
the impulses of ``u'`` and ``u''`` at the samples become exact jumps of ``x``.  Over one interval,
with ``u = u_k + s (u_{k+1} - u_k) / dt``,

    z_{k+1} = Ad z_k + h1 u_k + h2 (u_{k+1} - u_k) + (noise of fit.kalman.discretise),
    h1 = int_0^dt e^{A s} ds H,    h2 = int_0^dt e^{A (dt - s)} s ds H / dt,

all three from one exponential, ``expm([[A dt, H dt, 0], [0, 0, 1], [0, 0, 0]]) =
[[Ad, h1, h2], [0, 1, 1], [0, 0, 1]]``.  The sample ``x_k`` is the state just before ``t_k``
(``x(t_k^-)``): it has seen the input up to the sample, not the impulse at it.  Then

    x_{k+1} = Ad x_k + d_k + eta_k,    d_k = Gamma [u_{k-1}, u_k, u_{k+1}]

with the hold's ``Gamma`` (n, 3), which depends on ``A``, ``G`` and ``dt`` only: compute it once
per parameter value (:func:`discretise_with_input`), the drive ``d`` once per trace and parameter
value (:func:`drive`), and filter with :func:`fit.kalman.kalman_with_input`.
"""

import abc

import equinox as eqx
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, ArrayLike, Float

from .kalman import LinearSDE, discretise


class DrivenSDE(eqx.Module):
    """``x' = A x + B sigma_w w + G [u, u', u'']`` (``G``'s columns ``G0, G1, G2``: zeros where a
    term is absent), ``alpha = x[0]``."""

    A: Float[Array, "n n"]
    B: Float[Array, "n 1"]
    G: Float[Array, "n 3"]


def _interval(
    A: Float[Array, "n n"], H: Float[Array, " n"], dt: Float[ArrayLike, ""]
) -> tuple[Float[Array, "n n"], Float[Array, " n"], Float[Array, " n"]]:
    """``Ad, h1, h2`` of a ramp input through ``H`` over one interval (the module's exponential)."""
    n = A.shape[0]
    M = jnp.zeros((n + 2, n + 2))
    M = M.at[:n, :n].set(A * dt).at[:n, n].set(H * dt).at[n, n + 1].set(1.0)
    E = jsl.expm(M)
    return E[:n, :n], E[:n, n], E[:n, n + 1]


class AbstractHold(eqx.Module):
    """How the stimulus runs between its samples; ``gains`` gives the drive's ``Gamma``."""

    @abc.abstractmethod
    def gains(
        self, A: Float[Array, "n n"], G: Float[Array, "n 3"], dt: Float[ArrayLike, ""]
    ) -> Float[Array, "n 3"]:
        """``Gamma``: the columns multiply ``u_{k-1}, u_k, u_{k+1}``."""


class ZeroOrderHold(AbstractHold):
    """``u = u_k`` on ``[t_k, t_{k+1})`` (a stimulus played by a zero-order-hold DAC).

    ``u'`` is a train of impulses ``(u_k - u_{k-1}) delta(t - t_k)``, so ``G1`` makes the jumps
    ``G1 (u_k - u_{k-1})`` at the samples; here ``L = G1`` and ``x_k = z_k + G1 u_{k-1}``:

        Gamma = [-Ad G1,  h1 + G1,  0]    (H = G0 + A G1; h2 unused).

    ``G2`` must be zero: ``u''`` would be the derivative of an impulse, and ``G2 u''`` would put an
    impulse into the state itself (``x = z + L u + G2 u'``), which has no value at the samples.
    """

    def gains(
        self, A: Float[Array, "n n"], G: Float[Array, "n 3"], dt: Float[ArrayLike, ""]
    ) -> Float[Array, "n 3"]:
        G = eqx.error_if(G, jnp.any(G[:, 2] != 0), "a zero-order hold takes no u'' term: G2 != 0")
        G0, G1 = G[:, 0], G[:, 1]
        Ad, h1, _ = _interval(A, G0 + A @ G1, dt)
        return jnp.stack([-Ad @ G1, h1 + G1, jnp.zeros_like(G1)], axis=1)


class FirstOrderHold(AbstractHold):
    """``u`` linear between the samples (a recorded stimulus, linearly interpolated).

    ``u' = (u_{k+1} - u_k) / dt`` on the interval; ``u''`` is a train of impulses of size
    ``(u_{k+1} - 2 u_k + u_{k-1}) / dt`` at the samples, which ``G2`` turns into jumps.  With
    ``x_k = z_k + L u_k + g (u_k - u_{k-1})``, ``g = G2 / dt``:

        Gamma = [Ad g,  h1 - h2 - Ad (L + g) - g,  h2 + L + g].
    """

    def gains(
        self, A: Float[Array, "n n"], G: Float[Array, "n 3"], dt: Float[ArrayLike, ""]
    ) -> Float[Array, "n 3"]:
        G0, G1, G2 = G[:, 0], G[:, 1], G[:, 2]
        L, g = G1 + A @ G2, G2 / dt
        Ad, h1, h2 = _interval(A, G0 + A @ L, dt)
        return jnp.stack([Ad @ g, h1 - h2 - Ad @ (L + g) - g, h2 + L + g], axis=1)


def discretise_with_input(
    sde: DrivenSDE, hold: AbstractHold, noise: Float[ArrayLike, ""], dt: Float[ArrayLike, ""]
) -> tuple[Float[Array, "n n"], Float[Array, "n n"], Float[Array, "n 3"]]:
    """``Ad, Qd`` (:func:`fit.kalman.discretise`) and the hold's ``Gamma``: everything the filter
    needs that depends on the parameters but not on the stimulus."""
    Ad, Qd = discretise(LinearSDE(sde.A, sde.B), noise, dt)
    return Ad, Qd, hold.gains(sde.A, sde.G, dt)


def drive(
    gains: Float[Array, "n 3"],
    u: Float[ArrayLike, " N"],
    u_before: Float[ArrayLike, ""] | None = None,
) -> Float[Array, "N n"]:
    """``d_k = Gamma [u_{k-1}, u_k, u_{k+1}]`` for every sample.  Before the record the stimulus is
    ``u_before`` (default ``u_0``: at rest); after it, ``u_{N-1}`` (that row is not used)."""
    u = jnp.asarray(u)
    u_before = u[:1] if u_before is None else jnp.reshape(u_before, (1,))
    U = jnp.stack([jnp.concatenate([u_before, u[:-1]]), u, jnp.concatenate([u[1:], u[-1:]])], 1)
    return U @ gains.T
