"""Exact likelihood of spontaneous sway under delayed neural feedback (issue 11, item 4).

Model.  The linear SDE about upright has the state
``x = [alpha, alpha', Pade delay states, (int alpha), (n)]``: the quasi-static ankle model (the
passive model with the tendon states folded in; its sway eigenvalue is the full model's to
1e-7) closed by :class:`~stance_jax.model.control.DelayedPD`, linearised by
:func:`stance_jax.linear.state_space` (``model=ClosedLoop(QuasiStaticModel(), DelayedPD(...))``),
and driven through the input-torque channel ``B`` by a torque noise.  The noise is white
(``E w(t) w(s) = sigma_w^2 delta(t - s)``, today's convention) or first-order low-pass,
``n' = -omega_c n + omega_c sigma_w w`` with ``omega_c = 2 pi f_c``: its spectrum is
``sigma_w^2 / (1 + (f / f_c)^2)``, so the white-noise limit ``f_c -> inf`` keeps ``sigma_w``
(N m s^0.5).  Output ``y_k = alpha(t_k) + v_k``, white ``v`` of SD ``sigma_v``.

Discretisation is exact (matrix exponential and the Van Loan integral of the noise), and the
Kalman filter (``jax.lax.scan``) gives the exact Gaussian likelihood for stable and unstable
closed loops alike.  The filter starts from a broad prior on (alpha, alpha'), the controller
states held at their steady state for that sway (a long hold), the noise state at its
stationary variance; the first ``burn_in`` innovations are left out, as in
:mod:`fit.stochastic`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, Float

from stance_jax.analysis.linear import state_space
from stance_jax.model.control import ClosedLoop, DelayedPD, Passive
from stance_jax.model.quasistatic import QuasiStaticModel

CONTROL_FIELDS = ("control_stiffness", "control_damping", "control_delay", "control_integral", "noise_corner_hz")


class LinearSDE(eqx.Module):
    """``x' = A x + B w`` (w white of unit intensity times ``sigma_w``), ``alpha = x[0]``."""

    A: Float[Array, "n n"]
    B: Float[Array, "n 1"]


class ClosedLoopSpec(eqx.Module):
    """Which controller the stochastic objective closes the loop with, and the values of the control
    quantities that are not free: ``fixed`` = (K_p, K_d, tau, K_i, f_c) in SI (a batch carries a
    leading axis).  ``controller``: ``"pd"`` or ``"passive"``; ``integral``/``low_pass`` switch the
    integral state and the noise-filter state on."""

    fixed: Float[Array, "*batch 5"]
    controller: str = eqx.field(static=True, default="pd")
    pade_order: int = eqx.field(static=True, default=4)
    integral: bool = eqx.field(static=True, default=False)
    low_pass: bool = eqx.field(static=True, default=False)

    def values(self, space, v) -> list:
        """(K_p, K_d, tau, K_i, f_c): the free ones from ``v``, the others from ``fixed``."""
        return [space.value(v, name, self.fixed[i]) for i, name in enumerate(CONTROL_FIELDS)]

    def controller_value(self, space, v):
        if self.controller == "passive":
            return Passive()
        kp, kd, tau, ki, _ = self.values(space, v)
        return DelayedPD(kp, kd, tau, ki if self.integral else None, pade_order=self.pade_order)

    def describe(self, space, v) -> dict:
        kp, kd, tau, ki, fc = (float(x) for x in self.values(space, v))
        out = {"name": self.controller}
        if self.controller == "pd":
            out |= {"control_stiffness_Nm_per_rad": kp, "control_damping_Nms_per_rad": kd, "control_delay_s": tau,
                    "control_integral_Nm_per_rad_s": ki if self.integral else None, "pade_order": self.pade_order}
        out["noise"] = {"kind": "low-pass", "corner_Hz": fc} if self.low_pass else {"kind": "white"}
        return out


def closed_loop_sde(params, spec: ClosedLoopSpec, space, v) -> LinearSDE:
    """The linear SDE of the module docstring at parameters ``params`` and free values ``v``."""
    model = ClosedLoop(QuasiStaticModel(), spec.controller_value(space, v))
    ss = state_space(params, jnp.zeros(model.n_states), model=model)   # upright, as fit.stochastic's sway_model
    A, B = ss.A, ss.B
    if not spec.low_pass:
        return LinearSDE(A, B)
    wc = 2 * jnp.pi * spec.values(space, v)[4]
    n = A.shape[0]
    A = jnp.block([[A, B], [jnp.zeros((1, n)), -wc * jnp.ones((1, 1))]])
    B = jnp.zeros((n + 1, 1)).at[n, 0].set(wc)
    return LinearSDE(A, B)


