"""``stance linearise``: jacfwd linearisation, modes, stability, reduction and margins (5.6-5.7)."""

import jax
import jax.numpy as jnp
import numpy as np

from ..analysis import closed_loop as cl
from ..analysis import frequency_domain as fd
from ..analysis import linear as lin
from ..analysis import loop_sensitivity as ls
from ..io.files import json_ready
from ..model.conditions import condition
from ..model.control import Passive
from ..model.full import N_STATES
from ..model.names import ParameterError
from ..model.params import load, thesis_parameters
from ._common import (
    CommandError,
    add_model_arguments,
    add_output_arguments,
    emit,
    finite_float,
    model_parameters,
    output_folder,
    progress,
    warning,
)
from ._controller import add_controller_arguments, controller_from_args, pade_disagreement

FILES = ("bode.png", "nyquist.png", "poles.png")
OMEGA = np.logspace(-2, 4, 1200)
"""Frequencies of the figures (rad/s)."""
D_POLE_RANGE = (-1e4, -1e-3)
"""``--d-pole`` (rad/s): within the frequencies the margins of (3.21) are searched over; at -1e300
the factors overflowed and the margins came out 0 dB and 0 deg."""


def add_arguments(parser) -> None:
    add_model_arguments(parser)
    parser.add_argument(
        "--order",
        type=int,
        default=2,
        metavar="N",
        help=f"order of the balanced reduced model, 1..{N_STATES - 1} (default 2, as (5.5))",
    )
    parser.add_argument(
        "--d-pole",
        type=finite_float,
        default=-1.0,
        metavar="P",
        help="root (negative, rad/s) given to every factor of D - d in (3.21), "
        f"{D_POLE_RANGE[0]:g}..{D_POLE_RANGE[1]:g} (default -1: Table 5.2's s^2 + 2 s + 1)",
    )
    add_controller_arguments(parser)
    add_output_arguments(parser)


@jax.jit
def _full(params):
    ss = lin.state_space(params)
    return ss, lin.modes(ss), lin.sway_mode(ss), lin.static_stiffness(ss), lin.max_real_part(ss)


@jax.jit
def _critical(params):
    return lin.critical_stiffness_scale(params, 1e-3, 10.0, throw=False)


def _reduced(ss, order, poles):
    reduced = lin.balanced_reduction(ss, order)
    num, den = fd.tf_coefficients(reduced)
    pseudo = fd.margins(lambda w: fd.pseudo_open_loop(reduced, poles, w))
    return lin.hankel_singular_values(ss), reduced, num, den, pseudo


_reduced_jit = jax.jit(_reduced, static_argnums=1)


@jax.jit
def _full_pseudo(ss, poles):
    return fd.margins(lambda w: fd.pseudo_open_loop(ss, poles, w))


@jax.jit
def _plain(ss):
    num, den = fd.tf_coefficients(ss)
    lam = jnp.linalg.eigvals(ss.A)
    conditions = jax.vmap(lambda r: fd.root_condition(den, r))(lam)
    return (
        fd.margins(lambda w: fd.frequency_response(ss, w)),
        num,
        den,
        fd.root_condition(den, lin.sway_mode(ss)),
        jnp.max(conditions),
    )


def _margins_dict(m) -> dict:
    return {
        "gain_margin": float(m.gain_margin),
        "gain_margin_db": float(m.gain_margin_db),
        "phase_margin_deg": float(m.phase_margin_deg),
        "phase_crossover_rad_s": float(m.phase_crossover),
        "gain_crossover_rad_s": float(m.gain_crossover),
    }


def _base_parameters(args):
    """The parameter file with the damping (not the stiffness) of condition and scale applied."""
    try:
        base = load(args.params) if args.params is not None else thesis_parameters()
    except ParameterError as error:
        raise CommandError(str(error)) from None
    return base.scaled(1.0, condition(args.condition).damping_scale * args.damping_scale)


def _check_finite(name, *arrays):
    for a in arrays:
        if not np.all(np.isfinite(np.asarray(a))):
            raise CommandError(f"{name} is not finite", status=1)


