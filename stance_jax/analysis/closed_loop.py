"""Closed-loop linear analysis of ``ClosedLoop(plant, DelayedPD(...))``.

The passive plant ``P(s)`` is the jacfwd linearisation of the ankle model (``linear.state_space``):
input the torque about the ankles (the channel the control torque uses), output alpha.
``DelayedPD`` feeds back ``u = -((K_p + K_d s) e^{-s tau} + K_i / s) alpha`` (the integral is not
delayed, as in ``model/control.py``), so the loop transfer function (negative feedback) is

    L(s) = ((K_p + K_d s) e^{-s tau} + K_i / s) P(s)      (= C(s) e^{-s tau} P(s) for K_i = 0),

and the closed loop from a disturbance torque d to alpha is ``T_d(s) = P(s) / (1 + L(s))``.

* **Eigenvalues** of the Pade closed loop: ``closed_loop_state_space`` (jacfwd of ``ClosedLoop``'s
  simulated right-hand side), or the same matrix built by :func:`assemble` from the plant's (A, B)
  and ``pade_realisation`` (used inside bisections and grids; the tests check that the two agree).
* **Exact-delay margins** from ``L(j w)`` with ``e^{-j w tau}`` itself; the delay margin is
  ``phase margin / gain crossover``.
* **Critical delay** (exact): with the loop stable at ``tau = 0``, the roots of
  ``1 + L_0(s) e^{-s tau}`` reach the imaginary axis only at frequencies where ``|L_0(j w)| = 1``
  (``L_0`` = the loop without delay), at ``tau_k = ((arg L_0(j w_k) + pi) mod 2 pi) / w_k``; the
  smallest is the critical delay.  Each crossover is bisected on a log grid and then corrected by
  one Newton step taken from a ``stop_gradient`` point, so the result is differentiable (implicit
  function theorem).
* **Critical K_p**: bisection (optimistix, implicit adjoint) on the largest real part of the Pade
  closed loop's eigenvalues as a function of K_p, between an unstable lower and a stable upper K_p.
  For a PD loop without integral the lower boundary is the static divergence
  ``K_p = -1 / P(0) = m g h - K_passive`` at any delay, as long as the oscillatory boundary lies
  above.
* **Elasticities** ``d ln m / d ln p`` of the largest real part, the dominant oscillatory mode's
  natural frequency and damping ratio w.r.t. ``(K_p, K_d, tau)`` by ``jax.jacfwd``.

Everything is pure ``jnp``; ``jnp.linalg.eigvals`` runs on the CPU.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Complex, Float

from ..model.base import AbstractAnkleModel
from ..model.control import ClosedLoop, DelayedPD, pade_coefficients, pade_realisation
from ..model.full import FullModel
from ..model.params import Params
from . import frequency_domain as fd
from . import linear as lin


class LinearPlant(eqx.Module):
    """The passive plant linearised: ``x' = A x + B (d + u)``, ``alpha = alpha_row x``,
    ``alpha' = rate_row x``."""

    A: Float[Array, "n n"]
    B: Float[Array, "n 1"]
    alpha_row: Float[Array, " n"]
    rate_row: Float[Array, " n"]

    @property
    def state_space(self) -> lin.LinearSystem:
        return lin.LinearSystem(A=self.A, B=self.B, C=self.alpha_row[None, :], D=jnp.zeros((1, 1)))


def linear_plant(
    params: Params, plant: AbstractAnkleModel = FullModel(), *, throw: bool = True
) -> LinearPlant:
    """The plant's jacfwd state space about its static equilibrium, with the rows that read alpha,
    alpha'."""
    return plant_at(lin.state_space(params, model=plant, throw=throw), plant)


def plant_at(ss: lin.StateSpace, plant: AbstractAnkleModel) -> LinearPlant:
    """The :class:`LinearPlant` of ``plant``'s state space ``ss`` (the rows that read alpha,
    alpha' at ``ss.z_eq``)."""
    rows = jax.jacfwd(lambda z: jnp.stack(plant.sway(z)))(ss.z_eq)
    return LinearPlant(A=ss.A, B=ss.B, alpha_row=rows[0], rate_row=rows[1])


