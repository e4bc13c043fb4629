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
from typing import final

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from stance_jax.model import AbstractAnkleModel, FullModel
from stance_jax.model import params as P
from stance_jax.model.inputs import TabulatedTorque, ZeroTorque
from stance_jax.model.params import Params
from stance_jax.simulate import integrate
from stance_jax.solver import ArrowSolve, Rodas5, SolverSettings

from .free import NOISE_NUISANCES, FitError
from .groups import ParameterSpace
from .objective import AbstractLeastSquaresObjective, Linearisation
from .release import release_report
from .solvers import FisherScoring
from .traces import as_arrays

FIT_SETTINGS = SolverSettings(
    Rodas5(linear_solve=ArrowSolve()),
    rtol=1e-6,
    atol=1e-9,
    max_steps=20_000,
    adjoint=dfx.ForwardMode(),
    dt0=1e-3,
)
"""Full-model solver of release fits: solver error ~1e-8 rad, below sensor noise (>= 1e-5 rad)."""

QUASISTATIC_FIT_SETTINGS = SolverSettings(
    dfx.Tsit5(), rtol=1e-6, atol=1e-9, max_steps=20_000, adjoint=dfx.ForwardMode(), dt0=1e-3
)
"""Quasi-static-model solver of release fits (measured in ``docs/fitting.md``)."""


def fit_settings(model: AbstractAnkleModel) -> SolverSettings:
    """The solver settings release fits integrate ``model`` with."""
    return FIT_SETTINGS if isinstance(model, FullModel) else QUASISTATIC_FIT_SETTINGS


@final
class TrajectoryData(eqx.Module):
    """A trace to fit: times ``t`` (n,), angles ``y`` (n,), sample ``weight`` (n,) in [0, 1],
    the fitted horizon ``t_end`` (samples later than it are ignored) and the input torque."""

    t: Float[Array, " n"]
    y: Float[Array, " n"]
    weight: Float[Array, " n"]
    t_end: Float[Array, ""]
    torque: eqx.Module = ZeroTorque()

    def up_to(self, horizon) -> TrajectoryData:
        """The same trace (or batch of traces) fitted up to ``horizon`` seconds."""
        return eqx.tree_at(lambda d: d.t_end, self, jnp.full_like(self.t_end, float(horizon)))


