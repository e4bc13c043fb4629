"""``stance design``: the perturbation that measures a target best within a laboratory's limits
(fit.design; docs/design.md).

Writes into ``--out``: ``stimulus.csv`` (``time_s`` and the stimulus column of the readers, at
``--rate``), ``spectrum.csv`` (its lines), ``design.json`` and ``design.png``; prints the
predicted standard errors of the design against a flat 0.05-3 Hz multisine and Peterka's PRTS
under the same limits.
"""

from __future__ import annotations

import json
import math
import pathlib

from ..io.trace import STIMULUS_KINDS
from ._common import (
    CommandError,
    add_output_arguments,
    emit,
    output_folder,
    positive_float,
    positive_int,
    progress,
    seed,
)
from ._stimulus import KIND_WORDS

FILES = ("stimulus.csv", "spectrum.csv", "design.json", "design.png")


def add_arguments(parser) -> None:
    parser.add_argument("--kind", choices=STIMULUS_KINDS, required=True, help="the stimulus kind")
    parser.add_argument(
        "--target",
        default="passive_stiffness",
        metavar="NAME[,NAME]",
        help="what to measure best: passive_stiffness (default), control_stiffness, "
        "control_damping, control_delay, proprioceptive_weight, visual_weight",
    )
    parser.add_argument(
        "--criterion",
        choices=("A", "D"),
        default="A",
        help="A: sum of the targets' relative variances (default); D: their log-determinant",
    )
    limits = parser.add_argument_group("limits")
    limits.add_argument("--max-sway-deg", type=positive_float, default=0.5, metavar="DEG")
    limits.add_argument("--max-sway-peak-deg", type=positive_float, metavar="DEG")
    limits.add_argument("--max-torque-rms", type=positive_float, metavar="NM")
    limits.add_argument("--max-torque-peak", type=positive_float, metavar="NM")
    limits.add_argument("--max-tilt-rms-deg", type=positive_float, metavar="DEG")
    limits.add_argument("--max-tilt-peak-deg", type=positive_float, metavar="DEG")
    signal = parser.add_argument_group("signal")
    signal.add_argument("--duration", type=positive_float, default=180.0, metavar="S")
    signal.add_argument("--period", type=positive_float, default=20.0, metavar="S")
    signal.add_argument(
        "--band", type=positive_float, nargs=2, default=(0.05, 3.0), metavar=("F_MIN", "F_MAX")
    )
    signal.add_argument(
        "--rate", type=positive_float, default=100.0, metavar="HZ", help="stimulus.csv's rate"
    )
    parser.add_argument(
        "--prior",
        type=pathlib.Path,
        metavar="FILE",
        help='JSON: the truth\'s fields as numbers or {"mean": m, "sd": s} (docs/design.md)',
    )
    parser.add_argument("--prior-draws", type=positive_int, default=16, metavar="N")
    parser.add_argument("--seed", type=seed, default=0, help="of the prior's draws")
    add_output_arguments(parser)


def _constraints(args):
    """The limits in SI units; a limit of the other kind is bad input."""
    from fit.design import Constraints

    torque = (args.max_torque_rms, args.max_torque_peak)
    tilt = (args.max_tilt_rms_deg, args.max_tilt_peak_deg)
    if args.kind == "torque" and any(x is not None for x in tilt):
        raise CommandError("--max-tilt-rms-deg/--max-tilt-peak-deg apply to --kind surface|visual")
    if args.kind != "torque" and any(x is not None for x in torque):
        raise CommandError("--max-torque-rms/--max-torque-peak apply to --kind torque")
    if args.kind == "torque":
        rms, peak = torque
    else:
        rms, peak = (None if x is None else math.radians(x) for x in tilt)
    sway_peak = None if args.max_sway_peak_deg is None else math.radians(args.max_sway_peak_deg)
    return Constraints(math.radians(args.max_sway_deg), sway_peak, rms, peak)


