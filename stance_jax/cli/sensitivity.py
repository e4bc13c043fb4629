"""``stance sensitivity``: elasticities of sway and stability metrics w.r.t. every parameter."""

import math
import pathlib

from ..io.files import read_json
from ..model.names import ParameterError
from ..model.params import validate
from ..sensitivity import (
    METRICS,
    REPORT_FILES,
    SensitivityError,
    make_experiment,
    save_report,
    sensitivities,
)
from ._common import (
    CommandError,
    add_model_arguments,
    add_output_arguments,
    emit,
    model_parameters,
    output_folder,
    positive_float,
    progress,
    seed,
    warning,
)


def add_arguments(parser) -> None:
    add_model_arguments(parser)
    parser.add_argument(
        "--metric",
        action="append",
        choices=list(METRICS),
        metavar="NAME",
        help=f"metric to differentiate (repeatable; default all): {', '.join(METRICS)}",
    )
    parser.add_argument(
        "--from-fit",
        type=pathlib.Path,
        metavar="REPORT",
        help="evaluate at the estimates of a saved fit report (JSON with 'estimates')",
    )
    parser.add_argument(
        "--trace",
        type=pathlib.Path,
        metavar="CSV",
        help="reference release trace (time_s, angle_rad|angle_deg) for the release "
        "metrics and fit_objective (default: a synthetic release, see docs)",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="simulated seconds of the synthetic release and the perturbed run (default 10)",
    )
    parser.add_argument(
        "--seed",
        type=seed,
        default=0,
        metavar="N",
        help="seed of the perturbation torque, 0..2**32-1 (default 0)",
    )
    add_output_arguments(parser)


def fit_estimates(path: pathlib.Path) -> dict:
    """The saved fit report at ``path``: a JSON object with ``estimates`` {name: value}."""
    try:
        report = read_json(path, "fit report")
    except ValueError as error:
        raise CommandError(f"--from-fit: {error}") from None
    estimates = report.get("estimates") if isinstance(report, dict) else None
    if not isinstance(estimates, dict) or not estimates:
        raise CommandError(
            f"--from-fit: {path}: expected an object with a non-empty 'estimates' {{name: value}}"
        )
    for name, value in estimates.items():
        if (
            not isinstance(value, (int, float))
            or isinstance(value, bool)
            or not math.isfinite(value)
        ):
            raise CommandError(
                f"--from-fit: {path}: estimate {name!r} = {value!r} is not a finite number"
            )
    return report


def apply_estimates(params, estimates: dict, source):
    """``params`` with the model groups of a fit applied (``fit.groups``); nuisances are returned
    apart."""
    from fit import FitError, ParameterSpace
    from fit.free import NUISANCES

    model = {k: float(v) for k, v in estimates.items() if k not in NUISANCES}
    nuisances = {k: float(v) for k, v in estimates.items() if k in NUISANCES}
    if not model:
        return params, nuisances
    from ._free_names import parse_free

    try:
        space = ParameterSpace([parse_free(n) for n in model])
    except FitError as error:
        raise CommandError(f"--from-fit: {source}: {error}") from None
    import jax.numpy as jnp

    return space.apply(params, jnp.asarray([model[n] for n in space.names])), nuisances


def run(args) -> int:
    params = model_parameters(args)
    extra = {
        "condition": args.condition,
        "stiffness_scale": args.stiffness_scale,
        "damping_scale": args.damping_scale,
    }
    curves = None
    if args.from_fit is not None:
        report = fit_estimates(args.from_fit)
        params, nuisances = apply_estimates(params, report["estimates"], args.from_fit)
        extra["from_fit"] = {
            "report": str(args.from_fit),
            "estimates": report["estimates"],
            "ignored_nuisances": sorted(nuisances),
        }
        for key in ("objective", "std_errors", "identifiability", "correlation", "converged"):
            if key in report:
                extra["from_fit"][key] = report[key]
        if isinstance(report.get("curves"), dict) and {"time_s", "measured_rad"} <= set(
            report["curves"]
        ):
            curves = report["curves"]
    try:
        validate(params, source=str(args.from_fit or args.params or "parameters"))
    except ParameterError as error:
        raise CommandError(str(error)) from None
    metrics = args.metric or list(METRICS)
    needs = any(METRICS[m].family in ("release", "perturbed") for m in metrics)
    with output_folder(args, REPORT_FILES) as staging:
        experiment = None
        if needs:
            reference = _reference(args, curves)
            progress(f"building the experiments ({args.duration:g} s, seed {args.seed}) ...")
            try:
                experiment = make_experiment(args.duration, seed=args.seed, reference=reference)
            except SensitivityError as error:
                source = (
                    f"--trace {args.trace}"
                    if args.trace
                    else f"--from-fit {args.from_fit}: its curves"
                    if curves is not None
                    else "the synthetic release"
                )
                raise CommandError(f"{source}: {error}") from None
            extra["reference"] = (
                str(args.trace)
                if args.trace
                else "the fitted trace of --from-fit"
                if curves is not None
                else "synthetic release (docs/sensitivity.md)"
            )
        result = sensitivities(params, metrics, experiment=experiment, progress=progress)
        failed = {m: r for m, r in result.undefined.items() if "failed" in r}
        if failed:
            raise CommandError("; ".join(f"{m}: {r}" for m, r in failed.items()), status=1)
        for m, reason in result.undefined.items():
            progress(f"note: {m} has no elasticities: {reason}")
        for message in result.warnings():
            warning("sensitivity", message)
        if staging is not None:
            save_report(result, staging, extra)
    out = {
        **result.to_json_dict(),
        **extra,
        "files": [str(args.out / f) for f in REPORT_FILES] if args.out else [],
    }
    lines = [
        f"{m} = {result.value(m):.5g} "
        f"{result.describe(m)[0]}{' (UNSTABLE)' if result.stable is False else ''}: "
        + (
            ", ".join(f"{p} {e:+.3f}" for p, e in result.ranked(m)[:3])
            if m not in result.undefined
            else f"undefined ({result.undefined[m]})"
        )
        for m in result.metrics
    ]
    emit(out, args, "\n".join(lines))
    return 0


def _reference(args, curves=None):
    """The release reference: ``--trace``, else the measured curve of a trajectory fit, else
    None."""
    if args.trace is None:
        return None if curves is None else (curves["time_s"], curves["measured_rad"])
    from ..io.csv_trace import read_csv_trace
    from ..io.table import TraceError

    try:
        return read_csv_trace(args.trace)
    except (TraceError, OSError) as error:
        raise CommandError(f"--trace: {error}") from None
