"""``stance fit``: identify stiffness and damping groups from a recorded sway trace."""

import argparse
import functools
import sys
import warnings

from ..io import FORMATS, TraceError, read_trace
from ..io.files import json_ready
from ..io.read import infer_format
from ..progress import Heartbeat, Silent, on_terminal
from . import _exported
from ._body import add_body_arguments, body_options, body_report, subject_body
from ._common import (
    MODELS,
    CommandError,
    add_model_arguments,
    add_output_arguments,
    cache_directory,
    emit,
    finite_float,
    model_parameters,
    output_folder,
    positive_float,
    progress,
    quiet,
    seed,
    warning,
    warnings_as_lines,
)
from ._controller import add_controller_arguments, controller_from_args
from ._fit_options import assignment, bound_range, name_list, prior_spec
from ._stimulus import add_recorded_stimulus_arguments, record_report, record_words

FILES = ("fit.json", "fit.png")
FORCE_OFFSETS = {"auto": "auto", "mean": "mean", "linear": "linear", "none": None}
"""``--force-offset`` names and the force-plate reader's ``force_offset`` values (docs/io.md)."""


def _fraction(text: str) -> float:
    value = finite_float(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a fraction from 0 to 1")
    return value


def add_arguments(parser) -> None:
    parser.add_argument(
        "trace", metavar="TRACE", help="recording to fit (csv, mocap, forceplate or c3d)"
    )
    parser.add_argument(
        "--format", choices=list(FORMATS), help="file format (default: from the header)"
    )
    parser.add_argument(
        "--objective",
        choices=["trajectory", "stochastic"],
        default="trajectory",
        help="trajectory: release/perturbation response (3a); stochastic: spontaneous "
        "sway, noise-driven linear model by Kalman likelihood (3b)",
    )
    parser.add_argument(
        "--free",
        type=name_list,
        default=["stiffness_scale", "damping_scale"],
        metavar="NAME,...",
        help="free groups (default stiffness_scale,damping_scale); see docs/fitting.md",
    )
    add_body_arguments(parser)
    parser.add_argument(
        "--sample-rate",
        type=positive_float,
        metavar="HZ",
        help="resample the trace (anti-aliased) before fitting, e.g. 20 for sway spectra",
    )
    parser.add_argument(
        "--start",
        type=assignment,
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help="start values of free groups",
    )
    parser.add_argument(
        "--bounds",
        type=bound_range,
        nargs="+",
        default=[],
        metavar="NAME=LO:HI",
        help="bounds of free groups (e.g. measurement_noise=1e-6:1e-3 for low-passed traces)",
    )
    parser.add_argument(
        "--prior",
        type=prior_spec,
        nargs="+",
        default=[],
        metavar="NAME=MEAN:SD",
        help="Gaussian priors of free groups (NAME=lognormal:MEAN:SD a log-normal of that mean "
        "and SD); NAME=none removes a default one (active fits give stiffness_scale a passive "
        "stiffness of 0.6 +/- 0.3 m g h; docs/fitting.md)",
    )
    parser.add_argument(
        "--initial",
        choices=["estimated", "first-sample", "free"],
        default="estimated",
        help="trajectory fits: release from rest in tendon balance at a fitted alpha0 "
        "(estimated, default), at the first sample, or with alpha0 and alpha_dot0 free",
    )
    parser.add_argument(
        "--model",
        choices=list(MODELS),
        default="auto",
        help="trajectory fits: the quasi-static tendon model, checked against the full model at "
        "its estimate and refitted with the full model when they differ by more than 0.1 "
        "residual SD (auto, default), or one model only; see docs/fitting.md",
    )
    parser.add_argument(
        "--seed", type=seed, default=0, metavar="N", help="PRNG seed of the restarts"
    )
    parser.add_argument(
        "--restarts", type=int, default=1, metavar="N", help="optimisations from N starts"
    )
    add_controller_arguments(parser)
    add_recorded_stimulus_arguments(parser)
    parser.add_argument(
        "--compare",
        action="store_true",
        help="stochastic fits with a controller: also fit the passive model to the same samples "
        "and report log-likelihood, AIC, BIC and spectral misfit of both",
    )
    parser.add_argument(
        "--likelihood-rate",
        type=positive_float,
        metavar="HZ",
        help="stochastic fits: sample rate of the likelihood (default: 5 Hz for active fits and "
        "comparisons, every sample for passive fits; docs/fitting.md)",
    )
    plates = parser.add_argument_group("force plates (--format forceplate; docs/io.md)")
    plates.add_argument(
        "--force-offset",
        choices=tuple(FORCE_OFFSETS),
        help="the plates' offset removed from the summed AP force: auto (its "
        "mean, and its trend where steeper than quiet stance produces; "
        "default), mean, linear or none",
    )
    plates.add_argument(
        "--min-kept-fraction",
        type=_fraction,
        metavar="F",
        help="accept a recording when the zero-point integration keeps at "
        "least F of it (default 0.5; less than 0.5 kept still warns)",
    )
    add_model_arguments(parser, scales=False)
    add_output_arguments(parser)


def _controller(args):
    """The controller of the options (None: passive), or CommandError (status 2) for bad values."""
    from stance_jax.model.control import Passive

    controller = controller_from_args(args)
    return None if isinstance(controller, Passive) else controller


def _heartbeat(status: str):
    """A line every few seconds while the block runs, where no bar is drawn (not a terminal; not
    --quiet)."""
    return Silent() if quiet() or on_terminal() else Heartbeat("fit", status)


def _progress():
    """The fit's progress and its ``update(label, iterations, value)``: a tqdm bar on a terminal, a
    :class:`~stance_jax.progress.Heartbeat` elsewhere, nothing with ``--quiet``."""
    if quiet():
        return Silent(), None
    if not on_terminal():
        beat = Heartbeat("fit", "fitting")

        def report(label, iterations, value):
            beat.status = f"fitting ({label}: iteration {iterations}, objective {value:.6g})"

        return beat, report
    from tqdm import tqdm

    bar = tqdm(file=sys.stderr, unit="it", desc="fitting", disable=None, leave=False)

    def update(label, iterations, value):
        bar.set_description(label)
        bar.set_postfix_str(f"objective {value:.6g}")
        bar.n = iterations
        bar.refresh()

    return bar, update


def _public(result, trace) -> dict:
    """The JSON object printed: the report without the sampled curves (they are in fit.json), with
    what the reader kept of the recording, removed from it and warned about (docs/io.md), and the
    trace's known stimulus."""
    reader = {
        "kept_fraction": trace.metadata.get("kept_fraction"),
        "warnings": trace.metadata.get("warnings", []),
        "reader_removed": trace.metadata.get("removed", {}),
    }
    report = {k: v for k, v in result.to_dict().items() if k != "curves"}
    if trace.stimulus is not None and "stimulus" not in report:
        report["stimulus"] = record_report(trace.stimulus, result.options)
    if trace.legs:  # force plates: how the legs share the load and the torque (docs/legs.md)
        from ..analysis.legs import leg_report

        reader["legs"] = leg_report(trace)
    return json_ready(report | reader, nonfinite="string")


def _check_sample_rate(rate) -> None:
    """``--sample-rate`` within the rates of quiet-stance recordings
    (``io.preprocess.RATE_RANGE_HZ``), checked before the trace is read: 1e9 Hz would resample a
    10 s trace to 1e10 samples (160 GB)."""
    from ..io.preprocess import RATE_RANGE_HZ

    low, high = RATE_RANGE_HZ
    if rate is not None and not low <= rate <= high:
        raise CommandError(
            f"--sample-rate {rate:g} Hz: expected {low:g} to {high:g} Hz (below {low:g} Hz the "
            f"~1 Hz sway mode aliases; above {high:g} Hz lies beyond any stance recording)"
        )


def _reader_options(args) -> dict:
    """The readers' stimulus options and the force-plate reader's options given; the latter
    refused (status 2) for a trace of another format."""
    stimulus = {"stimulus": args.stimulus, "stimulus_kind": args.stimulus_kind}
    options = {}
    if args.force_offset is not None:
        options["force_offset"] = FORCE_OFFSETS[args.force_offset]
    if args.min_kept_fraction is not None:
        options["min_kept_fraction"] = args.min_kept_fraction
    kind = (args.format or infer_format(args.trace)) if options else "forceplate"
    if kind != "forceplate":
        given = ", ".join("--" + name.replace("_", "-") for name in options)
        raise CommandError(
            f"{given}: options of the force-plate reader, but {args.trace} is read as {kind}"
        )
    return options | stimulus


def _announce_stimulus(args, trace) -> None:
    """One line on stderr for a trace with a known stimulus: the stochastic likelihood's input, or
    a warning that a trajectory fit leaves it out."""
    from fit.active import STIMULUS_RATE_HZ

    if trace.stimulus is None:
        return
    if args.objective == "stochastic":
        rate = args.likelihood_rate or STIMULUS_RATE_HZ
        progress(f"{record_words(trace.stimulus)}; likelihood at {rate:g} Hz")
    else:
        warning(
            "fit",
            f"{record_words(trace.stimulus)} is not used by --objective trajectory "
            "(--objective stochastic takes it as the known input)",
        )


def _free(args):
    """The free quantities of ``--free``, ``--bounds`` and ``--prior`` as values
    (:mod:`._free_names`), followed by the nuisances the fit adds itself (a release's ``alpha0``,
    the stochastic noise), so that bounds and priors may name them."""
    from fit.api import INITIAL
    from fit.free import NOISE_NUISANCES

    from ._free_names import parse_free_list

    implicit = (
        NOISE_NUISANCES
        if args.objective == "stochastic"
        else [q.name for q in INITIAL.get(args.initial, ())]
    )
    return parse_free_list(args.free, dict(args.bounds), dict(args.prior), implicit)


class _WrongModel(Exception):
    """A passive fit that did not converge on a recording the active model describes."""


def _passive_check(args, trace, result, controller, params, body) -> dict:
    """``{"model_check": ...}`` (:func:`fit.model_check.model_check`) for a passive stochastic fit
    that did not converge, else ``{}``."""
    from fit.model_check import is_passive, model_check

    if args.objective != "stochastic" or not is_passive(_free(args), controller):
        return {}
    progress("the passive fit did not converge: fitting the active model to the same samples")
    bar, update = _progress()
    try:
        return {
            "model_check": model_check(
                trace, result, seed=args.seed, progress=update, base=params, body=body
            )
        }
    finally:
        bar.close()


def run(args) -> int:
    """``stance fit``; exit 0 also for a passive fit that the active model shows to be the wrong
    model (the JSON's ``model_check``; no files written)."""
    from fit.model_check import verdict_line

    try:
        return _run(args)
    except _WrongModel as rejected:
        out = rejected.args[0]
        emit(out, args, verdict_line(out["model_check"]))
        progress("no files written (the passive fit did not converge)")
        return 0


def _run(args) -> int:
    from fit import FitError, fit_trace  # keeps `stance --help` light
    from fit.model_check import verdict_line
    from fit.programs import stored_by

    from ..analysis.legs import leg_lines

    if args.restarts < 1:
        raise CommandError(f"--restarts {args.restarts}: must be at least 1")
    _check_sample_rate(args.sample_rate)
    try:
        with _heartbeat(f"reading {args.trace}"), warnings.catch_warnings():
            warnings.simplefilter(
                "ignore", UserWarning
            )  # in trace.metadata["warnings"]: printed below, one line each
            trace = read_trace(
                args.trace,
                args.format,
                height_m=args.height,
                mass_kg=args.mass,
                sample_rate=args.sample_rate,
                **_reader_options(args),
                **body_options(args),
            )
    except FileNotFoundError:
        raise CommandError(f"{args.trace}: no such file") from None
    except (TraceError, ValueError) as error:  # in the command line's words
        message = str(error).replace("min_kept_fraction=", "--min-kept-fraction ")
        message = message.replace("stimulus_kind=", "--stimulus-kind ")
        raise CommandError(message.replace("stimulus=", "--stimulus ")) from None
    for message in trace.metadata.get("warnings", []):
        warning("fit", message)
    _announce_stimulus(args, trace)
    params = model_parameters(args)
    body = subject_body(args, trace, params)
    controller = _controller(args)
    stochastic = {}
    if args.objective == "stochastic":
        stochastic = {
            "controller": controller,
            "compare": args.compare,
            "sample_rate": args.likelihood_rate if args.likelihood_rate else "auto",
        }
    elif controller is not None or args.compare or args.likelihood_rate:
        raise CommandError(
            "--controller pd, --compare and --likelihood-rate apply to --objective stochastic"
        )
    with output_folder(args, FILES) as staging:
        bar, update = _progress()
        try:  # the fit's programs through exported copies in the cache: a warm run skips tracing
            exported = functools.partial(_exported.filter_call, cache_directory())
            with stored_by(exported), warnings_as_lines("fit"):
                result = fit_trace(
                    trace,
                    _free(args),
                    args.objective,
                    dict(args.start),
                    args.seed,
                    base=params,
                    body=body,
                    restarts=args.restarts,
                    model=MODELS[args.model],
                    progress=update,
                    **({"initial": args.initial} if args.objective == "trajectory" else stochastic),
                )
        except FitError as error:
            raise CommandError(str(error)) from None
        finally:
            bar.close()
        if not result.converged:
            check = _passive_check(args, trace, result, controller, params, body)
            out = _public(result, trace) | body_report(result, []) | check
            if check.get("model_check", {}).get("verdict") == "wrong model":
                raise _WrongModel(out)
            emit(out, args, result.summary())
            reason = verdict_line(check["model_check"]) if check else result.message
            raise CommandError(f"fit did not converge: {reason}; no files written", status=1)
        if staging is not None:
            from fit.plots import fit_figure  # matplotlib only when a figure is asked for

            result.save(staging / FILES[0])
            fit_figure(result, staging / FILES[1])
    out = _public(result, trace) | body_report(
        result, [str(args.out / f) for f in FILES] if args.out else []
    )
    if "warning" in result.options:
        out["warning"] = result.options["warning"]
        warning("fit", result.options["warning"])
    emit(out, args, result.summary() + leg_lines(out.get("legs", {})))
    return 0
