"""``stance simulate``: integrate from an initial lean and report angle and torques.

With ``--controller pd`` the full model runs under the delayed feedback of
:mod:`stance_jax.model.control`; with ``--noise-torque`` > 0 a torque noise (low-pass with
``--noise-corner-hz``, white otherwise; :mod:`stance_jax.model.perturbation`) drives it.  The
closed loop's stability comes from its linearisation, computed in the same exported program.
With ``--stimulus`` a known stimulus (:mod:`._stimulus`) adds to the noise, and the trajectory
file carries it beside the angle, so that ``stance fit`` reads it back.
"""

import argparse
import dataclasses
import math
import re

import diffrax as dfx
import jax
import numpy as np

from ..analysis import closed_loop as cl
from ..analysis.linear import max_real_part, state_space
from ..model import FullModel
from ..model.conditions import condition
from ..model.control import ClosedLoop, Passive, closed_loop_solver
from ..model.falls import DEFAULT_FALLS, AngleLimit
from ..model.inputs import SummedInputs, ZeroTorque
from ..model.names import STATE_NAMES, UNITS
from ..model.perturbation import lowpass_torque_noise, white_torque_noise
from ..simulate import Solution, SolverError, check_request, checked, sample_times, solve
from ..solver import DEFAULT, SolverSettings, solver_settings
from . import _exported
from ._common import (
    CommandError,
    add_model_arguments,
    add_output_arguments,
    bounded,
    cache_directory,
    emit,
    fall_angle,
    finite_float,
    max_steps,
    model_parameters,
    output_folder,
    positive_float,
    progress,
    seed,
    warning,
)
from ._controller import add_controller_arguments, controller_from_args, pade_disagreement
from ._stimulus import add_stimulus_arguments, stimulus_column, stimulus_from_args, stimulus_words

FILES = ("trajectory.csv", "simulation.png")
STEPS_PER_NOISE_SAMPLE = 50
"""The step limit of a noise-driven run unless ``--max-steps`` is given: this many per noise sample
(at least ``DEFAULT.max_steps``; ExpRK4's steps per sample are in docs/model.md)."""
LOW_STIFFNESS = 1e-2
"""Below this tissue stiffness (a multiple of the parameter file's, condition included) the run uses
Rodas5: ExpRK4 linearises once about the upright equilibrium, which barely exists there, and its
steps stall (docs/model.md)."""
RTOL_RANGE = (1e-12, 0.1)
"""``--rtol``: tighter than 1e-12 lies at double precision's rounding; looser than 0.1 is no
solution (at 1e300 a run took 5 steps and reported its samples)."""
NOISE_LIMIT = 1000.0
"""``--noise-torque`` at most this (N m s^0.5): at 1000 the thesis body falls within 0.1 s (at
1e300 the solve overflowed to the step limit)."""


def add_arguments(parser) -> None:
    add_model_arguments(parser)
    parser.add_argument(
        "--alpha0",
        type=finite_float,
        default=0.01,
        metavar="RAD",
        help="initial sway angle in radians (default 0.01)",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=100.0,
        metavar="S",
        help="simulated time in seconds (default 100)",
    )
    parser.add_argument(
        "--sample-rate",
        type=positive_float,
        default=100.0,
        metavar="HZ",
        help="output samples per second (default 100)",
    )
    parser.add_argument(
        "--friction", action="store_true", help="include ankle friction (5.1)-(5.3)"
    )
    parser.add_argument(
        "--rtol",
        type=bounded(*RTOL_RANGE),
        default=DEFAULT.rtol,
        help=f"solver rtol, {RTOL_RANGE[0]:g}..{RTOL_RANGE[1]:g} (default {DEFAULT.rtol:g})",
    )
    parser.add_argument(
        "--max-steps",
        type=max_steps,
        metavar="N",
        help=f"solver step limit, 1..2**31-1; reaching it is an error (default "
        f"{DEFAULT.max_steps}, with --noise-torque {STEPS_PER_NOISE_SAMPLE} "
        "per noise sample if more)",
    )
    parser.add_argument(
        "--fall-angle",
        type=fall_angle,
        metavar="RAD",
        help="count |alpha| > RAD as a fall, 0 < RAD < pi/2 (default: the centre of mass past "
        "the toe or heel of the foot geometry, docs/model.md)",
    )
    add_controller_arguments(parser)
    noise = parser.add_argument_group("torque noise (drives noise-driven sway)")
    noise.add_argument(
        "--noise-torque",
        type=bounded(0.0, NOISE_LIMIT, "N m s^0.5", "at 1000 the body falls within 0.1 s"),
        default=0.0,
        metavar="SIGMA",
        help=f"torque noise intensity sigma_w in N m s^0.5, 0..{NOISE_LIMIT:g} (default 0: none)",
    )
    noise.add_argument(
        "--noise-corner-hz",
        type=positive_float,
        metavar="F",
        help="first-order low-pass corner of the torque noise in Hz, at most half "
        "--sample-rate (default: white noise)",
    )
    noise.add_argument(
        "--seed",
        type=seed,
        default=0,
        metavar="N",
        help="seed of the torque noise, 0..2**32-1 (default 0)",
    )
    add_stimulus_arguments(parser)
    add_output_arguments(parser)


