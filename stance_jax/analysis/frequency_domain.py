"""Frequency responses, transfer functions and stability margins (sections 3.5, 5.6-5.7).

A system is anything with matrices ``A, B, C, D`` (:class:`~stance_jax.analysis.linear.StateSpace`,
:class:`~stance_jax.analysis.linear.LinearSystem`); a loop is a function ``omega -> L(j omega)``.
Responses are linear solves (or LU determinants) per frequency, never the transfer-function
polynomials, which :func:`tf_coefficients` gives as a convenience with :func:`root_condition` to
say how ill-conditioned they are.  :func:`pseudo_open_loop` is the thesis' Nyquist construction
(3.21) and :func:`margins` the gain and phase margins as ``control.margin`` reports them.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Complex, Float

# ------------------------------------------------------------------ frequency response


def frequency_response(sys, omega: Float[ArrayLike, " k"]) -> Complex[Array, "k"]:
    """``G(j omega) = C (j omega I - A)^-1 B + D`` by one linear solve per frequency.

    ``sys`` is a ``linear.StateSpace`` or ``linear.LinearSystem``.  Never evaluated from the
    transfer-function polynomials, whose 18th-order coefficients span 50 decades.
    """
    n = sys.A.shape[0]
    eye = jnp.eye(n, dtype=jnp.complex128)
    B = sys.B.astype(jnp.complex128)

    def one(w):
        return (sys.C @ jnp.linalg.solve(1j * w * eye - sys.A, B) + sys.D)[0, 0]

    return jax.vmap(one)(jnp.asarray(omega, dtype=jnp.float64))


def bode(sys, omega: Float[ArrayLike, " k"]):
    """``(magnitude_db, phase_deg)`` of :func:`frequency_response` (phase unwrapped)."""
    g = frequency_response(sys, omega)
    return 20 * jnp.log10(jnp.abs(g)), jnp.degrees(jnp.unwrap(jnp.angle(g)))


def tf_coefficients(sys):
    """``(num, den)`` of the transfer function, highest power first (a convenience, see below).

    ``den = det(sI - A)`` and ``num = det(sI - A + BC) - det(sI - A) + D det(sI - A)``, from
    the eigenvalues.  For the 18th-order model these coefficients are ill-conditioned (see
    :func:`root_condition`); analyse it with :func:`frequency_response` or the eigenvalues.
    """
    den = jnp.poly(jnp.linalg.eigvals(sys.A)).real
    closed = jnp.poly(jnp.linalg.eigvals(sys.A - sys.B @ sys.C)).real
    num = closed - den + sys.D[0, 0] * den
    return num[1:], den


def root_condition(coefficients: Float[Array, "m"], root: Complex[Array, ""]) -> Float[Array, ""]:
    """Relative condition number of a simple root of a polynomial to relative coefficient errors.

    ``sum_i |a_i| |r|^i / (|r| |p'(r)|)``: the factor by which a relative rounding of every
    coefficient is amplified in the relative error of ``r``.
    """
    powers = jnp.arange(coefficients.shape[0] - 1, -1, -1)
    deriv = jnp.polyval(jnp.polyder(coefficients), root)
    return jnp.sum(jnp.abs(coefficients) * jnp.abs(root) ** powers) / (
        jnp.abs(root) * jnp.abs(deriv)
    )


# ----------------------------------------------------------- (3.21) and stability margins


class Margins(eqx.Module):
    """Gain and phase margins as ``control.margin`` reports them (``inf`` where no crossing).

    ``gain_margin`` is the ratio (the thesis' Table 5.3 prints this ratio under "dB");
    ``phase_crossover`` is Wg (phase -180 deg), ``gain_crossover`` Wp (|G| = 1), rad/s.
    """

    gain_margin: Float[Array, "*batch"]
    gain_margin_db: Float[Array, "*batch"]
    phase_margin_deg: Float[Array, "*batch"]
    phase_crossover: Float[Array, "*batch"]
    gain_crossover: Float[Array, "*batch"]


def pseudo_open_loop(
    sys, poles: Complex[Array, "n"], omega: Float[ArrayLike, " k"]
) -> Complex[Array, "k"]:
    """The thesis' pseudo-open-loop (3.21) ``Dbar = d / (D - d)`` at ``j omega``.

    With ``d(s) = D(s) - prod_i (s - poles_i)`` (the thesis' construction: ``D - d`` has the
    chosen stable roots) this is ``Dbar(s) = D(s) / prod(s - poles) - 1`` and
    ``1 + Dbar = 0`` exactly at the poles of the system.  ``D(s) = det(sI - A)`` is evaluated by
    an LU determinant, never by its coefficients.  Needs one pole per state.
    """
    n = sys.A.shape[0]
    poles = jnp.asarray(poles, dtype=jnp.complex128)
    if poles.shape != (n,):
        raise ValueError(
            f"pseudo_open_loop: need {n} poles (one per state), got shape {poles.shape}"
        )
    eye = jnp.eye(n, dtype=jnp.complex128)

    def one(w):
        s = 1j * w
        sign, logdet = jnp.linalg.slogdet(s * eye - sys.A)
        return sign * jnp.exp(logdet - jnp.sum(jnp.log(s - poles))) - 1.0

    return jax.vmap(one)(jnp.asarray(omega, dtype=jnp.float64))


def pseudo_open_loop_tf(den: Float[Array, "m"], poles: Complex[Array, "n"]):
    """``(num, den)`` of (3.21) from the system denominator: ``(D - P) / P``, ``P = prod(s - p)``.

    Table 5.2 lists these for the reduced models with ``poles = (-1, -1)``.
    """
    p = jnp.poly(jnp.asarray(poles, dtype=jnp.complex128)).real
    return (den - p)[1:], p


def _bisect_crossings(fn, grid, values, max_crossings, iterations):
    """Roots of the real function ``fn`` of log-frequency bracketed on ``grid`` (first few)."""
    change = jnp.sign(values[:-1]) * jnp.sign(values[1:]) <= 0
    (index,) = jnp.nonzero(change, size=max_crossings, fill_value=0)
    valid = change[index]
    lo, hi = grid[index], grid[index + 1]
    f_lo = values[index]

    def step(_, bounds):
        lo, hi, f_lo = bounds
        mid = 0.5 * (lo + hi)
        f_mid = fn(mid)
        left = jnp.sign(f_mid) * jnp.sign(f_lo) <= 0
        return jnp.where(left, lo, mid), jnp.where(left, mid, hi), jnp.where(left, f_lo, f_mid)

    lo, hi, _ = jax.lax.fori_loop(0, iterations, step, (lo, hi, f_lo))
    return 0.5 * (lo + hi), valid


def margins(
    response,
    omega_min: float = 1e-3,
    omega_max: float = 1e5,
    points: int = 4000,
    max_crossings: int = 8,
    iterations: int = 60,
) -> Margins:
    """Stability margins of a loop transfer function ``response(omega) -> L(j omega)``.

    Crossings are bracketed on a log grid and refined by bisection; as ``control.margin``,
    the gain margin is the one nearest 0 dB over the phase crossovers (where L is real and
    negative) and the phase margin the smallest in magnitude over the gain crossovers.
    """
    grid = jnp.linspace(jnp.log(omega_min), jnp.log(omega_max), points)
    g = response(jnp.exp(grid))

    def imag(u):
        return response(jnp.exp(u)).imag

    def gain(u):
        return jnp.log(jnp.abs(response(jnp.exp(u))))

    u_p, ok_p = _bisect_crossings(imag, grid, g.imag, max_crossings, iterations)
    g_p = response(jnp.exp(u_p))
    ok_p = ok_p & (g_p.real < 0)
    gm_all = jnp.where(ok_p, -1.0 / g_p.real, jnp.inf)
    i = jnp.argmin(jnp.where(ok_p, jnp.abs(jnp.log(gm_all)), jnp.inf))
    gm = jnp.where(ok_p[i], gm_all[i], jnp.inf)
    wg = jnp.where(ok_p[i], jnp.exp(u_p[i]), jnp.nan)

    u_g, ok_g = _bisect_crossings(gain, grid, jnp.log(jnp.abs(g)), max_crossings, iterations)
    phase = jnp.degrees(jnp.angle(response(jnp.exp(u_g))))
    pm_all = jnp.where(ok_g, jnp.remainder(phase + 360.0, 360.0) - 180.0, jnp.inf)
    j = jnp.argmin(jnp.abs(pm_all))
    pm = jnp.where(ok_g[j], pm_all[j], jnp.inf)
    wp = jnp.where(ok_g[j], jnp.exp(u_g[j]), jnp.nan)
    return Margins(
        gain_margin=gm,
        gain_margin_db=20 * jnp.log10(gm),
        phase_margin_deg=pm,
        phase_crossover=wg,
        gain_crossover=wp,
    )
