"""Objective 3b: a noise torque drives the linearised dynamics; maximum likelihood by Kalman filter.

Model.  About the upright equilibrium the linearisation (3.18)-(3.19) ``z' = A z + B w`` of the
objective's ``model`` is driven by a torque noise ``w`` about the ankles with intensity
``sigma_w`` (``E w(t) w(s) = sigma_w^2 delta(t - s)``, N m s^1/2; :class:`WhiteNoise`, or
first-order low-pass, :class:`LowPassNoise`) and observed as ``y_k = alpha(t_k) + epsilon_k``
with a measurement error of standard deviation ``sigma_v`` (rad) that is the reader's
(:mod:`fit.measurement`: white, or the smooth error of force plates and low-passed motion capture,
its states appended to the filter's).

Passive full model.  The 16 tendon states relax at 550-4700 rad/s, 2-3 orders of magnitude above
the sway pair (~6.5 rad/s) and above the Nyquist rate of any sway recording.  We keep the two
slowest modes exactly (modal truncation): their right and left invariant subspaces come from a
few steps of inverse subspace iteration (``A^-1`` amplifies the slow pair by
|lambda_fast / lambda_slow| > 80 per step), and the 2-state model is written in the physical
coordinates (alpha, alpha_dot).  Its eigenvalues are exactly the sway pair of the full model,
stable or not; what is dropped is the fast modes' quasi-static share of the output, below 1e-3
of the static gain.

Neural feedback.  ``ClosedLoop(QuasiStaticModel(), DelayedPD(...))`` (the quasi-static plant: its
sway eigenvalue is the full model's to 1e-7) is linearised with its Pade delay states; the
controller's free gains (:class:`~fit.free.ControlGain`) replace its fields.  Low-pass noise
adds the state ``n' = -omega_c n + omega_c sigma_w w`` (``omega_c = 2 pi f_c``; spectrum
``sigma_w^2 / (1 + (f / f_c)^2)``, so ``f_c -> inf`` is the white noise of the same ``sigma_w``).

Likelihood.  The Kalman filter (:mod:`fit.kalman`) gives the exact Gaussian likelihood for
stable *and* unstable systems.  It starts from a broad prior on (alpha, alpha_dot) set by the
data's spread, the controller states held at their steady state for that sway, the noise state
at its stationary variance; the first ``burn_in`` innovations are left out.
"""

import dataclasses
import math
from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Real

from stance_jax.analysis.linear import state_space
from stance_jax.model import AbstractAnkleModel, FullModel, QuasiStaticModel
from stance_jax.model import params as P
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.model.params import Params

from .free import NOISE_NUISANCES, ControlGain, FitError, NoiseCorner, Nuisance
from .groups import ParameterSpace
from .kalman import LinearSDE, discretise, kalman, sway_prior
from .measurement import SmoothMeasurement, WhiteMeasurement, for_trace
from .objective import AbstractObjective, Linearisation
from .perturbed import KnownInput, input_matrix, known_input, residual
from .solvers import FisherScoring
from .spontaneous import report, start_values
from .traces import as_arrays, subsample

ACTIVE_MAXITER = 200
"""Iteration cap of fits under feedback (quasi-Newton, optx.BFGS, by default)."""


@final
class StochasticData(eqx.Module):
    """A sway trace for the likelihood: angles ``y`` (n,) about their mean, sample interval ``dt``
    and sample ``weight`` (0: padding); a batch carries a leading axis on each."""

    y: Float[Array, "*batch n"]
    dt: Float[Array, "*batch"]
    weight: Float[Array, "*batch n"]

    def padded(self, n: int) -> "StochasticData":
        """The trace padded with zero-weight samples to ``n``."""
        extra = n - self.y.shape[-1]
        return StochasticData(
            jnp.pad(self.y, (0, extra)), self.dt, jnp.pad(self.weight, (0, extra))
        )


@final
class WhiteNoise(eqx.Module):
    """White torque noise: ``E w(t) w(s) = sigma_w^2 delta(t - s)``."""

    def describe(self, corner) -> dict:
        return {"kind": "white"}


@final
class LowPassNoise(eqx.Module):
    """First-order low-pass torque noise of corner ``corner_hz`` (the start value where the
    corner is free, :class:`~fit.free.NoiseCorner`)."""

    corner_hz: Real[Array, ""] | float = 1.0

    def __check_init__(self):
        if isinstance(self.corner_hz, (int, float)) and not (
            math.isfinite(self.corner_hz) and self.corner_hz > 0
        ):
            raise FitError(
                f"noise corner {self.corner_hz!r} Hz: expected a positive finite frequency"
            )

    def describe(self, corner) -> dict:
        return {"kind": "low-pass", "corner_Hz": float(corner)}