def closed_loop_state_space(
    params: Params,
    controller: DelayedPD,
    plant: AbstractAnkleModel = FullModel(),
    *,
    throw: bool = True,
) -> lin.StateSpace:
    """``linear.state_space`` of ``ClosedLoop(plant, controller)``: the Pade closed loop, d to
    alpha."""
    model = ClosedLoop(plant=plant, controller=controller)
    return lin.state_space(params, model=model, throw=throw)


def controller_gains(controller: DelayedPD):
    """``(K_p, K_d, tau, K_i)`` of ``controller`` as float64 arrays (K_i 0 without an integral)."""
    ki = controller.integral
    return (
        jnp.asarray(controller.stiffness, jnp.float64),
        jnp.asarray(controller.damping, jnp.float64),
        jnp.asarray(controller.delay, jnp.float64),
        jnp.zeros(()) if ki is None else jnp.asarray(ki, jnp.float64),
    )


def assemble(plant: LinearPlant, controller: DelayedPD) -> lin.LinearSystem:
    """The Pade closed loop built from the plant's matrices (state ``[plant, Pade, (int alpha)]``).

    ``u = -(C_p xi + D_p g x + K_i w)``, ``xi' = A_p xi + B_p g x``, ``w' = alpha``,
    ``g = K_p alpha_row + K_d rate_row``: the linearisation of ``ClosedLoop``'s right-hand side
    (tests compare the two).
    """
    kp, kd, tau, ki = controller_gains(controller)
    Ap, Bp, Cp, Dp = pade_realisation(tau, controller.pade_order)
    g = (kp * plant.alpha_row + kd * plant.rate_row)[None, :]
    m = controller.pade_order
    top = jnp.concatenate([plant.A - plant.B @ (Dp @ g), -plant.B @ Cp], axis=1)
    mid = jnp.concatenate([Bp @ g, Ap], axis=1)
    A = jnp.concatenate([top, mid], axis=0)
    B = jnp.concatenate([plant.B, jnp.zeros((m, 1))], axis=0)
    C = jnp.concatenate([plant.alpha_row, jnp.zeros(m)])[None, :]
    if controller.integral is not None:
        A = jnp.concatenate(
            [
                jnp.concatenate([A, jnp.concatenate([-ki * plant.B, jnp.zeros((m, 1))])], axis=1),
                jnp.concatenate([plant.alpha_row, jnp.zeros(m + 1)])[None, :],
            ],
            axis=0,
        )
        B = jnp.concatenate([B, jnp.zeros((1, 1))], axis=0)
        C = jnp.concatenate([C, jnp.zeros((1, 1))], axis=1)
    return lin.LinearSystem(A=A, B=B, C=C, D=jnp.zeros((1, 1)))


def undelayed(plant: LinearPlant, controller: DelayedPD) -> lin.LinearSystem:
    """The closed loop at ``tau = 0`` (no Pade states):
    ``u = -(K_p alpha + K_d alpha' + K_i int alpha)``."""
    kp, kd, _, ki = controller_gains(controller)
    g = (kp * plant.alpha_row + kd * plant.rate_row)[None, :]
    A = plant.A - plant.B @ g
    B, C = plant.B, plant.alpha_row[None, :]
    if controller.integral is not None:
        A = jnp.concatenate(
            [
                jnp.concatenate([A, -ki * plant.B], axis=1),
                jnp.concatenate([plant.alpha_row, jnp.zeros(1)])[None, :],
            ],
            axis=0,
        )
        B = jnp.concatenate([B, jnp.zeros((1, 1))], axis=0)
        C = jnp.concatenate([C, jnp.zeros((1, 1))], axis=1)
    return lin.LinearSystem(A=A, B=B, C=C, D=jnp.zeros((1, 1)))


# ------------------------------------------------------------------ frequency domain


def controller_response(
    controller: DelayedPD, omega: Float[ArrayLike, " k"]
) -> Complex[Array, " k"]:
    """``C(j w) = K_p + K_d j w + K_i / (j w)`` (no delay)."""
    kp, kd, _, ki = controller_gains(controller)
    s = 1j * jnp.asarray(omega, jnp.float64)
    return kp + kd * s + ki / s


