"""``stance sweep``: simulate and linearise a grid of conditions and parameters in one vmap.

With ``--controller pd`` every point runs under delayed feedback (:mod:`._controller`), whose gains
``--param control_stiffness=...`` etc. sweep; ``--stimulus`` applies one known stimulus
(:mod:`._stimulus`) at every point."""

import contextlib
import math
import pathlib
import sys
import warnings

import numpy as np

from .. import processes
from ..model import CONDITIONS, PARAMETER_NAMES, ParameterError, load, thesis_parameters
from ..model.falls import DEFAULT_FALLS, AngleLimit
from ..model.perturbation import NoisePerturbation, ThesisPerturbation
from ..simulate import check_sampling
from ..solver import ExpAB2
from ..solver.exponential_adams import step_count
from ..sweep import (
    ModelCheckWarning,
    SweepError,
    linspace_axis,
    metadata,
    points,
    sweep,
)
from ..sweep.grid import BYTES_PER_POINT, CONTROL_AXES, Plan, check_controller, check_size
from ..sweep.run import check_start
from ..sweep.store import check_path, partial_folder, writer
from ._common import (
    MODELS,
    CommandError,
    emit,
    fall_angle,
    finite_float,
    positive_float,
    progress,
    quiet,
    seed,
    warnings_as_lines,
)
from ._controller import GAIN_RANGES, add_controller_arguments, controller_from_args
from ._stimulus import add_stimulus_arguments, stimulus_from_args, stimulus_words

SAMPLE_RATE_HZ = 100.0
"""The output sampling of every point's trajectory (``sweep``'s default)."""
PERTURBATIONS = {"none": None, "thesis": ThesisPerturbation(), "noise": NoisePerturbation()}
"""The command line's perturbation names and the values they stand for."""
SOLVERS = {"adaptive": None, "expab2": ExpAB2()}
"""The command line's solver names and the settings they stand for (None: the model's default)."""
RECORD_BYTES = 3600
"""Memory per point of the command's output beyond the sweep's own: the points' records and their
JSON (the measured shares: docs/sweeps.md)."""