def _write_trajectory(solution, path, stimulus=None) -> None:
    """The samples up to the fall, if there was one (later ones are not quiet stance); the angle
    also as ``angle_rad`` and the stimulus in its SI column, the names the trace readers take."""
    solution = jax.tree.map(
        lambda x: x[np.asarray(solution.standing)] if jax.numpy.ndim(x) else x, solution
    )
    columns = {"time_s": solution.t, "alpha_rad": solution.alpha}
    for i, name in enumerate(STATE_NAMES[1:], start=1):
        columns[name] = solution.state[:, i]
    for i, unit in enumerate(UNITS):
        columns[f"torque_{unit}_Nm"] = solution.unit_torque[:, 0, i]
    columns["internal_torque_Nm"] = solution.internal_torque[:, 0]
    columns["gravity_torque_Nm"] = solution.gravity_torque
    columns["angle_rad"] = solution.alpha
    columns |= stimulus_column(stimulus, solution.t)
    table = np.column_stack([np.asarray(c) for c in columns.values()])
    np.savetxt(path, table, delimiter=",", header=",".join(columns), comments="", fmt="%.12g")


ARRAY_FIELDS = (
    "state",
    "unit_torque",
    "internal_torque",
    "gravity_torque",
    "fall_time",
    "num_steps",
)


def _solve_arrays(
    params,
    balance,
    alpha0,
    ts,
    controller=Passive(),
    torque=ZeroTorque(),
    *,
    model: FullModel,
    settings: SolverSettings,
    falls,
) -> dict:
    """The array fields of :func:`stance_jax.simulate.solve`'s ``Solution`` (exportable: a dict),
    from the thesis initial state at ``alpha0`` with the tendon balance of ``balance`` (computed in
    the program rather than op by op before it: ``docs/benchmarks.md``, "Start-up").

    ``model`` is the plant (a static option); a ``controller`` other than ``Passive()`` (an
    argument, so one program serves every gain) closes the loop, and then the Pade closed loop's
    largest eigenvalue real part and the exact-delay loop's unstable roots
    (:func:`stance_jax.analysis.closed_loop.exact_unstable_roots`) are added.
    """
    plant = model
    if not isinstance(controller, Passive):
        model = ClosedLoop(plant, controller)
    z0 = model.initial_state(alpha0, balance)
    solution = solve(model, params, z0, ts, torque, settings=settings, falls=falls)
    out = {name: getattr(solution, name) for name in ARRAY_FIELDS} | {
        "result": jax.tree_util.tree_leaves(solution.result)[0]
    }
    if not isinstance(controller, Passive):
        out["max_real_part"] = max_real_part(state_space(params, model=model, throw=False))
        linear = cl.linear_plant(params, plant, throw=False)
        out["unstable_roots"] = cl.exact_unstable_roots(linear, controller)
    return out