@final
class TrajectoryObjective(AbstractLeastSquaresObjective):
    """Objective 3a for the free groups ``space`` (then ``2 (segments - 1)`` segment states).

    ``horizons`` (s) are fitted in turn, each from the previous estimate (the last is the whole
    trace); ``source`` names the trace in reports.  Build one with :meth:`from_trace`.

    ``residuals`` are ``w (alpha_model - y)``; ``value`` is the profiled NLL minus the log prior;
    ``least_squares`` are residuals whose half sum of squares is a monotone function of ``value``
    (exactly, priors included), for least-squares solvers; ``linearise`` gives value, gradient and
    the Gauss-Newton information ``n/SSR J'J`` (plus the prior's curvature) from one forward pass.
    """

    space: ParameterSpace | None = eqx.field(static=True)
    base: Params
    data: TrajectoryData
    model: AbstractAnkleModel = eqx.field(static=True, default=FullModel())
    settings: SolverSettings = eqx.field(static=True, default=FIT_SETTINGS)
    segments: int = eqx.field(static=True, default=1)
    horizons: tuple[float, ...] = eqx.field(static=True, default=())
    source: str = eqx.field(static=True, default="trace")
    name = "trajectory"
    stackable = False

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
        """The free groups' Gaussian negative log prior (0 without priors)."""
        return -self.space.log_prior(self.space.to_values(u[: len(self.space)]), self.base)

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

    @eqx.filter_jit
    def linearise(self, u: Float[Array, " q"]) -> Linearisation:
        jac, (r, ok) = jax.jacfwd(
            lambda x: (lambda ro: (ro[0], ro))(self.residuals(x)), has_aux=True
        )(u)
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
        """Multiple shooting: ``segments`` vmapped solves plus 2 (segments - 1) continuity
        residuals.

        ``u`` ends with the 2 (segments - 1) free segment states (alpha, alpha_dot) after the
        groups of ``space``; the first segment starts as the single-shooting fit does.
        """
        d, p, segments = self.data, len(self.space), self.segments
        v = self.space.to_values(u[:p])
        params = self.space.apply(self.base, v)
        length = (d.t.shape[0] - 1) // segments
        idx = jnp.arange(segments)[:, None] * length + jnp.arange(length + 1)[None, :]
        first = jnp.stack(
            [
                self.space.value(v, "alpha0", d.y[0]),
                self.space.value(v, "alpha_dot0", jnp.zeros(())),
            ]
        )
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
        defects = jnp.concatenate(
            [alpha[:-1, -1] - starts[1:, 0], (end_rate[:-1] - starts[1:, 1]) * dt]
        )
        return jnp.concatenate([fit, tail, defects]), jnp.all(ok)

    @classmethod
    def from_trace(
        cls,
        trace,
        *,
        model: AbstractAnkleModel = FullModel(),
        torque=None,
        segments: int = 1,
        first_horizon: float = 2.0,
        base: Params | None = None,
    ) -> "TrajectoryObjective":
        """The objective of a release or perturbation ``trace`` (``time_s``, ``angle_rad``,
        ``source``) under the known input ``torque`` (a ``TabulatedTorque`` or
        ``(times, values)``; None: none), cut into ``segments`` for multiple shooting, fitted over
        horizons doubling from ``first_horizon`` seconds to the whole trace."""
        t, y = as_arrays(trace)
        if segments < 1 or (segments > 1 and (len(t) - 1) // segments < 10):
            raise FitError(f"segments = {segments}: need >= 1 and >= 10 samples per segment")
        base = P.thesis_parameters() if base is None else base
        P.validate(base, source="fit: base parameters")
        data = TrajectoryData(
            jnp.asarray(t), jnp.asarray(y), jnp.ones(len(t)), jnp.asarray(t[-1]), _torque(torque)
        )
        horizons = (
            (float(t[-1]),) if segments > 1 else tuple(_horizons(float(t[-1]), first_horizon))
        )
        return cls(
            None,
            base,
            data,
            model,
            fit_settings(model),
            segments,
            horizons,
            str(getattr(trace, "source", "trace")),
        )

    def free_quantities(self, free):
        bad = [q.name for q in free if q.name in NOISE_NUISANCES]
        if bad:
            raise FitError(f"{bad} belong to the stochastic objective, not to trajectory fits")
        return list(free)

    def bind(self, space):
        return dataclasses.replace(self, space=space)

    def default_solver(self):
        return FisherScoring()

    def default_max_steps(self):
        return 50

    def start_values(self, given):
        values = self.space.default_start(self.base)
        if "alpha0" in self.space.names:
            values["alpha0"] = float(self.data.y[0])
        self.space.check_start(given, also=self.segment_names())
        return values | {k: float(v) for k, v in given.items()}

    def segment_names(self) -> list[str]:
        """The names of multiple shooting's segment states (after the free quantities in ``u``)."""
        return [f"segment{k}_{q}" for k in range(1, self.segments) for q in ("alpha", "alpha_dot")]

    def internal_start(self, values):
        t, y = np.asarray(self.data.t), np.asarray(self.data.y)
        length = (len(t) - 1) // self.segments
        measured = np.array(
            [[y[k * length], _velocity(t, y, k * length)] for k in range(1, self.segments)]
        ).ravel()
        states = [values.get(n, x) for n, x in zip(self.segment_names(), measured)]
        space_values = {k: v for k, v in values.items() if k in self.space.names}
        return np.concatenate(
            [np.asarray(self.space.to_internal(space_values)), np.asarray(states)]
        )

    def stages(self):
        horizons = self.horizons or (float(self.data.t_end),)
        return [
            (
                eqx.tree_at(lambda o: o.data, self, self.data.up_to(h)),
                f", {self.model.name} model, horizon {h:.1f} s",
            )
            for h in horizons
        ]

    def length(self):
        return int(self.data.t.shape[-1])

    def optimised_form(self, length):
        return dataclasses.replace(self, source="")

    def report(self, u, lin, *, value, seed):
        return release_report(self, u, lin)


def _torque(torque):
    if torque is None:
        return ZeroTorque()
    if isinstance(torque, tuple):
        return TabulatedTorque(
            jnp.asarray(torque[0], dtype=float), jnp.asarray(torque[1], dtype=float)
        )
    return torque


def _horizons(duration, first):
    out, h = [], first
    while h < 0.75 * duration:
        out.append(h)
        h *= 2
    return out + [duration]


def _velocity(t, y, index: int, half_width: int = 3) -> float:
    """Angular velocity at sample ``index`` by a local least-squares line (start of a segment)."""
    lo, hi = max(0, index - half_width), min(len(y), index + half_width + 1)
    tt, yy = t[lo:hi], y[lo:hi]
    return float(np.polyfit(tt - tt.mean(), yy, 1)[0])
