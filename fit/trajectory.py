"""Objective 3a: least squares between the simulated angle and a release/perturbation trace.

The angle comes from an ankle model of :mod:`stance_jax.model` (``FullModel()``, 18 states,
stiff: Rodas5; or ``QuasiStaticModel()``, 2 states, non-stiff: Tsit5), integrated by diffrax
from static tendon balance at (alpha0, alpha_dot0) (the thesis initial condition at rest,
section 5.3), with an optional known input torque u(t).  Gradients go through the solver in
forward mode (``diffrax.ForwardMode``): a fit has few free groups, so one solve carrying p
tangents is cheaper than a reverse (adjoint) pass.  The negative log-likelihood with the
residual variance profiled out is ``n/2 log(SSR/n)`` (Gaussian, white residuals), plus the
groups' Gaussian priors.

Long traces can be cut into ``segments`` (multiple shooting): each segment starts from its
own (alpha, alpha_dot) at tendon balance, fitted as nuisances and tied to the end of the
previous segment by continuity residuals weighted like one sample each.
"""

from __future__ import annotations

import dataclasses

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from stance_jax.model import AbstractAnkleModel, FullModel
from stance_jax.model.inputs import ZeroTorque
from stance_jax.model.params import Params
from stance_jax.simulate import integrate
from stance_jax.solver import ArrowSolve, Rodas5, SolverSettings

from .groups import ParameterSpace

FIT_SETTINGS = SolverSettings(Rodas5(linear_solve=ArrowSolve()), rtol=1e-6, atol=1e-9,
                              max_steps=20_000, adjoint=dfx.ForwardMode(), dt0=1e-3)
"""Full-model solver of release fits: solver error ~1e-8 rad, below sensor noise (>= 1e-5 rad)."""

QUASISTATIC_FIT_SETTINGS = SolverSettings(dfx.Tsit5(), rtol=1e-6, atol=1e-9, max_steps=20_000,
                                          adjoint=dfx.ForwardMode(), dt0=1e-3)
"""Quasi-static-model solver of release fits (measured in ``docs/fitting.md``)."""


def fit_settings(model: AbstractAnkleModel) -> SolverSettings:
    """The solver settings release fits integrate ``model`` with."""
    return FIT_SETTINGS if isinstance(model, FullModel) else QUASISTATIC_FIT_SETTINGS


class TrajectoryData(eqx.Module):
    """A trace to fit: times ``t`` (n,), angles ``y`` (n,), sample ``weight`` (n,) in [0, 1],
    the fitted horizon ``t_end`` (samples later than it are ignored) and the input torque."""

    t: Float[Array, " n"]
    y: Float[Array, " n"]
    weight: Float[Array, " n"]
    t_end: Float[Array, ""]
    torque: eqx.Module = ZeroTorque()

    def up_to(self, horizon) -> TrajectoryData:
        """The same trace fitted up to ``horizon`` seconds."""
        return dataclasses.replace(self, t_end=jnp.asarray(float(horizon)))


class Linearisation(eqx.Module):
    """An objective at a point: value, gradient, information (Gauss-Newton or Fisher) and success;
    for least-squares objectives also the residuals and their Jacobian."""

    value: Float[Array, ""]
    grad: Float[Array, " p"]
    information: Float[Array, "p p"]
    ok: Bool[Array, ""]
    residuals: Float[Array, " m"] | None = None
    jacobian: Float[Array, "m p"] | None = None