def _noise(args):
    """The torque noise the arguments ask for, or no torque."""
    if args.noise_torque == 0:
        if args.noise_corner_hz is not None:
            raise CommandError("--noise-corner-hz needs --noise-torque > 0")
        return ZeroTorque()
    if args.noise_corner_hz is not None and not args.noise_corner_hz <= args.sample_rate / 2:
        raise CommandError(
            f"--noise-corner-hz {args.noise_corner_hz:g}: expected at most half --sample-rate "
            f"({args.sample_rate / 2:g} Hz); above it the noise is white at the output's sampling "
            "(leave --noise-corner-hz out)"
        )
    key = jax.random.key(args.seed)
    if args.noise_corner_hz is None:  # white, band-limited to the output's sampling
        return white_torque_noise(
            key, args.duration, intensity=args.noise_torque, sample_rate=args.sample_rate
        )
    return lowpass_torque_noise(
        key, args.duration, intensity=args.noise_torque, corner_hz=args.noise_corner_hz
    )


def _closed_loop_settings(settings: SolverSettings) -> SolverSettings:
    """``settings`` with the closed loop's solver (as ``ClosedLoop.default_settings`` has it)."""
    return dataclasses.replace(settings, solver=closed_loop_solver(settings.solver))


def _simulate(
    params,
    balance,
    args,
    settings: SolverSettings,
    controller=Passive(),
    torque=ZeroTorque(),
    falls=DEFAULT_FALLS,
):
    """``stance_jax.simulate.simulate`` through an exported program (warm starts skip tracing);
    returns the checked ``Solution``, the Pade closed loop's largest eigenvalue real part (1/s) and
    the exact-delay loop's unstable roots (both None for the passive model).  At the step limit the
    error names the likely cause."""
    ts = sample_times(args.duration, args.sample_rate)
    plant = FullModel(friction=args.friction)
    passive = isinstance(controller, Passive)
    model, settings = (
        (plant, settings)
        if passive
        else (ClosedLoop(plant, controller), _closed_loop_settings(settings))
    )
    arguments = (params, balance, np.asarray(args.alpha0, dtype=np.float64), ts, controller)
    out = _exported.call(
        cache_directory(),
        "simulate",
        _solve_arrays,
        arguments + (torque,),
        model=plant,
        settings=settings,
        falls=falls,
    )
    result = jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(dfx.RESULTS.successful), [out.pop("result")]
    )
    growth, roots = (
        float(out.pop(name)) if name in out else None
        for name in ("max_real_part", "unstable_roots")
    )
    solution = checked(Solution(t=ts, result=result, settings=settings, **out), model, params)
    return solution, growth, roots


def _closed_loop_warnings(controller, growth, roots) -> list[str]:
    """What the closed loop's linearisation says against the run: unstable, undetermined, or a Pade
    approximation that disagrees with the exact delay (:func:`._controller.pade_disagreement`)."""
    if growth is None:
        return []
    if not math.isfinite(growth):
        return ["the closed loop's stability could not be determined (no upright equilibrium)"]
    disagreement = pade_disagreement(controller.pade_order, growth, roots)
    if disagreement or growth < 0:
        return disagreement
    return [
        f"the closed loop is unstable at these gains (largest eigenvalue real part "
        f"{growth:.4g} 1/s); the sway grows"
    ]


def _settings(args, noise) -> SolverSettings:
    """The default solver (Rodas5 below :data:`LOW_STIFFNESS`) at ``--rtol``, with ``--max-steps``
    or the step limit of :data:`STEPS_PER_NOISE_SAMPLE`."""
    stiffness = condition(args.condition).stiffness_scale * args.stiffness_scale
    samples = len(getattr(noise, "values", ()))
    max_steps = (
        max(DEFAULT.max_steps, STEPS_PER_NOISE_SAMPLE * samples)
        if args.max_steps is None
        else args.max_steps
    )
    return solver_settings(
        "rodas5" if stiffness < LOW_STIFFNESS else DEFAULT.name,
        rtol=args.rtol,
        atol=args.rtol * 1e-3,
        max_steps=max_steps,
    )


def _balance_parameters(args, params):
    """The parameters whose tendon balance starts the run: ``params``, or at ``--stiffness-scale 0``
    (a balance of 0/0) those at scale 1 (the balance is the same at every positive scale)."""
    return (
        params
        if args.stiffness_scale > 0
        else model_parameters(argparse.Namespace(**{**vars(args), "stiffness_scale": 1.0}))
    )