def delay_response(
    controller: DelayedPD, omega: Float[ArrayLike, " k"], pade_order: int | None = None
) -> Complex[Array, " k"]:
    """``e^{-j w tau}`` exactly (``pade_order=None``) or its Pade approximation of that order."""
    tau = controller_gains(controller)[2]
    omega = jnp.asarray(omega, jnp.float64)
    if pade_order is None:
        return jnp.exp(-1j * omega * tau)
    # N(p) / D(p), p = j w tau, from the coefficients (no vmapped solve: a vmapped solve inside the
    # margins' bisection loop has deadlocked XLA's CPU runtime: docs/troubleshooting.md); equals
    # pade_realisation's.
    c = jnp.asarray(pade_coefficients(pade_order))[::-1]
    p = 1j * omega * tau
    return jnp.polyval(c, -p) / jnp.polyval(c, p)


def loop_response(
    plant: LinearPlant,
    controller: DelayedPD,
    omega: Float[ArrayLike, " k"],
    pade_order: int | None = None,
    *,
    delayed: bool = True,
) -> Complex[Array, " k"]:
    """Loop transfer function ``L(j w)`` (negative feedback).

    PD part delayed, integral part not (as ``DelayedPD``):
    ``L = ((K_p + K_d s) e^{-s tau} + K_i / s) P``. ``pade_order=None``: the exact delay;
    ``delayed=False``: ``L_0``, without the delay.
    """
    kp, kd, _, ki = controller_gains(controller)
    omega = jnp.asarray(omega, jnp.float64)
    s = 1j * omega
    delay = delay_response(controller, omega, pade_order) if delayed else jnp.ones_like(s)
    return ((kp + kd * s) * delay + ki / s) * fd.frequency_response(plant.state_space, omega)


def disturbance_response(
    plant: LinearPlant,
    controller: DelayedPD,
    omega: Float[ArrayLike, " k"],
    pade_order: int | None = None,
) -> Complex[Array, " k"]:
    """Closed-loop response from a disturbance torque to alpha, ``P / (1 + L)`` (rad / N m)."""
    P = fd.frequency_response(plant.state_space, omega)
    return P / (1.0 + loop_response(plant, controller, omega, pade_order))


class LoopMargins(eqx.Module):
    """Margins of ``L`` (as ``frequency_domain.Margins``) and the delay margin
    ``phase margin / gain crossover`` (s)."""

    gain_margin: Float[Array, "*b"]
    gain_margin_db: Float[Array, "*b"]
    phase_margin_deg: Float[Array, "*b"]
    phase_crossover: Float[Array, "*b"]
    gain_crossover: Float[Array, "*b"]
    delay_margin: Float[Array, "*b"]


def loop_margins(
    plant: LinearPlant,
    controller: DelayedPD,
    pade_order: int | None = None,
    omega_min: float = 1e-2,
    omega_max: float = 1e3,
    points: int = 6000,
) -> LoopMargins:
    """Gain, phase and delay margins of ``L`` (exact delay unless ``pade_order``),
    ``control.margin``'s rules."""
    m = fd.margins(
        lambda w: loop_response(plant, controller, w, pade_order), omega_min, omega_max, points
    )
    delay_margin = jnp.radians(m.phase_margin_deg) / m.gain_crossover
    return LoopMargins(
        gain_margin=m.gain_margin,
        gain_margin_db=m.gain_margin_db,
        phase_margin_deg=m.phase_margin_deg,
        phase_crossover=m.phase_crossover,
        gain_crossover=m.gain_crossover,
        delay_margin=delay_margin,
    )


# ------------------------------------------------------------------ critical delay