def _prior(args):
    """The nominal truth and the prior's draws (None without ``--prior`` or without spread)."""
    from fit.design import Truth
    from fit.design.prior import truth_prior
    from fit.free import FitError

    if args.prior is None:
        return Truth(), None
    try:
        spec = json.loads(pathlib.Path(args.prior).read_text())
    except OSError as error:
        raise CommandError(f"--prior {args.prior}: {error.strerror or error}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CommandError(f"--prior {args.prior}: not JSON ({error})") from None
    try:
        return truth_prior(spec, args.prior_draws, args.seed)
    except FitError as error:
        raise CommandError(f"--prior {args.prior}: {error}") from None


def _stimulus_units(kind: str, value: float) -> float:
    return value if kind == "torque" else math.degrees(value)


def _summary(assessment, kind: str) -> dict:
    return {
        "std_errors": assessment.std_errors,
        "sway_rms_deg": math.degrees(assessment.sway_rms),
        "sway_peak_deg": math.degrees(assessment.sway_peak),
        "stimulus_rms": _stimulus_units(kind, assessment.stimulus_rms),
        "stimulus_peak": _stimulus_units(kind, assessment.stimulus_peak),
        "crest_factor": assessment.crest_factor,
        "binding": assessment.binding,
    }


def run(args) -> int:
    import jax
    import numpy as np

    from fit.active import STIMULUS_RATE_HZ
    from fit.design import assess, design, experiment
    from fit.design.design import lines_of
    from fit.design.figure import design_figure
    from fit.design.optimise import TOLERANCE
    from fit.free import FitError
    from stance_jax.io.stimulus_columns import WRITTEN_COLUMNS

    from ..io.files import json_ready
    from ..plots._save import save
    from ..stimulus import KINDS, PRTS, Multisine

    constraints = _constraints(args)
    targets = tuple(t.strip() for t in args.target.split(",") if t.strip())
    kind = KINDS[args.kind]
    unit = "N m" if args.kind == "torque" else "deg"
    truth, draws = _prior(args)
    try:
        lines_of(
            targets,
            args.criterion,
            args.duration,
            args.period,
            tuple(args.band),
            rate_hz=STIMULUS_RATE_HZ,
        )
    except FitError as error:
        raise CommandError(str(error)) from None
    with output_folder(args, FILES) as staging:
        progress(f"designing the {KIND_WORDS[args.kind]} for {', '.join(targets)} ...")
        try:
            nominal = experiment(truth)
            prior = None if draws is None else jax.vmap(experiment)(draws)
            result = design(
                nominal,
                kind,
                constraints,
                targets=targets,
                criterion=args.criterion,
                duration_s=args.duration,
                period_s=args.period,
                band_hz=tuple(args.band),
                prior=prior,
            )
            flat = assess(
                nominal, kind, Multisine.design(20.0, 0.05, 3.0), constraints, args.duration
            )
            prts = assess(nominal, kind, PRTS(1.0), constraints, args.duration)
        except FitError as error:
            raise CommandError(str(error)) from None
        if not result.converged:
            raise CommandError(
                f"the design did not converge: its starts end at criteria {result.start_criteria} "
                f"(expected within {TOLERANCE:.1%}); nothing written",
                status=1,
            )
        a = result.assessment
        out = {
            "kind": args.kind,
            "stimulus_unit": unit,
            "targets": list(targets),
            "criterion": args.criterion,
            "duration_s": args.duration,
            "period_s": args.period,
            "band_hz": list(args.band),
            "constraints": {
                k: v for k, v in vars(args).items() if k.startswith("max_") and v is not None
            },
            "truth": {k: float(v) for k, v in vars(truth).items()},
            "truth_values": nominal.objective.space.as_dict(nominal.values),
            "prior_draws": None if draws is None else args.prior_draws,
            "converged": result.converged,
            "start_criteria": list(result.start_criteria),
            "predicted_std_errors": a.std_errors,
            "flat_std_errors": flat.std_errors,
            "prts_std_errors": prts.std_errors,
            **{k: v for k, v in _summary(a, args.kind).items() if k != "std_errors"},
            "flat": _summary(flat, args.kind),
            "prts": _summary(prts, args.kind),
            "spectrum": a.signal.parameters(),
            "files": [str(pathlib.Path(args.out) / n) for n in FILES] if args.out else [],
        }
        if staging is not None:
            t = np.arange(int(round(args.duration * args.rate)) + 1) / args.rate
            column = WRITTEN_COLUMNS[args.kind]
            values = np.asarray(a.signal(t))
            np.savetxt(
                staging / "stimulus.csv",
                np.column_stack([t, values]),
                delimiter=",",
                header=f"time_s,{column}",
                comments="",
                fmt="%.10g",
            )
            f, X = a.signal.spectrum()
            np.savetxt(
                staging / "spectrum.csv",
                np.column_stack([f, np.abs(X), np.angle(X)]),
                delimiter=",",
                header=f"frequency_hz,amplitude_{column.split('_')[-1]},phase_rad",
                comments="",
                fmt="%.10g",
            )
            (staging / "design.json").write_text(
                json.dumps(json_ready(out, "null"), indent=1) + "\n"
            )
            save(design_figure(result, flat, prts), staging / "design.png", dpi=100)
    target = targets[0]
    gain = flat.std_errors[target] / a.std_errors[target]
    emit(
        out,
        args,
        f"{target}: predicted standard error {a.std_errors[target]:.3g} (flat multisine "
        f"{flat.std_errors[target]:.3g}, {gain:.1f}x; PRTS {prts.std_errors[target]:.3g}); "
        f"sway {math.degrees(a.sway_rms):.2f} deg rms, stimulus "
        f"{_stimulus_units(args.kind, a.stimulus_rms):.3g} {unit} rms, crest factor "
        f"{a.crest_factor:.2f} ({a.binding} binds)",
    )
    return 0