def run(args) -> int:
    params = model_parameters(args)
    falls = DEFAULT_FALLS if args.fall_angle is None else AngleLimit(args.fall_angle)
    try:  # before any work: sampling, memory, the parameter set and the start (status 2)
        check_request(params, args.alpha0, args.duration, args.sample_rate, falls)
    except ValueError as error:
        raise CommandError(str(error)) from None
    controller, noise = controller_from_args(args), _noise(args)
    stimulus = stimulus_from_args(args, args.duration)
    torque = noise if stimulus is None else SummedInputs((stimulus, noise))
    settings = _settings(args, noise)
    with output_folder(args, FILES) as staging:
        progress(
            f"simulating {args.duration:g} s from alpha0 = {args.alpha0:g} rad "
            f"({args.condition}, {settings.name}, rtol {settings.rtol:g}) ..."
        )
        try:
            solution, growth, roots = _simulate(
                params, _balance_parameters(args, params), args, settings, controller, torque, falls
            )
        except SolverError as error:
            raise CommandError(_option_words(str(error)), status=1) from None
        if staging is not None:
            from ..plots import simulation_figure  # matplotlib only when a figure is asked for

            _write_trajectory(solution, staging / FILES[0], stimulus)
            simulation_figure(solution, staging / FILES[1])
    stable = None if roots is None else bool(roots == 0)
    result = {
        "condition": args.condition,
        "stiffness_scale": args.stiffness_scale,
        "damping_scale": args.damping_scale,
        "alpha0_rad": args.alpha0,
        "duration_s": args.duration,
        "friction": args.friction,
        **solution.summary(),
        "falls": falls.describe(params),
        "files": [str(args.out / f) for f in FILES] if args.out else [],
        "controller": _describe(controller, params),
        "closed_loop_stable": stable,
        "closed_loop_unstable_roots_exact": (
            None if roots is None or not math.isfinite(roots) else int(roots)
        ),
        "closed_loop_max_real_part_per_s": growth,
        "noise": {
            "noise_torque_Nm_s05": args.noise_torque,
            "noise_corner_hz": args.noise_corner_hz,
            "kind": "none"
            if args.noise_torque == 0
            else ("white" if args.noise_corner_hz is None else "lowpass"),
            "seed": args.seed,
        },
        "stimulus": None if stimulus is None else stimulus.describe(),
        "warnings": _closed_loop_warnings(controller, growth, roots),
    }
    end = (
        f"fell {result['fall_direction']} at t = {result['fall_time_s']:.4g} s, alpha = "
        if solution.fell
        else f"alpha({args.duration:g} s) = "
    )
    summary = (
        f"{end}{result['alpha_final_rad']:.4e} rad; internal torque "
        f"{result['internal_torque_min_Nm']:.3f}..{result['internal_torque_max_Nm']:.3f} N m, "
        f"gravitational {result['gravity_torque_min_Nm']:.3f}.."
        f"{result['gravity_torque_max_Nm']:.3f} N m per shank; "
        f"{result['solver']['steps']} solver steps"
    )
    if stimulus is not None:
        summary += f"; stimulus: {stimulus_words(stimulus)}"
    if stable is not None:
        summary += "; closed loop " + ("stable" if stable else "UNSTABLE") + " (exact delay)"
    for message in result["warnings"]:
        warning("simulate", message)
    emit(result, args, summary)
    return 0


def _option_words(message: str) -> str:
    """A solver error in the command line's words: the library's ``max_steps`` (``max_steps=N``,
    "Try increasing `max_steps`") is the option ``--max-steps``."""
    return re.sub(
        r"`?\bmax_steps\b`?(=?)", lambda m: "--max-steps" + (" " if m.group(1) else ""), message
    )


def _describe(controller, params) -> dict:
    """``controller.describe()``, with K_p, K_d as multiples of m g h (m g h in N m/rad)."""
    described = controller.describe()
    if "control_stiffness_Nm_per_rad" in described:
        mgh = float(2 * params.body.gravity_coefficient)
        described |= {
            "mgh_Nm_per_rad": mgh,
            "control_stiffness_per_mgh": described["control_stiffness_Nm_per_rad"] / mgh,
        }
    return described