def critical_delay(
    plant: LinearPlant,
    controller: DelayedPD,
    omega_min: float = 1e-2,
    omega_max: float = 1e3,
    points: int = 6000,
    max_crossings: int = 8,
) -> Float[Array, ""]:
    """The smallest delay at which the exact-delay closed loop loses stability, for the controller's
    gains.

    0 where the loop is unstable already without delay; ``inf`` where ``|L_0| = 1`` nowhere in
    ``[omega_min, omega_max]`` (stable for every delay).  Differentiable in the gains (module
    docstring); the controller's own ``delay`` is not used.  Needs ``integral=None`` (with an
    undelayed integral the delay is not a pure phase shift of the loop: use
    :func:`critical_delay_pade`).
    """
    if controller.integral is not None:
        raise ValueError(
            "critical_delay: the controller has an integral term; the exact crossover formula "
            "needs integral=None (use critical_delay_pade)"
        )
    _, taus, _ = _crossovers(plant, controller, omega_min, omega_max, points, max_crossings)
    stable_undelayed = lin.max_real_part(undelayed(plant, controller)) < 0
    return jnp.where(stable_undelayed, jnp.min(taus), 0.0)


def _crossovers(plant, controller, omega_min, omega_max, points, max_crossings):
    """``(w_k, tau_k, rising_k)`` where ``|L_d(j w_k)| = 1``: ``L_d`` the delayed part of the loop
    seen by the undelayed rest (``(K_p + K_d s) P / (1 + K_i P / s)``, ``L_0`` without integral),
    ``tau_k`` the smallest delay putting a root at ``j w_k``, ``rising_k`` whether ``|L_d|`` rises
    there; ``tau_k = inf`` in unused slots."""
    kp, kd, _, ki = controller_gains(controller)

    def loop0(u):  # L_d at omega = e^u, u of any shape
        w = jnp.exp(jnp.ravel(u))
        P = fd.frequency_response(plant.state_space, w)
        return ((kp + kd * 1j * w) * P / (1.0 + ki * P / (1j * w))).reshape(jnp.shape(u))

    def log_gain(u):
        return jnp.log(jnp.abs(loop0(u)))

    grid = jnp.linspace(jnp.log(omega_min), jnp.log(omega_max), points)
    u, valid = fd._bisect_crossings(log_gain, grid, log_gain(grid), max_crossings, 60)
    u = jax.lax.stop_gradient(u)
    value, slope = jax.jvp(log_gain, (u,), (jnp.ones_like(u),))
    u = u - value / jnp.where(valid, slope, 1.0)
    w = jnp.exp(u)
    taus = jnp.where(valid, jnp.remainder(jnp.angle(loop0(u)) + jnp.pi, 2 * jnp.pi) / w, jnp.inf)
    return w, taus, slope > 0


def exact_unstable_roots(
    plant: LinearPlant,
    controller: DelayedPD,
    omega_min: float = 1e-2,
    omega_max: float = 1e3,
    points: int = 6000,
    max_crossings: int = 8,
) -> Float[Array, ""]:
    """Characteristic roots in the right half-plane of the closed loop with the exact delay (NaN if
    the loop has no finite linearisation): 0 is stable.

    The undelayed loop's unstable roots, plus 2 for every delay ``tau_k + 2 pi m / w_k < tau``
    (m = 0, 1, ...) at which a pair crosses the imaginary axis at a crossover of
    :func:`_crossovers`: rightwards where ``|L_d|`` falls through 1, leftwards where it rises
    (Cooke & van den Driessche 1986).  Crossovers outside ``[omega_min, omega_max]`` are not seen.
    """
    w, taus, rising = _crossovers(plant, controller, omega_min, omega_max, points, max_crossings)
    tau = controller_gains(controller)[2]
    passed = jnp.where(tau > taus, jnp.floor((tau - taus) * w / (2 * jnp.pi)) + 1, 0.0)
    lam = lin.eigenvalues(undelayed(plant, controller))
    count = jnp.sum(lam.real > 0) + 2 * jnp.sum(jnp.where(rising, -passed, passed))
    return jnp.where(jnp.all(jnp.isfinite(lam)), count, jnp.nan)


def _max_real(plant: LinearPlant, controller: DelayedPD) -> Float[Array, ""]:
    return lin.max_real_part(assemble(plant, controller))


