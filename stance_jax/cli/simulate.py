"""``stance simulate``: integrate from an initial lean and report angle and torques."""

import diffrax as dfx
import jax
import numpy as np

from ..model import FullModel
from ..model.names import STATE_NAMES, UNITS
from ..simulate import Solution, SolverError, sample_times, solve
from ..solver import DEFAULT, SolverSettings
from . import _exported
from ._common import (CommandError, add_model_arguments, add_output_arguments, cache_directory, emit,
                      finite_float, model_parameters, output_folder, positive_float, progress)

FILES = ("trajectory.csv", "simulation.png")


def add_arguments(parser) -> None:
    add_model_arguments(parser)
    parser.add_argument("--alpha0", type=finite_float, default=0.01, metavar="RAD",
                        help="initial sway angle in radians (default 0.01)")
    parser.add_argument("--duration", type=positive_float, default=100.0, metavar="S",
                        help="simulated time in seconds (default 100)")
    parser.add_argument("--sample-rate", type=positive_float, default=100.0, metavar="HZ",
                        help="output samples per second (default 100)")
    parser.add_argument("--friction", action="store_true", help="include ankle friction (5.1)-(5.3)")
    parser.add_argument("--rtol", type=positive_float, default=DEFAULT.rtol, help="solver rtol")
    parser.add_argument("--max-steps", type=int, default=DEFAULT.max_steps, metavar="N",
                        help="solver step limit; reaching it is an error (default %(default)s)")
    add_output_arguments(parser)


def _write_trajectory(solution, path) -> None:
    columns = {"time_s": solution.t, "alpha_rad": solution.alpha}
    for i, name in enumerate(STATE_NAMES[1:], start=1):
        columns[name] = solution.state[:, i]
    for i, unit in enumerate(UNITS):
        columns[f"torque_{unit}_Nm"] = solution.unit_torque[:, 0, i]
    columns["internal_torque_Nm"] = solution.internal_torque[:, 0]
    columns["gravity_torque_Nm"] = solution.gravity_torque
    table = np.column_stack([np.asarray(c) for c in columns.values()])
    np.savetxt(path, table, delimiter=",", header=",".join(columns), comments="", fmt="%.12g")


ARRAY_FIELDS = ("state", "unit_torque", "internal_torque", "gravity_torque", "num_steps")


def _solve_arrays(params, z0, ts, *, model: FullModel, settings: SolverSettings) -> dict:
    """The array fields of :func:`stance_jax.simulate.solve`'s ``Solution`` (exportable: a dict)."""
    solution = solve(model, params, z0, ts, settings=settings)
    return {name: getattr(solution, name) for name in ARRAY_FIELDS} | {
        "result": jax.tree_util.tree_leaves(solution.result)[0]}


def _simulate(params, args, settings: SolverSettings) -> Solution:
    """``stance_jax.simulate.simulate`` through an exported program (warm starts skip tracing)."""
    ts = sample_times(args.duration, args.sample_rate)
    model = FullModel(friction=args.friction)
    out = _exported.call(cache_directory(), "simulate", _solve_arrays, (params, model.initial_state(args.alpha0, params), ts),
                         model=model, settings=settings)
    result = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(dfx.RESULTS.successful), [out.pop("result")])
    return Solution(t=ts, result=result, settings=settings, **out).check()


def run(args) -> int:
    params = model_parameters(args)
    settings = SolverSettings(rtol=args.rtol, atol=args.rtol * 1e-3, max_steps=args.max_steps)
    with output_folder(args, FILES) as staging:
        progress(f"simulating {args.duration:g} s from alpha0 = {args.alpha0:g} rad "
                 f"({args.condition}, {settings.name}, rtol {settings.rtol:g}) ...")
        try:
            solution = _simulate(params, args, settings)
        except SolverError as error:
            raise CommandError(str(error), status=1) from None
        if staging is not None:
            from ..plots import simulation_figure  # matplotlib only when a figure is asked for

            _write_trajectory(solution, staging / FILES[0])
            simulation_figure(solution, staging / FILES[1])
    result = {
        "condition": args.condition, "stiffness_scale": args.stiffness_scale,
        "damping_scale": args.damping_scale, "alpha0_rad": args.alpha0, "duration_s": args.duration,
        "friction": args.friction, **solution.summary(),
        "files": [str(args.out / f) for f in FILES] if args.out else [],
    }
    summary = (f"alpha({args.duration:g} s) = {result['alpha_final_rad']:.4e} rad; internal torque "
               f"{result['internal_torque_min_Nm']:.3f}..{result['internal_torque_max_Nm']:.3f} N m, gravitational "
               f"{result['gravity_torque_min_Nm']:.3f}..{result['gravity_torque_max_Nm']:.3f} N m per shank; "
               f"{result['solver']['steps']} solver steps")
    emit(result, args, summary)
    return 0
