"""Objective 3a: least squares between the simulated angle and a release/perturbation trace.

The angle comes from the nonlinear model (3.15) (``model="full"``, 18 states, stiff: Rodas5) or
from the quasi-static tendon model of :mod:`stance_jax.model.quasistatic` (``model="quasistatic"``,
2 states, non-stiff: Tsit5), integrated by diffrax from the thesis initial condition (static
tendon balance at alpha(0), zero velocities; section 5.3) or from a free
``alpha0``/``alpha_dot0``, with an optional known input torque u(t).  Gradients go through the
solver in forward mode (``diffrax.ForwardMode``): a fit has few free groups, so one solve
carrying p tangents is cheaper than a reverse (adjoint) pass.  The negative log-likelihood
with the residual variance profiled out is ``n/2 log(SSR/n)`` (Gaussian, white residuals).

Long traces can be cut into ``segments`` (multiple shooting): each segment starts from its
own (alpha, alpha_dot) at tendon balance, fitted as nuisances and tied to the end of the
previous segment by continuity residuals weighted like one sample each.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from stance_jax.model import full as dyn
from stance_jax.model import quasistatic as qs
from stance_jax.model.inputs import ZeroTorque
from stance_jax.simulate import SolverSettings, integrate

FIT_SETTINGS = SolverSettings(method="rodas5", rtol=1e-6, atol=1e-9, max_steps=20_000)
"""Full-model solver of release fits: solver error ~1e-8 rad, below sensor noise (>= 1e-5 rad)."""

QUASISTATIC_FIT_SETTINGS = SolverSettings(method="tsit5", rtol=1e-6, atol=1e-9, max_steps=20_000)
"""Quasi-static-model solver of release fits (measured in ``docs/fitting.md``)."""


class TrajectoryData(eqx.Module):
    """A trace to fit: times ``t`` (n,), angles ``y`` (n,), sample ``weight`` (n,) in [0, 1],
    the fitted horizon ``t_end`` (samples later than it are ignored) and the input torque."""

    t: Float[Array, "n"]
    y: Float[Array, "n"]
    weight: Float[Array, "n"]
    t_end: Float[Array, ""]
    torque: eqx.Module = ZeroTorque()


def start_state(alpha0, alpha_dot0, params) -> Float[Array, "18"]:
    """Tendon balance at ``alpha0``; tendon velocities follow the balance at ``alpha_dot0``.

    With ``alpha_dot0 = 0`` this is the thesis initial condition ``dynamics.initial_state``.
    """
    x, x_dot = jax.jvp(lambda a: dyn.tendon_balance(a, params), (alpha0,), (alpha_dot0,))
    return dyn.join_state(alpha0, x, alpha_dot0, x_dot)


@dataclasses.dataclass(frozen=True)
class Model:
    """What a fit integrates: ``rhs(t, state, params, torque)``, the state at (alpha, alpha'),
    the index of alpha' in it (alpha is entry 0 of both) and the solver settings of fits."""

    name: str
    rhs: Callable
    start: Callable
    rate_index: int
    settings: SolverSettings


MODELS = {
    "full": Model("full", dyn.rhs, start_state, 9, FIT_SETTINGS),
    "quasistatic": Model("quasistatic", qs.rhs, lambda a, a_dot, params: jnp.stack([a, a_dot]), 1,
                         QUASISTATIC_FIT_SETTINGS),
}
"""The models of a trajectory fit by name (the full model (3.15); :mod:`stance_jax.model.quasistatic`)."""


def _integrate(model: Model, params, z0, ts: Float[Array, "n"], torque, settings: SolverSettings):
    """States at ``ts`` from ``z0`` at ``ts[0]`` (forward-mode differentiable) and a success flag."""
    sol = integrate(lambda s, z, args: model.rhs(s, z, args[0], args[1]), z0, ts, (params, torque),
                    dataclasses.replace(settings, adjoint="forward"), dt0=1e-3)
    ok = (sol.result == dfx.RESULTS.successful) & jnp.all(jnp.isfinite(sol.ys))
    return sol.ys, ok


def simulate_angle(params, z0, t, t_end, torque=ZeroTorque(), settings: SolverSettings = FIT_SETTINGS,
                   model: str = "full"):
    """alpha at the times ``min(t, t_end)`` from ``z0`` at ``t[0]``; also the solver's result."""
    zs, ok = _integrate(MODELS[model], params, z0, jnp.minimum(t, t_end), torque, settings)
    return zs[:, 0], ok


def residuals(space, base, u, data: TrajectoryData, settings: SolverSettings = FIT_SETTINGS,
              model: str = "full"):
    """Weighted residuals ``w (alpha_model - y)`` (n,) and the solver success flag."""
    v = space.to_values(u)
    params = space.apply(base, v)
    alpha0 = space.value(v, "alpha0", data.y[0])
    alpha_dot0 = space.value(v, "alpha_dot0", jnp.zeros(()))
    alpha, ok = simulate_angle(params, MODELS[model].start(alpha0, alpha_dot0, params), data.t, data.t_end,
                               data.torque, settings, model)
    w = data.weight * (data.t <= data.t_end)
    return w * (alpha - data.y), ok


def segment_residuals(space, base, u, data: TrajectoryData, segments: int,
                      settings: SolverSettings = FIT_SETTINGS, model: str = "full"):
    """Multiple shooting: ``segments`` vmapped solves plus 2 (segments - 1) continuity residuals.

    ``u`` ends with the 2 (segments - 1) free segment states (alpha, alpha_dot) after the
    groups of ``space``; the first segment starts as :func:`residuals` does.
    """
    m = MODELS[model]
    p = len(space)
    v = space.to_values(u[:p])
    params = space.apply(base, v)
    n = data.t.shape[0]
    length = (n - 1) // segments
    idx = jnp.arange(segments)[:, None] * length + jnp.arange(length + 1)[None, :]
    first = jnp.stack([space.value(v, "alpha0", data.y[0]), space.value(v, "alpha_dot0", jnp.zeros(()))])
    starts = jnp.concatenate([first[None], u[p:].reshape(segments - 1, 2)], axis=0)

    def one(start, t):
        zs, ok = _integrate(m, params, m.start(start[0], start[1], params), t, data.torque, settings)
        return zs[:, 0], zs[-1, m.rate_index], ok

    alpha, end_rate, ok = jax.vmap(one)(starts, data.t[idx])
    fit = (data.weight[idx] * (alpha - data.y[idx]))[:, :-1].ravel()
    tail = data.weight[-1:] * (alpha[-1, -1:] - data.y[-1:])
    # continuity of angle and angular velocity (velocity in angle units over one sample)
    dt = data.t[1] - data.t[0]
    defects = jnp.concatenate([alpha[:-1, -1] - starts[1:, 0], (end_rate[:-1] - starts[1:, 1]) * dt])
    return jnp.concatenate([fit, tail, defects]), jnp.all(ok)


def profiled_nll(r: Float[Array, "n"], n_eff) -> Float[Array, ""]:
    """Gaussian negative log-likelihood with the residual variance profiled out: n/2 log(SSR/n)."""
    return 0.5 * n_eff * jnp.log(jnp.sum(r**2) / n_eff)


def velocity_estimate(t, y, index: int, half_width: int = 3):
    """Angular velocity at sample ``index`` by a local least-squares line (start of a segment)."""
    lo, hi = max(0, index - half_width), min(len(y), index + half_width + 1)
    tt, yy = t[lo:hi], y[lo:hi]
    return float(jnp.polyfit(tt - tt.mean(), yy, 1)[0])