def critical_delay_pade(
    plant: LinearPlant,
    controller: DelayedPD,
    order: int,
    lower: float = 1e-3,
    upper: float = 2.0,
    tol: float = 1e-10,
) -> Float[Array, ""]:
    """Critical delay by bisection on the largest real part of the order-``order`` Pade closed loop
    (stable at ``lower``, unstable at ``upper``; NaN otherwise)."""

    def f(tau, args):
        return _max_real(plant, dataclasses.replace(controller, delay=tau, pade_order=order))

    return _bisect(f, lower, upper, tol)


def _bisect(f, lower, upper, tol):
    """Root of ``f`` in ``[lower, upper]``; NaN where the signs at the ends do not differ (no error
    raised: an unbracketed call bisects a stand-in line instead, so it also runs under vmap)."""
    lower = jnp.asarray(lower, jnp.float64)
    upper = jnp.asarray(upper, jnp.float64)
    f_lower, f_upper = f(lower, None), f(upper, None)
    bracketed = jnp.sign(f_lower) * jnp.sign(f_upper) < 0
    rising = jnp.where(f_lower < f_upper, 1.0, -1.0)
    mid = 0.5 * (lower + upper)

    def safe(x, args):
        return jnp.where(bracketed, rising * f(x, args), x - mid)

    # safe rises, so flip=False: flip="detect" would add an error callback under vmap
    # (docs/troubleshooting.md)
    sol = optx.root_find(
        safe,
        optx.Bisection(rtol=tol, atol=tol, flip=False),
        mid,
        args=None,
        options=dict(lower=lower, upper=upper),
        max_steps=300,
        throw=False,
    )
    return jnp.where(bracketed & (sol.result == optx.RESULTS.successful), sol.value, jnp.nan)


def critical_stiffness(
    plant: LinearPlant,
    controller: DelayedPD,
    lower: Float[ArrayLike, ""] | None = None,
    upper: Float[ArrayLike, ""] | None = None,
    tol: float = 1e-11,
) -> Float[Array, ""]:
    """The smallest stabilising K_p (N m/rad) for the controller's K_d, tau, K_i: bisection on the
    Pade closed loop.

    ``upper`` must be stable (default: the controller's K_p where that is stable, else 0);
    ``lower`` (default ``-1/P(0) - (|1/P(0)| + K_p) / 4``, below the static divergence of a PD
    loop) unstable; NaN otherwise.  Differentiable (optimistix's implicit adjoint).
    """
    k_static = lin.static_stiffness(plant.state_space)
    kp = controller_gains(controller)[0]
    # upper: the given K_p if it is stable, else K_p = 0 (K_d and the delay kept) if that is stable
    if upper is None:
        stable_at = lambda k: _max_real(plant, dataclasses.replace(controller, stiffness=k)) < 0  # noqa: E731
        upper = jnp.where(stable_at(kp) | ~stable_at(jnp.zeros(())), kp, 0.0)
    lower = -k_static - 0.25 * (jnp.abs(k_static) + jnp.abs(kp)) if lower is None else lower

    def f(k, args):
        return _max_real(plant, dataclasses.replace(controller, stiffness=k))

    return _bisect(f, lower, upper, tol)


# ------------------------------------------------------------------ stability region


def stability_region(
    plant: LinearPlant,
    stiffness: Float[ArrayLike, " i"],
    damping: Float[ArrayLike, " j"],
    delay: Float[ArrayLike, " k"],
    integral: float | None = None,
    pade_order: int = 4,
) -> tuple[Bool[Array, "i j k"], Float[Array, "i j k"]]:
    """``(stable, max_real_part)`` of the Pade closed loop on the grid ``K_p x K_d x tau``
    (vmapped)."""

    def one(kp, kd, tau):
        c = DelayedPD(stiffness=kp, damping=kd, delay=tau, integral=integral, pade_order=pade_order)
        return _max_real(plant, c)

    f = jax.vmap(jax.vmap(jax.vmap(one, (None, None, 0)), (None, 0, None)), (0, None, None))
    re = f(
        jnp.asarray(stiffness, jnp.float64),
        jnp.asarray(damping, jnp.float64),
        jnp.asarray(delay, jnp.float64),
    )
    return re < 0, re