def _check_reduced(hsv, order: int, *arrays) -> None:
    """Refuse (status 1) a balanced reduction that is not finite, saying how many Hankel singular
    values are above 0 (balancing divides by their square roots): the order to choose below."""
    if all(np.all(np.isfinite(np.asarray(a))) for a in arrays):
        return
    hsv = np.asarray(hsv)
    raise CommandError(
        f"the balanced reduction to order {order} is not finite: {int(np.sum(hsv > 0))} of the "
        f"{hsv.size} Hankel singular values are above 0 (balancing divides by their square "
        "roots); choose a lower --order",
        status=1,
    )


RESOLUTION = 1e3
"""The sway eigenvalue must exceed the state matrix's rounding error (eps x ||A||) this many
times."""
SWAY_RANGE_HZ = (0.01, 10.0)
"""Natural frequencies of a stable sway mode that are not flagged:
quiet-stance sway lies below ~2 Hz
(the thesis set's mode is 1.04 Hz); below 0.01 Hz (periods over 100 s)
lies only next to the stability
boundary."""


def _check_resolved(A, sway: complex, args) -> None:
    """Refuse (status 1) a sway eigenvalue below the rounding error of the eigenvalues of ``A``:
    with stiffness x1e300 the tendon modes reach 1e150 rad/s and the sway pair computed is noise
    (1e-19 Hz)."""
    scale = float(np.max(np.abs(A)))
    with np.errstate(over="ignore"):
        rounding = np.finfo(float).eps * scale * float(np.linalg.norm(A / scale))
    if not abs(sway) > RESOLUTION * rounding:
        raise CommandError(
            "the linearisation cannot resolve the sway mode at stiffness "
            f"x{args.stiffness_scale:g}, damping x{args.damping_scale:g}: |lambda| = "
            f"{abs(sway):.3g} rad/s is below {RESOLUTION:g} x the rounding error of the state "
            f"matrix's eigenvalues ({rounding:.3g} rad/s); scale the parameters less",
            status=1,
        )


def _frequency_warnings(stable: bool, frequency_hz: float) -> list[str]:
    """The flag of a stable sway mode whose natural frequency lies outside :data:`SWAY_RANGE_HZ`."""
    low, high = SWAY_RANGE_HZ
    if not stable or low <= frequency_hz <= high:
        return []
    return [
        f"the sway mode's natural frequency {frequency_hz:.4g} Hz "
        f"lies outside {low:g}-{high:g} Hz, the range of quiet stance (docs/linearisation.md)"
    ]