def sway_model(params: Params, iterations: int = 6) -> LinearSDE:
    """Modal truncation of the full model's linearisation to its two slowest modes."""
    ss = state_space(params, jnp.zeros(18))
    A, B = ss.A, ss.B
    n = A.shape[0]
    lu = jsl.lu_factor(A)
    start = jnp.eye(n)[:, [0, 9]]

    def iterate(trans):
        def step(V, _):
            V = jsl.lu_solve(lu, V, trans=trans)
            return jnp.linalg.qr(V)[0], None

        return jax.lax.scan(step, start, None, length=iterations)[0]

    V, W = iterate(0), iterate(1)  # right and left slow invariant subspaces
    Ar = jnp.linalg.solve(W.T @ V, W.T @ A @ V)
    Br = jnp.linalg.solve(W.T @ V, W.T @ B)
    T = V[jnp.array([0, 9]), :]  # (alpha, alpha_dot) = T x_r
    A2 = T @ Ar @ jnp.linalg.inv(T)
    return LinearSDE(A=A2, B=T @ Br)  # the 2-state sway model, x = (alpha, alpha_dot)


def innovations(model: LinearSDE, noise, meas, data: StochasticData):
    """Kalman-filter innovations ``e_k`` and their variances ``S_k`` of ``data.y`` under the
    2-state ``model``, from the data's broad prior."""
    Ad, Qd = discretise(model, noise, data.dt)
    return kalman(Ad, Qd, meas**2, *sway_prior(data), data.y)


def _low_pass(sde: LinearSDE, corner) -> LinearSDE:
    """``sde`` driven through the noise state of :class:`LowPassNoise`."""
    A, B = sde.A, sde.B
    wc = 2 * jnp.pi * corner
    n = A.shape[0]
    A = jnp.block([[A, B], [jnp.zeros((1, n)), -wc * jnp.ones((1, 1))]])
    return LinearSDE(A, jnp.zeros((n + 1, 1)).at[n, 0].set(wc))


