"""Linearisation of the simulated right-hand side with ``jax.jacfwd`` (section 3.5).

The input is a disturbance torque u about the ankles and the output the ankle angle, as in
(3.18)-(3.19); A and B are Jacobians of the model's own right-hand side (``model.rhs``, the
one the simulator integrates), of the full model (3.15) unless another model is given.

Everything here is pure ``jnp`` (jit/vmap/grad friendly).  Eigenvalues use
``jnp.linalg.eigvals``, whose JVP (``diag(V^-1 dA V)``, the left/right-eigenvector
formula) JAX implements; note that JAX's nonsymmetric eigensolver runs on the CPU.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Complex, Float

from ..model.base import AbstractAnkleModel
from ..model.equilibrium import equilibrium
from ..model.full import FullModel
from ..model.inputs import ConstantTorque
from ..model.params import Params, is_concrete, validate
from . import frequency_domain as fd


class LinearSystem(eqx.Module):
    """A state-space model ``(A, B, C, D)`` without an operating point (e.g. a reduced model)."""

    A: Float[Array, "n n"]
    B: Float[Array, "n 1"]
    C: Float[Array, "1 n"]
    D: Float[Array, "1 1"]


class StateSpace(eqx.Module):
    """``dz = A z + B u``, ``y = C z + D u`` about an equilibrium ``z_eq`` (names as
    python-control)."""

    A: Float[Array, "n n"]
    B: Float[Array, "n 1"]
    C: Float[Array, "1 n"]
    D: Float[Array, "1 1"]
    z_eq: Float[Array, " n"]


def state_space(
    params: Params,
    z_eq: Float[Array, " n"] | None = None,
    *,
    model: AbstractAnkleModel = FullModel(),
    throw: bool = True,
) -> StateSpace:
    """Jacobians of ``model.rhs`` at ``z_eq`` (default: the static equilibrium of (3.15)).

    ``throw=False``: an equilibrium that cannot be found gives NaN matrices instead of an
    error (use it inside ``vmap``; see :func:`stance_jax.model.equilibrium.equilibrium`).  Concrete
    parameters are checked first (:func:`~stance_jax.model.params.validate`: ``ParameterError``).
    """
    if is_concrete(params):
        validate(params, source="state_space")
    if z_eq is None:
        z_eq = equilibrium(params, throw=throw)
        z_eq = (
            z_eq
            if model.n_states == z_eq.shape[0]
            else model.state_from_sway(z_eq[0], jnp.zeros(()), params)
        )

    def f(z, u):
        return model.rhs(0.0, z, params, ConstantTorque(u))

    u0 = jnp.asarray(0.0)
    A = jax.jacfwd(f, argnums=0)(z_eq, u0)
    B = jax.jacfwd(f, argnums=1)(z_eq, u0)[:, None]
    C = jnp.zeros((1, model.n_states)).at[0, 0].set(1.0)
    return StateSpace(A=A, B=B, C=C, D=jnp.zeros((1, 1)), z_eq=z_eq)


# --------------------------------------------------------------------------------- modes


class Modes(eqx.Module):
    """Eigenvalues of A sorted by modulus (slowest first; of a pair, +imag first).

    ``natural_frequency = |lambda|`` (rad/s), ``natural_frequency_hz = |lambda| / 2 pi`` and
    ``damping_ratio = -Re(lambda) / |lambda|`` (1 or -1 for a real eigenvalue).
    """

    eigenvalues: Complex[Array, "*batch n"]
    natural_frequency: Float[Array, "*batch n"]
    natural_frequency_hz: Float[Array, "*batch n"]
    damping_ratio: Float[Array, "*batch n"]


def eigenvalues(ss: StateSpace | LinearSystem) -> Complex[Array, "n"]:
    """Eigenvalues of A, sorted by modulus, the member of a pair with imag > 0 first."""
    lam = jnp.linalg.eigvals(ss.A)
    order = jnp.lexsort((-lam.imag, jnp.abs(lam)))
    return lam[order]


def modes(ss: StateSpace | LinearSystem) -> Modes:
    """Natural frequency and damping ratio of every mode of ``ss`` (the table of section 5.6)."""
    lam = eigenvalues(ss)
    wn = jnp.abs(lam)
    return Modes(
        eigenvalues=lam,
        natural_frequency=wn,
        natural_frequency_hz=wn / (2 * jnp.pi),
        damping_ratio=-lam.real / wn,
    )


def sway_mode(ss: StateSpace | LinearSystem) -> Complex[Array, ""]:
    """The sway eigenvalue: the slowest one (smallest |lambda|) with imag >= 0.

    It is the upper member of the lightly damped sway pair while the stance is stable and
    oscillatory; once the pair has split on the real axis it is the real root nearer zero.
    """
    lam = jnp.linalg.eigvals(ss.A)
    key = jnp.where(lam.imag >= 0, jnp.abs(lam), jnp.inf)
    return lam[jnp.argmin(key)]


STABILITY_MARGIN = 1e-8
"""1/s: real parts above -STABILITY_MARGIN count as not decaying (round-off of a conservative A)."""


def max_real_part(ss: StateSpace | LinearSystem) -> Float[Array, ""]:
    """Largest real part of the eigenvalues of A (rad/s); negative means asymptotically stable."""
    return jnp.max(jnp.linalg.eigvals(ss.A).real)


def is_stable(ss: StateSpace | LinearSystem) -> jax.Array:
    """True where every eigenvalue of A has a negative real part."""
    return max_real_part(ss) < 0


def dc_gain(ss: StateSpace | LinearSystem) -> Float[Array, ""]:
    """Static gain ``D - C A^-1 B`` of alpha per left-ankle torque (rad / N m), by a linear
    solve."""
    return (ss.D - ss.C @ jnp.linalg.solve(ss.A, ss.B))[0, 0]


def static_stiffness(ss: StateSpace | LinearSystem) -> Float[Array, ""]:
    """Stiffness seen by a static torque about the left ankle, 1 / DC gain (N m / rad)."""
    return 1.0 / dc_gain(ss)


def _stability_margin(scale, params: Params):
    return max_real_part(state_space(params.scaled(scale, 1.0), throw=False))


def critical_stiffness_scale(
    params: Params,
    lower: float = 1e-3,
    upper: float = 1.0,
    *,
    tol: float = 1e-11,
    throw: bool = True,
) -> Float[Array, ""]:
    """Stiffness scale below which the equilibrium of ``params`` is unstable (section 5.6).

    The root in ``[lower, upper]`` of the largest real part of the eigenvalues of A(scale),
    with every tissue stiffness multiplied by ``scale`` (damping unchanged), found by
    bisection (optimistix).  Requires the equilibrium to be unstable at ``lower`` and stable
    at ``upper``; otherwise raises (``throw=True``) or returns NaN.

    Differentiable in ``params``: optimistix's implicit adjoint applies the implicit function
    theorem, ``ds*/dp = -(d Re lambda/dp) / (d Re lambda/ds)``, and JAX differentiates the
    eigenvalue by ``w^H dA v / w^H v`` (left and right eigenvectors).  At the root the
    critical eigenvalue is real and simple (gravity overcomes the tissue stiffness), so that
    derivative exists.
    """
    lower = jnp.asarray(lower, dtype=jnp.float64)
    upper = jnp.asarray(upper, dtype=jnp.float64)
    f_lower = _stability_margin(lower, params)
    f_upper = _stability_margin(upper, params)
    bracketed = (f_lower > 0) & (f_upper < 0)
    solver = optx.Bisection(rtol=tol, atol=tol, flip=True)
    sol = optx.root_find(
        lambda s, p: _stability_margin(s, p),
        solver,
        0.5 * (lower + upper),
        args=params,
        options=dict(lower=lower, upper=upper),
        max_steps=200,
        throw=False,
    )
    ok = bracketed & (sol.result == optx.RESULTS.successful)
    if throw:
        value = eqx.error_if(
            sol.value,
            ~ok,
            "critical_stiffness_scale: no stability boundary found "
            "(the equilibrium must be unstable at `lower` and stable at `upper`)",
        )
        return value
    return jnp.where(ok, sol.value, jnp.nan)


# ------------------------------------------------------------------ balanced truncation


def gramians(sys):
    """Controllability and observability Gramians ``(P, Q)`` of a stable system.

    ``A P + P A' + B B' = 0`` and ``A' Q + Q A + C' C = 0``, solved as one Kronecker-product
    linear system each (324 unknowns for 18 states).
    """
    n = sys.A.shape[0]
    eye = jnp.eye(n)
    K = jnp.kron(sys.A, eye) + jnp.kron(eye, sys.A)
    P = jnp.linalg.solve(K, -(sys.B @ sys.B.T).ravel()).reshape(n, n)
    Q = jnp.linalg.solve(K.T, -(sys.C.T @ sys.C).ravel()).reshape(n, n)
    return 0.5 * (P + P.T), 0.5 * (Q + Q.T)


def _square_root(X):
    w, U = jnp.linalg.eigh(X)
    return U * jnp.sqrt(jnp.clip(w, 0.0))


def _balancing(sys):
    P, Q = gramians(sys)
    Lc, Lo = _square_root(P), _square_root(Q)
    U, s, Vt = jnp.linalg.svd(Lo.T @ Lc)
    return Lc, Lo, U, s, Vt


def hankel_singular_values(sys) -> Float[Array, "n"]:
    """Hankel singular values ``sqrt(eig(P Q))``, largest first (Moore 1981; ``control.hsvd``)."""
    return _balancing(sys)[3]


def balanced_reduction(sys, order: int, method: str = "matchdc") -> LinearSystem:
    """Balanced reduction to ``order`` states (Moore 1981; ``control.balred``, MATLAB ``balred``).

    Square-root balanced truncation; ``method="matchdc"`` (MATLAB's default, used for (5.5))
    residualises the discarded states instead, which keeps the static gain: it is the
    truncation of the reciprocal system ``(A^-1, A^-1 B, -C A^-1, D - C A^-1 B)``, whose
    Gramians equal those of ``sys``, mapped back.  ``sys`` must be stable.
    """
    if method not in ("matchdc", "truncate"):
        raise ValueError(f"balanced_reduction: method {method!r}; expected 'matchdc' or 'truncate'")
    Lc, Lo, U, s, Vt = _balancing(sys)
    scale = 1.0 / jnp.sqrt(s[:order])
    Tr = Lc @ Vt[:order].T * scale
    Tl = Lo @ U[:, :order] * scale
    if method == "truncate":
        return LinearSystem(A=Tl.T @ sys.A @ Tr, B=Tl.T @ sys.B, C=sys.C @ Tr, D=sys.D)
    Ai_Tr = jnp.linalg.solve(sys.A, Tr)
    Ai_B = jnp.linalg.solve(sys.A, sys.B)
    Ar_, Br_, Cr_ = Tl.T @ Ai_Tr, Tl.T @ Ai_B, -sys.C @ Ai_Tr
    Dr_ = sys.D - sys.C @ Ai_B
    Ar = jnp.linalg.inv(Ar_)
    return LinearSystem(A=Ar, B=Ar @ Br_, C=-Cr_ @ Ar, D=Dr_ - Cr_ @ Ar @ Br_)


# ----------------------------------------------------------------- Tables 5.2 and 5.3


THESIS_SCALES = (1.0, 0.75, 0.5, 0.25)
"""The stiffness scales of Tables 5.2-5.3 and Figure 5.11 (100, 75, 50, 25 % of K_o)."""
THESIS_D_POLES = (-1.0, -1.0)
"""The roots of ``D - d`` behind Table 5.2: its denominators are all ``s^2 + 2 s + 1``."""


class StabilityTable(eqx.Module):
    """Tables 5.2 (reduced and pseudo-open-loop transfer functions) and 5.3 (margins), batched."""

    stiffness_scale: Float[Array, "*k"]
    sway_mode: Complex[Array, "*k"]
    reduced_num: Float[Array, "*k m"]
    reduced_den: Float[Array, "*k m1"]
    pseudo_num: Float[Array, "*k m"]
    pseudo_den: Float[Array, "*k m1"]
    margins: fd.Margins


def _state_space_no_throw(params: Params) -> StateSpace:
    return state_space(params, throw=False)


def stability_table(
    params: Params,
    scales=THESIS_SCALES,
    poles=THESIS_D_POLES,
    order: int = 2,
    linearise=_state_space_no_throw,
) -> StabilityTable:
    """Tables 5.2 and 5.3 for several stiffness scales in one compiled call.

    For each scale: linearise (``linearise(params) -> sys``; by default without error
    callbacks, so a failed equilibrium gives NaN rows), reduce to ``order`` states
    (balanced, match-DC), build (3.21) with ``poles`` and take its margins.
    """
    poles = jnp.asarray(poles, dtype=jnp.complex128)

    def one(scale):
        sys = linearise(params.scaled(scale, 1.0))
        reduced = balanced_reduction(sys, order)
        num, den = fd.tf_coefficients(reduced)
        pnum, pden = fd.pseudo_open_loop_tf(den, poles)
        m = fd.margins(lambda w: fd.pseudo_open_loop(reduced, poles, w))
        return StabilityTable(
            stiffness_scale=scale,
            sway_mode=sway_mode(sys),
            reduced_num=num,
            reduced_den=den,
            pseudo_num=pnum,
            pseudo_den=pden,
            margins=m,
        )

    # lax.map, not vmap: the batched form of this program (eigenvalues and margins inside
    # loops) has deadlocked XLA's CPU runtime on jaxlib 0.10 (docs/troubleshooting.md); a few rows
    # cost nothing.
    return jax.lax.map(one, jnp.asarray(scales, dtype=jnp.float64))


# ------------------------------------------------------------------ time responses


def step_response(sys, duration: float, dt: float, torque: float = 1.0):
    """``(t, y)``: output change after a step of ``torque`` (N m) at t = 0 from equilibrium.

    Exact zero-order-hold discretisation on a uniform grid, ``x_{k+1} = Phi x_k + Gamma u`` with
    ``Phi = e^{A dt}`` and ``Gamma = A^-1 (Phi - I) B``; no time-stepping error.
    """
    n = int(round(duration / dt))
    phi = jax.scipy.linalg.expm(sys.A * dt)
    gamma = jnp.linalg.solve(sys.A, (phi - jnp.eye(sys.A.shape[0])) @ sys.B) * torque

    def step(x, _):
        x = phi @ x + gamma
        return x, (sys.C @ x + sys.D * torque)[0, 0]

    _, y = jax.lax.scan(step, jnp.zeros((sys.A.shape[0], 1)), None, length=n)
    t = dt * jnp.arange(n + 1)
    return t, jnp.concatenate([(sys.D * torque)[0], y])