def run(args) -> int:
    if not 1 <= args.order < N_STATES:
        raise CommandError(f"--order: {args.order} is out of range; expected 1..{N_STATES - 1}")
    low, high = D_POLE_RANGE
    if not low <= args.d_pole <= high:
        raise CommandError(
            f"--d-pole: {args.d_pole:g} is outside {low:g}..{high:g} rad/s (a stable root of D - d)"
        )
    controller = controller_from_args(args)  # CommandError (status 2) for bad input
    params = model_parameters(args)
    with output_folder(args, FILES) as staging:
        progress(
            f"linearising ({args.condition}, stiffness x{args.stiffness_scale:g}, "
            f"damping x{args.damping_scale:g}) ..."
        )
        try:
            ss, modes, sway, k_static, max_re = _full(params)
        except Exception as error:  # equilibrium (Newton) failure under jit
            raise CommandError(
                f"no equilibrium found: {str(error).splitlines()[0]}", status=1
            ) from None
        # Under the console script (EQX_ON_ERROR=nan) a failed equilibrium arrives as NaNs.
        _check_finite(
            "the state space (no equilibrium found, or the linearisation failed)",
            ss.A,
            modes.eigenvalues,
        )
        _check_resolved(np.asarray(ss.A), complex(sway), args)
        stable = bool(max_re < 0)
        progress("critical stiffness scale (bisection on the largest real part) ...")
        s_crit = _critical(_base_parameters(args))
        plain, full_num, full_den, root_cond, worst_cond = _plain(ss)
        result = {
            "condition": args.condition,
            "stiffness_scale": args.stiffness_scale,
            "damping_scale": args.damping_scale,
            "equilibrium_alpha_rad": float(ss.z_eq[0]),
            "eigenvalues": [[float(z.real), float(z.imag)] for z in np.asarray(modes.eigenvalues)],
            "natural_frequencies_hz": np.asarray(modes.natural_frequency_hz).tolist(),
            "damping_ratios": np.asarray(modes.damping_ratio).tolist(),
            "slowest_pair": [float(sway.real), float(sway.imag)],
            "natural_frequency_hz": float(abs(sway) / (2 * np.pi)),
            "damping_ratio": float(-sway.real / abs(sway)),
            "static_stiffness_Nm_per_rad": float(k_static),
            "stable": stable,
            "max_real_part": float(max_re),
            "critical_stiffness_scale": float(s_crit),
            "critical_stiffness_scale_relative_to": (
                "the parameter file's stiffness, at this damping"
            ),
            "plain_margins": _margins_dict(plain),
            "full_tf": {
                "num": np.asarray(full_num).tolist(),
                "den": np.asarray(full_den).tolist(),
                "note": "convenience only (5.4); analysis uses the state space",
                "sway_root_condition": float(root_cond),
                "worst_root_condition": float(worst_cond),
            },
            "order": args.order,
        }
        result["warnings"] = _frequency_warnings(stable, result["natural_frequency_hz"])
        poles = jnp.full(args.order, args.d_pole, dtype=jnp.complex128)
        if stable:
            progress(f"balanced reduction to order {args.order} and margins of (3.21) ...")
            hsv, reduced, num, den, pseudo = _reduced_jit(ss, args.order, poles)
            _check_reduced(hsv, args.order, reduced.A, num, den)
            result.update(
                {
                    "hankel_singular_values": np.asarray(hsv).tolist(),
                    "reduced_tf": {
                        "num": np.asarray(num).tolist(),
                        "den": np.asarray(den).tolist(),
                    },
                    "margins_model": f"reduced order {args.order}",
                }
            )
        else:
            progress("unstable: no balanced reduction; margins of (3.21) on the full model ...")
            reduced = None
            poles = jnp.full(N_STATES, args.d_pole, dtype=jnp.complex128)
            pseudo = _full_pseudo(ss, poles)
            result.update(
                {
                    "hankel_singular_values": None,
                    "reduced_tf": None,
                    "margins_model": f"full order {N_STATES} (unstable: no balanced reduction)",
                }
            )
        result.update(
            {
                "d_poles": [[float(p.real), float(p.imag)] for p in np.asarray(poles)],
                **{k: v for k, v in _margins_dict(pseudo).items()},
            }
        )
        if staging is not None:
            _figures(staging, ss, reduced, poles, modes, sway, args.order)
    if not isinstance(controller, Passive):
        progress("closed loop: eigenvalues, exact-delay margins, critical delay and K_p ...")
        result["closed_loop"] = _closed_loop_dict(params, controller)
        _check_finite("the closed loop's eigenvalues", result["closed_loop"]["eigenvalues_slowest"])
        c = result["closed_loop"]
        result["warnings"] += pade_disagreement(
            controller.pade_order, c["max_real_part"], c["unstable_roots_exact"]
        )
    result["files"] = [str(args.out / f) for f in FILES] if args.out else []
    result = json_ready(result, "null")  # JSON has no inf or nan: an absent margin or scale is null
    gm, pm, sc = (
        result["gain_margin_db"],
        result["phase_margin_deg"],
        result["critical_stiffness_scale"],
    )
    summary = (
        f"sway mode {sway.real:.5f} {sway.imag:+.5f}i rad/s "
        f"({result['natural_frequency_hz']:.4f} Hz, "
        f"damping ratio {result['damping_ratio']:.5f}); {'stable' if stable else 'UNSTABLE'}; "
        f"static stiffness {k_static:.2f} N m/rad; critical stiffness scale "
        f"{'none in [0.001, 10]' if sc is None else f'{sc:.5f}'}; (3.21) margins "
        f"(d(s) poles {args.d_pole:g}): gain {'inf' if gm is None else f'{gm:.4f}'} dB, "
        f"phase {'inf' if pm is None else f'{pm:.4f}'} deg"
    )
    if not isinstance(controller, Passive):
        c = result["closed_loop"]

        def num(x, fmt):
            return "none" if x is None else format(x, fmt)

        summary += (
            f"; closed loop ({controller.name}, K_p {c['control_stiffness_mgh']:.3f} mgh, tau "
            f"{float(controller.delay):g} s): {'stable' if c['stable'] else 'UNSTABLE'} "
            f"(exact delay; order-{controller.pade_order} Pade max real part "
            f"{c['max_real_part']:.4f} 1/s), critical delay {num(c['critical_delay_s'], '.4f')} s, "
            f"critical K_p {num(c['critical_control_stiffness_mgh'], '.4f')} mgh"
        )
    for message in result["warnings"]:
        warning("linearise", message)
    emit(result, args, summary)
    return 0