@final
class StochasticObjective(AbstractObjective):
    """Objective 3b over the free quantities ``space`` (``noise_torque`` and
    ``measurement_noise`` among them): the Kalman-filter NLL
    ``sum_k w_k (log(2 pi S_k) + e_k^2 / S_k) / 2`` of the innovations, minus the log prior;
    samples with zero ``weight`` (padding) and the first ``burn_in`` are left out.
    ``linearise`` gives the value, its gradient and the expected (Fisher) information from
    forward-mode derivatives of the innovations (one pass with p tangents, no second
    derivatives): ``F = sum_k w_k [de' de / S + (dS' dS) / (2 S^2)]``.

    ``model``: ``FullModel()`` (passive; modal truncation, module docstring), any other passive
    model of two states (``QuasiStaticModel()``), or ``ClosedLoop(QuasiStaticModel(),
    controller)``; ``noise``: :class:`WhiteNoise` or :class:`LowPassNoise`.  ``recording`` is
    the trace at its own rate (for the report's sway metrics), ``subsampled`` whether ``data``
    was subsampled from it.  Build one with :meth:`from_trace`.
    """

    space: ParameterSpace | None = eqx.field(static=True)
    base: Params
    data: StochasticData
    burn_in: int = eqx.field(static=True, default=2)
    model: AbstractAnkleModel = FullModel()
    noise: WhiteNoise | LowPassNoise = WhiteNoise()
    measurement: WhiteMeasurement | SmoothMeasurement = WhiteMeasurement()
    recording: StochasticData | None = None
    stimulus: KnownInput | None = None
    source: str = eqx.field(static=True, default="trace")
    subsampled: bool = eqx.field(static=True, default=False)
    name = "stochastic"
    stackable = True

    def __check_init__(self):
        if isinstance(self.model, ClosedLoop) and not isinstance(
            self.model.plant, QuasiStaticModel
        ):
            raise FitError(
                "stochastic fits under feedback take ClosedLoop(QuasiStaticModel(), "
                "controller): the full model's tendon states relax far faster than the "
                "sway and its controller states"
            )
        if self.stimulus is not None and isinstance(self.model, FullModel):
            raise FitError(
                "a known stimulus takes QuasiStaticModel() or ClosedLoop(QuasiStaticModel(), "
                "controller): the full model's modal truncation has no stimulus entry"
            )
        if not isinstance(self.model, (ClosedLoop, FullModel)) and self.model.n_states != 2:
            raise FitError(
                f"model {self.model.name!r}: a passive stochastic fit takes FullModel() "
                "(its two slowest modes) or a two-state model"
            )

    @property
    def controller(self):
        """The feedback controller (None for a passive model)."""
        return self.model.controller if isinstance(self.model, ClosedLoop) else None

    @property
    def feedback(self) -> bool:
        """Whether the model is under delayed PD feedback."""
        return isinstance(self.controller, DelayedPD)

    def controller_at(self, v: Float[Array, " p"]):
        """The controller with its free gains at the values ``v``."""
        controller = self.controller
        for i, q in enumerate(self.space.groups):
            if isinstance(q, ControlGain):
                controller = eqx.tree_at(lambda c, g=q.gain: getattr(c, g), controller, v[i])
        return controller

    def corner_at(self, v: Float[Array, " p"]):
        """The corner (Hz) of low-pass noise at the values ``v`` (None for white noise)."""
        if not isinstance(self.noise, LowPassNoise):
            return None
        return self.space.value(v, NoiseCorner.name, self.noise.corner_hz)

    def model_at(self, v: Float[Array, " p"]) -> tuple[Params, AbstractAnkleModel]:
        """The parameters and the model (its controller's free gains set) at the values ``v``."""
        params = self.space.apply(self.base, v)
        if self.controller is None:
            return params, self.model
        return params, ClosedLoop(self.model.plant, self.controller_at(v))

    def sde(self, v: Float[Array, " p"]) -> LinearSDE:
        """The linear SDE at the values ``v`` of the free quantities."""
        params, model = self.model_at(v)
        if isinstance(model, FullModel):
            sde = sway_model(params)
        else:
            ss = state_space(params, jnp.zeros(model.n_states), model=model)  # upright
            sde = LinearSDE(ss.A, ss.B)
        corner = self.corner_at(v)
        return sde if corner is None else _low_pass(sde, corner)

    def sway(self, v: Float[Array, " p"], sde: LinearSDE) -> Float[Array, " n"]:
        """The sway the filter of ``sde`` (:meth:`sde` at ``v``) sees: the data, less the forced
        response to the known stimulus (:mod:`fit.perturbed`) where there is one."""
        if self.stimulus is None:
            return self.data.y
        params, model = self.model_at(v)
        m = model.n_states  # low-pass noise appends its state after the model's
        G = input_matrix(model, params, self.stimulus.kind)
        return residual(self.data.y, self.data.weight, sde.A[:m, :m], G, self.stimulus)

    def _filter_start(self, v, noise, n):
        """The filter's start: the data's broad prior on the sway, the controller held, the noise
        state at its stationary variance."""
        x0, P0 = sway_prior(self.data)
        if self.controller is None and n == 2:
            return x0, P0
        controller = self.controller_at(v) if self.controller is not None else None
        held = 0 if controller is None else controller.n_states
        cols = [
            jnp.concatenate([jnp.eye(2)[i], controller.steady_state(*jnp.eye(2)[i])])
            if controller is not None
            else jnp.eye(2)[i]
            for i in range(2)
        ]
        T = jnp.concatenate([jnp.stack(cols, axis=1), jnp.zeros((n - 2 - held, 2))], axis=0)
        x0, P0 = T @ x0, T @ P0 @ T.T
        corner = self.corner_at(v)
        if corner is not None:
            P0 = P0.at[n - 1, n - 1].set(noise**2 * 2 * jnp.pi * corner / 2)
        return x0, P0

    def innovations(self, u: Float[Array, " p"]):
        """Kalman innovations and their variances at ``u``."""
        v = self.space.to_values(u)
        noise, meas = (v[self.space.index(n)] for n in NOISE_NUISANCES)
        sde = self.sde(v)
        Ad, Qd = discretise(sde, noise, self.data.dt)
        x0, P0 = self._filter_start(v, noise, sde.A.shape[0])
        Ad, Qd, x0, P0, c, R = self.measurement.augment(Ad, Qd, x0, P0, meas, self.data.dt)
        return kalman(Ad, Qd, R, x0, P0, self.sway(v, sde), c)

    def weights(self) -> Float[Array, " n"]:
        return self.data.weight * (jnp.arange(self.data.y.shape[0]) >= self.burn_in)

    def neg_log_prior(self, u: Float[Array, " p"]) -> Float[Array, ""]:
        """The free quantities' Gaussian negative log prior (0 without priors)."""
        return -self.space.log_prior(self.space.to_values(u), self.base)

    def value(self, u: Float[Array, " p"]) -> Float[Array, ""]:
        e, S = self.innovations(u)
        value = 0.5 * jnp.sum(
            self.weights() * (jnp.log(2 * jnp.pi * S) + e**2 / S)
        ) + self.neg_log_prior(u)
        return jnp.where(jnp.isfinite(value), value, jnp.inf)

    @eqx.filter_jit
    def linearise(self, u: Float[Array, " p"]) -> Linearisation:
        (de, dS), (e, S) = jax.jacfwd(
            lambda x: (lambda es: (es, es))(self.innovations(x)), has_aux=True
        )(u)
        w = self.weights()
        value = 0.5 * jnp.sum(w * (jnp.log(2 * jnp.pi * S) + e**2 / S)) + self.neg_log_prior(u)
        grad = jnp.sum(
            (w * e / S)[:, None] * de + (w * 0.5 * (1 / S - e**2 / S**2))[:, None] * dS, axis=0
        )
        grad = grad + jax.grad(self.neg_log_prior)(u)
        info = (de * (w / S)[:, None]).T @ de + (dS * (w * 0.5 / S**2)[:, None]).T @ dS
        info = info + jax.hessian(self.neg_log_prior)(u)
        ok = jnp.isfinite(value) & jnp.all(jnp.isfinite(grad)) & jnp.all(jnp.isfinite(info))
        return Linearisation(jnp.where(ok, value, jnp.inf), grad, info, ok)

    @classmethod
    def from_trace(
        cls,
        trace,
        *,
        model: AbstractAnkleModel = FullModel(),
        noise=WhiteNoise(),
        sample_rate: float | None = None,
        base: Params | None = None,
    ) -> "StochasticObjective":
        """The objective of ``trace`` (``time_s``, ``angle_rad``, ``source``; a ``stimulus``
        record, if it carries one, is its known input; ``metadata["format"]`` picks the
        measurement model, :func:`fit.measurement.for_trace`), its mean removed, every k-th
        sample with ``k = round(fs / sample_rate)`` (None: every sample)."""
        source = str(getattr(trace, "source", "trace"))
        t, y = as_arrays(trace)
        base = P.thesis_parameters() if base is None else base
        P.validate(base, source="fit: base parameters")
        ts, ys = subsample(t, y, sample_rate, source)
        return cls(
            None,
            base,
            _data(ts, ys),
            model=model,
            noise=noise,
            measurement=for_trace(trace),
            recording=_data(t, y),
            stimulus=known_input(
                getattr(trace, "stimulus", None), t, round((ts[1] - ts[0]) / (t[1] - t[0]))
            ),
            source=source,
            subsampled=sample_rate is not None,
        )

    def free_quantities(self, free):
        free = list(free)
        names = [q.name for q in free]
        bad = [n for n in names if n in ("alpha0", "alpha_dot0")]
        if bad:
            raise FitError(f"{bad} belong to trajectory fits, not to the stochastic objective")
        gains = [q.name for q in free if isinstance(q, ControlGain)]
        if gains and not self.feedback:
            raise FitError(
                f"{gains} are free but the model has no DelayedPD controller: use "
                "ClosedLoop(QuasiStaticModel(), DelayedPD(...))"
            )
        if "control_integral" in gains and self.controller.integral is None:
            raise FitError(
                "control_integral is free but the controller has no integral term: "
                "give DelayedPD(..., integral=K_i)"
            )
        if NoiseCorner.name in names and not isinstance(self.noise, LowPassNoise):
            raise FitError(
                "noise_corner_hz is free but the torque noise is white: give "
                "noise=LowPassNoise(corner_hz)"
            )
        return free + [Nuisance(n) for n in NOISE_NUISANCES if n not in names]

    def bind(self, space):
        return dataclasses.replace(self, space=space)

    def default_solver(self):
        # the closed loop's information is near-singular (docs/fitting.md): quasi-Newton copes
        return optx.BFGS(rtol=1e-8, atol=1e-3) if self.feedback else FisherScoring()

    def default_max_steps(self):
        return ACTIVE_MAXITER if self.feedback else 50

    def start_values(self, given):
        return start_values(self, given)

    def internal_start(self, values):
        return np.asarray(self.space.to_internal(values))

    def stages(self):
        return [(self, "")]

    def length(self):
        return int(self.data.y.shape[-1])

    def optimised_form(self, length):
        stimulus = None if self.stimulus is None else self.stimulus.padded(length)
        return dataclasses.replace(
            self, data=self.data.padded(length), recording=None, stimulus=stimulus, source=""
        )

    def report(self, u, lin, *, value, seed):
        return report(self, u, lin, value, seed)


def _data(t: np.ndarray, y: np.ndarray) -> StochasticData:
    return StochasticData(jnp.asarray(y - y.mean()), jnp.asarray(t[1] - t[0]), jnp.ones(len(y)))