def add_arguments(parser) -> None:
    parser.add_argument(
        "--stiffness-scale",
        metavar="START:STOP:N",
        help="sweep the scale of every tissue stiffness over N values",
    )
    parser.add_argument(
        "--damping-scale",
        metavar="START:STOP:N",
        help="sweep the scale of every tissue damping over N values",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=START:STOP:N",
        help="sweep one named parameter in SI units (repeatable), e.g. k_b_CD=1e5:3e5:5, or a "
        "gain of --controller pd: control_stiffness, control_damping, control_delay, "
        "control_integral, control_proprioceptive_weight, control_visual_weight",
    )
    parser.add_argument(
        "--condition",
        nargs="+",
        action="extend",
        default=[],
        metavar="NAME",
        help=f"sweep these mechanical conditions ({', '.join(CONDITIONS)})",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=20.0,
        metavar="S",
        help="simulated time per point in seconds (default 20)",
    )
    parser.add_argument(
        "--alpha0",
        type=finite_float,
        default=0.01,
        metavar="RAD",
        help="initial sway angle in radians (default 0.01)",
    )
    parser.add_argument(
        "--fall-angle",
        type=fall_angle,
        metavar="RAD",
        help="count |alpha| > RAD as a fall, 0 < RAD < pi/2 (default: the centre of mass past "
        "the toe or heel of each point's foot geometry, docs/model.md)",
    )
    parser.add_argument(
        "--perturbation",
        choices=tuple(PERTURBATIONS),
        default="none",
        help="torque input: none, thesis (chapter 7 v(t)) or noise (band-limited Gaussian)",
    )
    parser.add_argument(
        "--seed", type=seed, default=0, metavar="N", help="PRNG seed of the perturbation"
    )
    parser.add_argument(
        "--model",
        choices=tuple(MODELS),
        default="auto",
        help=f"model of the simulated metrics: the quasi-static tendon model from "
        f"{MODELS['auto'].min_points} points on, checked against the full model at 4 points "
        f"(auto, default), or one model; see docs/sweeps.md",
    )
    parser.add_argument(
        "--solver",
        choices=tuple(SOLVERS),
        default="adaptive",
        help="adaptive: the model's default solver (default); expab2: fixed 40-ms exponential "
        "Adams steps with an error estimate, points it cannot trust re-solved adaptively "
        "(the fast choice for large full-model sweeps; docs/sweeps.md)",
    )
    parser.add_argument(
        "--params",
        type=pathlib.Path,
        metavar="FILE",
        help="base parameter file (JSON, default: the thesis set)",
    )
    parser.add_argument(
        "--chunk-size",
        type=int,
        default=64,
        metavar="N",
        help="points evaluated at once (bounded memory; default 64)",
    )
    parser.add_argument(
        "--out",
        type=pathlib.Path,
        metavar="FILE",
        help="write the results to FILE (.nc NetCDF, or .csv with FILE.json metadata); "
        "an interrupted run resumes from FILE.partial/",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_controller_arguments(parser)
    add_stimulus_arguments(parser)


def _axes(args) -> dict:
    axes = {}
    try:
        if args.condition:
            axes["condition"] = list(dict.fromkeys(args.condition))
        if args.stiffness_scale is not None:
            axes["stiffness_scale"] = linspace_axis(args.stiffness_scale, "--stiffness-scale")
        if args.damping_scale is not None:
            axes["damping_scale"] = linspace_axis(args.damping_scale, "--damping-scale")
        for text in args.param:
            name, sep, span = text.partition("=")
            if not sep:
                raise SweepError(f"--param {text!r}: expected NAME=START:STOP:N")
            if name not in PARAMETER_NAMES and name not in CONTROL_AXES:
                raise SweepError(
                    f"--param: unknown parameter {name!r}; expected a controller gain "
                    f"({', '.join(CONTROL_AXES)}) or one of: {', '.join(PARAMETER_NAMES)}"
                )
            if name in axes:
                raise SweepError(f"--param: {name!r} given twice")
            axes[name] = linspace_axis(span, f"--param {name}")
            if name in GAIN_RANGES:
                low, high, unit = GAIN_RANGES[name]
                if not (low <= axes[name].min() and axes[name].max() <= high):
                    raise SweepError(
                        f"--param {name}={span}: expected values in {low:g}..{high:g}"
                        + (f" {unit}" if unit else "")
                        + " (as the --controller pd options)"
                    )
    except SweepError as error:
        raise CommandError(str(error)) from None
    if not axes:
        raise CommandError(
            "nothing to sweep: give --condition, --stiffness-scale, --damping-scale or --param"
        )
    return axes


def _library_error(error: Exception) -> CommandError:
    """The library's refusal in the command line's words (``overwrite=True`` is ``--overwrite``)."""
    return CommandError(str(error).replace("overwrite=True", "--overwrite"))


@contextlib.contextmanager
def _output(out: pathlib.Path | None, overwrite: bool):
    """Hold ``--out``'s lock, refusing a held lock or an existing ``--out`` before the block; yield
    whether there are checkpoints to resume."""
    if out is None:
        yield False
        return
    with writer(out):
        check_path(out, overwrite)
        yield (partial_folder(out) / "sweep.json").exists()


def run(args) -> int:
    axes = _axes(args)
    if args.chunk_size < 1:
        raise CommandError(f"--chunk-size {args.chunk_size}: expected an integer >= 1")
    try:
        base = load(args.params) if args.params is not None else thesis_parameters()
    except ParameterError as error:
        raise CommandError(str(error)) from None
    falls = DEFAULT_FALLS if args.fall_angle is None else AngleLimit(args.fall_angle)
    controller = controller_from_args(args)
    stimulus = stimulus_from_args(args, args.duration)
    try:  # before any work: the grid, its memory, the start and the sampling (status 2)
        count = math.prod(len(v) for v in axes.values())
        check_size(count, BYTES_PER_POINT + RECORD_BYTES, "stance sweep")
        plan = Plan.from_axes(axes, base, args.seed)
        check_controller(plan, controller)
        check_start(plan, base, args.alpha0, falls)
        size = plan.size
        check_sampling(args.duration, SAMPLE_RATE_HZ, trajectories=min(args.chunk_size, size))
    except (ValueError, ParameterError) as error:
        raise CommandError(str(error)) from None
    lead = processes.layout()[0] == 0  # under jax.distributed, process 0 alone reports
    try:
        with warnings_as_lines("sweep"), _output(args.out, args.overwrite) as resuming:
            if resuming and lead and not args.json:
                progress(f"resuming from {partial_folder(args.out)}")
            if lead:
                progress(
                    f"sweeping {size} point(s) over {', '.join(axes)}: {args.duration:g} s "
                    f"each from alpha0 = {args.alpha0:g} rad, perturbation "
                    f"{args.perturbation}, controller {args.controller}"
                    + ("" if stimulus is None else f", stimulus: {stimulus_words(stimulus)}")
                    + " ..."
                )
            warnings.simplefilter("ignore", ModelCheckWarning)  # its reason is printed below
            dataset = sweep(
                axes,
                base=base,
                duration=args.duration,
                alpha0=args.alpha0,
                sample_rate=SAMPLE_RATE_HZ,
                perturbation=PERTURBATIONS[args.perturbation],
                seed=args.seed,
                model=MODELS[args.model],
                settings=SOLVERS[args.solver],
                falls=falls,
                controller=controller,
                stimulus=stimulus,
                chunk_size=args.chunk_size,
                path=args.out,
                overwrite=args.overwrite,
                progress=not quiet(),
            )
    except (SweepError, ParameterError, FileExistsError) as error:
        raise _library_error(error) from None
    failed = int(dataset.attrs["failed_points"])
    if not lead:
        return 1 if failed else 0
    check = metadata(dataset)["model_check"]
    progress(f"model: {check['used']} ({check['reason']})")
    coords = {name: dataset[name].values.tolist() for name in axes}
    records = points(dataset)
    fallen = int(dataset.attrs["fallen_points"])
    solver = metadata(dataset)["solver"]
    result = {
        "n_points": size,
        "failed_points": failed,
        "fallen_points": fallen,
        "coords": coords,
        "points": records,
        "model": check,
        "solver": solver,
        "falls": metadata(dataset)["falls"],
        "controller": controller.describe(),
        "stimulus": None if stimulus is None else stimulus.describe(),
        "file": str(args.out) if args.out else None,
    }
    fixed = SOLVERS[args.solver]
    if fixed is not None:  # points whose num_steps is the fixed count kept the fixed step
        steps = step_count(round(args.duration * SAMPLE_RATE_HZ) + 1, fixed.samples_per_step)
        result["fixed_step_points"] = int(np.sum(dataset.num_steps.values == steps))
        progress(
            f"solver: expab2, {result['fixed_step_points']} of {size} point(s) kept the fixed step "
            f"(the rest re-solved by {fixed.fallback.name})"
        )
    rms = np.asarray([r["rms_sway_rad"] for r in records], dtype=float)
    summary = (
        (
            f"{size} point(s), {failed} failed, {fallen} fell (metrics up to the fall); RMS sway "
            f"{np.nanmin(rms):.4g}..{np.nanmax(rms):.4g} rad; "
            f"{sum(bool(r['stable']) for r in records)} linearly stable"
            + (f"; written to {args.out}" if args.out else "")
        )
        if failed < size
        else f"all {size} point(s) failed"
    )
    emit(result, args, summary)
    if failed:
        print(
            f"stance sweep: error: {failed} of {size} point(s) failed (ok = false, metrics NaN)",
            file=sys.stderr,
        )
        return 1
    return 0