class TrajectoryObjective(eqx.Module):
    """Objective 3a for the free groups ``space`` (then ``2 (segments - 1)`` segment states).

    ``residuals`` are ``w (alpha_model - y)``; ``value`` is the profiled NLL minus the log prior;
    ``least_squares`` are residuals whose half sum of squares is a monotone function of ``value``
    (exactly, priors included), for least-squares solvers; ``linearise`` gives value, gradient and
    the Gauss-Newton information ``n/SSR J'J`` (plus the prior's curvature) from one forward pass.
    """

    space: ParameterSpace = eqx.field(static=True)
    base: Params
    data: TrajectoryData
    model: AbstractAnkleModel = eqx.field(static=True, default=FullModel())
    settings: SolverSettings = eqx.field(static=True, default=FIT_SETTINGS)
    segments: int = eqx.field(static=True, default=1)
    name = "trajectory"

    def residuals(self, u: Float[Array, " q"]) -> tuple[Float[Array, " m"], Bool[Array, ""]]:
        """Weighted residuals (samples, then multiple shooting's continuity defects) and success."""
        if self.segments > 1:
            return self._segment_residuals(u)
        v = self.space.to_values(u)
        params = self.space.apply(self.base, v)
        z0 = self._start(params, v)
        alpha, ok = self._angle(params, z0, jnp.minimum(self.data.t, self.data.t_end))
        d = self.data
        return d.weight * (d.t <= d.t_end) * (alpha - d.y), ok

    def n_eff(self) -> Float[Array, ""]:
        """Residuals that count: samples up to ``t_end`` (by weight) and the continuity defects."""
        d = self.data
        return jnp.sum(d.weight * (d.t <= d.t_end)) + 2 * (self.segments - 1)

    def neg_log_prior(self, u: Float[Array, " q"]) -> Float[Array, ""]:
        return -self.space.log_prior(self.space.to_values(u[: len(self.space)]))

    def value(self, u: Float[Array, " q"]) -> Float[Array, ""]:
        r, ok = self.residuals(u)
        n = self.n_eff()
        value = 0.5 * n * jnp.log(jnp.sum(r**2) / n) + self.neg_log_prior(u)
        return jnp.where(ok & jnp.isfinite(value), value, jnp.inf)

    def least_squares(self, u: Float[Array, " q"]) -> Float[Array, " m"]:
        """``r exp(-log prior / n)``: ``n/2 log(|.|^2 / n)`` of these is :meth:`value`."""
        r, ok = self.residuals(u)
        rho = r * jnp.exp(self.neg_log_prior(u) / self.n_eff())
        return jnp.where(ok, rho, jnp.inf)

    def information(self, u: Float[Array, " q"]) -> Float[Array, "q q"]:
        return self.linearise(u).information

    @eqx.filter_jit
    def linearise(self, u: Float[Array, " q"]) -> Linearisation:
        jac, (r, ok) = jax.jacfwd(lambda x: (lambda ro: (ro[0], ro))(self.residuals(x)), has_aux=True)(u)
        n, ssr = self.n_eff(), jnp.sum(r**2)
        value = 0.5 * n * jnp.log(ssr / n) + self.neg_log_prior(u)
        grad = n / ssr * (jac.T @ r) + jax.grad(self.neg_log_prior)(u)
        info = n / ssr * (jac.T @ jac) + jax.hessian(self.neg_log_prior)(u)
        ok = ok & jnp.isfinite(value) & jnp.all(jnp.isfinite(grad))
        return Linearisation(jnp.where(ok, value, jnp.inf), grad, info, ok, r, jac)

    def _start(self, params, v):
        alpha0 = self.space.value(v, "alpha0", self.data.y[0])
        alpha_dot0 = self.space.value(v, "alpha_dot0", jnp.zeros(()))
        return self.model.state_from_sway(alpha0, alpha_dot0, params)

    def _solve(self, params, z0, ts):
        sol = integrate(self.model, params, z0, ts, self.data.torque, self.settings)
        ys = sol.ys[0]
        ok = (sol.result == dfx.RESULTS.successful) & jnp.all(jnp.isfinite(ys))
        return ys, ok

    def _angle(self, params, z0, ts):
        zs, ok = self._solve(params, z0, ts)
        return jax.vmap(self.model.sway)(zs)[0], ok

    def _segment_residuals(self, u):
        """Multiple shooting: ``segments`` vmapped solves plus 2 (segments - 1) continuity residuals.

        ``u`` ends with the 2 (segments - 1) free segment states (alpha, alpha_dot) after the
        groups of ``space``; the first segment starts as the single-shooting fit does.
        """
        d, p, segments = self.data, len(self.space), self.segments
        v = self.space.to_values(u[:p])
        params = self.space.apply(self.base, v)
        length = (d.t.shape[0] - 1) // segments
        idx = jnp.arange(segments)[:, None] * length + jnp.arange(length + 1)[None, :]
        first = jnp.stack([self.space.value(v, "alpha0", d.y[0]), self.space.value(v, "alpha_dot0", jnp.zeros(()))])
        starts = jnp.concatenate([first[None], u[p:].reshape(segments - 1, 2)], axis=0)

        def one(start, t):
            zs, ok = self._solve(params, self.model.state_from_sway(start[0], start[1], params), t)
            alpha, alpha_dot = jax.vmap(self.model.sway)(zs)
            return alpha, alpha_dot[-1], ok

        alpha, end_rate, ok = jax.vmap(one)(starts, d.t[idx])
        fit = (d.weight[idx] * (alpha - d.y[idx]))[:, :-1].ravel()
        tail = d.weight[-1:] * (alpha[-1, -1:] - d.y[-1:])
        # continuity of angle and angular velocity (velocity in angle units over one sample)
        dt = d.t[1] - d.t[0]
        defects = jnp.concatenate([alpha[:-1, -1] - starts[1:, 0], (end_rate[:-1] - starts[1:, 1]) * dt])
        return jnp.concatenate([fit, tail, defects]), jnp.all(ok)