@jax.jit
def _closed(params, controller):
    plant = cl.linear_plant(params, throw=False)
    sys = cl.assemble(plant, controller)
    lam = lin.eigenvalues(sys)
    dominant = ls.dominant_mode(sys)
    margins = cl.loop_margins(plant, controller)
    if controller.integral is None:
        tau_c = cl.critical_delay(plant, controller)
    else:  # an undelayed integral: the exact crossover formula does not apply; a high-order
        # Pade bisection
        tau_c = cl.critical_delay_pade(plant, controller, 10)
    k_c = cl.critical_stiffness(plant, controller)
    return (
        lam,
        dominant,
        lin.max_real_part(sys),
        margins,
        tau_c,
        k_c,
        ls.elasticities(plant, controller),
        lin.static_stiffness(plant.state_space),
        cl.exact_unstable_roots(plant, controller),
    )


def _closed_loop_dict(params, controller) -> dict:
    """The ``closed_loop`` object of the JSON (keys only added; SI units, and
    multiples of m g h)."""
    lam, dominant, max_re, m, tau_c, k_c, elasticity, k_static, roots = _closed(params, controller)
    mgh = 2 * float(params.body.gravity_coefficient)
    lam = np.asarray(lam)
    kp, kd = float(controller.stiffness), float(controller.damping)
    return {
        "controller": controller.describe(),
        "plant": "full",
        "mgh_Nm_per_rad": mgh,
        "control_stiffness_mgh": kp / mgh,
        "control_damping_mgh_s": kd / mgh,
        "pade_order": controller.pade_order,
        "eigenvalues_slowest": [[float(z.real), float(z.imag)] for z in lam[:8]],
        "eigenvalues_note": f"Pade closed loop (order {controller.pade_order}), sorted by modulus",
        "dominant_mode": [float(dominant.real), float(dominant.imag)],
        "dominant_natural_frequency_hz": float(abs(dominant) / (2 * np.pi)),
        "dominant_damping_ratio": float(-dominant.real / abs(dominant)),
        "stable": bool(roots == 0),
        "unstable_roots_exact": int(roots) if np.isfinite(roots) else None,
        "stable_note": "exact delay: no characteristic root in the right half-plane",
        "stable_pade": bool(max_re < 0),
        "max_real_part": float(max_re),
        "margins": {
            **_margins_dict(m),
            "delay_margin_s": float(m.delay_margin),
            "note": "loop L = ((K_p + K_d s) exp(-s tau) + K_i / s) P(s), exact delay",
        },
        "critical_delay_s": float(tau_c),
        "critical_delay_method": (
            "exact (crossovers of |L_0| = 1)"
            if controller.integral is None
            else "bisection on the order-10 Pade closed loop"
        ),
        "critical_control_stiffness_Nm_per_rad": float(k_c),
        "critical_control_stiffness_mgh": float(k_c) / mgh,
        "critical_control_stiffness_note": (
            "smallest stabilising K_p at this K_d, tau (bisection, Pade closed loop); "
            "null if the given K_p is unstable"
        ),
        "passive_static_stiffness_Nm_per_rad": float(k_static),
        "elasticities": {
            metric: dict(zip(ls.GAINS, map(float, row)))
            for metric, row in zip(ls.METRICS, np.asarray(elasticity))
        },
    }


def _figures(folder, ss, reduced, poles, modes, sway, order) -> None:
    from ..plots import (  # matplotlib only when figures are written
        bode_figure,
        nyquist_figure,
        pole_map_figure,
    )

    responses = {"full (18 states)": fd.frequency_response(ss, OMEGA)}
    nyquist = {}
    if reduced is not None:
        responses[f"balanced, order {order}"] = fd.frequency_response(reduced, OMEGA)
        nyquist[f"(3.21), order {order}"] = fd.pseudo_open_loop(reduced, poles, OMEGA)
    else:
        nyquist["(3.21), full order"] = fd.pseudo_open_loop(ss, poles, OMEGA)
    bode_figure(OMEGA, responses, folder / FILES[0])
    nyquist_figure(nyquist, folder / FILES[1])
    pole_map_figure(modes.eigenvalues, folder / FILES[2], highlight=sway)