def hold_map(params, spec: ClosedLoopSpec, space, v, n: int) -> Float[Array, "n 2"]:
    """The state after a long hold at (alpha, alpha') as a linear map of (alpha, alpha')."""
    controller = spec.controller_value(space, v)
    cols = [jnp.concatenate([jnp.eye(2)[i], controller.steady_state(*jnp.eye(2)[i])]) for i in range(2)]
    T = jnp.stack(cols, axis=1)
    return jnp.concatenate([T, jnp.zeros((n - T.shape[0], 2))], axis=0)


def discretise(sde: LinearSDE, noise, dt):
    """Exact sampling of ``x' = A x + B sigma w`` (any ``sde`` with ``A`` and ``B``, passive or closed loop):
    ``Ad = expm(A dt)``, ``Qd = int_0^dt e^{As} B sigma^2 B' e^{A's} ds`` (Van Loan)."""
    A = sde.A
    n = A.shape[0]
    Q = noise**2 * (sde.B @ sde.B.T)
    E = jsl.expm(jnp.block([[-A, Q], [jnp.zeros((n, n)), A.T]]) * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def sway_prior(data) -> tuple[Float[Array, "2"], Float[Array, "2 2"]]:
    """The filter's broad start on (alpha, alpha'), set by the data's spread, not by the parameters (so it
    serves stable and unstable models alike): mean (y_0, 0), variances 100x the trace's and its rate's."""
    spread = jnp.var(data.y)
    rate = jnp.var(jnp.diff(data.y)) / data.dt**2
    return jnp.array([data.y[0], 0.0]), 100.0 * jnp.diag(jnp.stack([spread, rate + spread / data.dt**2]))


def kalman(Ad, Qd, R, x0, P0, y):
    """Innovations ``e_k`` and variances ``S_k`` of ``y`` observed as ``x[0] + v`` (lax.scan)."""
    def step(carry, yk):
        x, P = carry
        S = P[0, 0] + R
        e = yk - x[0]
        K = P[:, 0] / S
        x = Ad @ (x + K * e)
        P = P - jnp.outer(K, P[0, :])
        P = Ad @ (0.5 * (P + P.T)) @ Ad.T + Qd
        return (x, P), (e, S)

    _, (e, S) = jax.lax.scan(step, (x0, P0), y)
    return e, S


def closed_loop_innovations(params, spec: ClosedLoopSpec, space, v, data):
    """Kalman innovations of ``data`` (a :class:`~fit.stochastic.StochasticData`) under the closed loop."""
    noise, meas = v[space.index("noise_torque")], v[space.index("measurement_noise")]
    sde = closed_loop_sde(params, spec, space, v)
    n = sde.A.shape[0]
    Ad, Qd = discretise(sde, noise, data.dt)
    T = hold_map(params, spec, space, v, n)
    x0, P0 = sway_prior(data)
    x0, P0 = T @ x0, T @ P0 @ T.T
    if spec.low_pass:
        wc = 2 * jnp.pi * spec.values(space, v)[4]
        P0 = P0.at[n - 1, n - 1].set(noise**2 * wc / 2)
    return kalman(Ad, Qd, meas**2, x0, P0, data.y)


def closed_loop_spectrum(sde: LinearSDE, noise, meas, dt, freqs):
    """One-sided PSD (rad^2/Hz) of the sampled output of any ``sde`` (the passive 2-mode model or a closed
    loop): ``2 sigma_w^2 |G(i 2 pi f)|^2 + 2 sigma_v^2 dt``."""
    n = sde.A.shape[0]

    def gain(s):
        return jnp.linalg.solve(s * jnp.eye(n) - sde.A, sde.B[:, 0].astype(complex))[0]

    G = jax.vmap(gain)(2j * jnp.pi * freqs)
    return 2 * noise**2 * jnp.abs(G) ** 2 + 2 * meas**2 * dt
