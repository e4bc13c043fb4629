"""``stance fit-group``: every trial of every subject, fitted with delayed feedback, combined in a
hierarchical model of trials within subjects within groups (fit.hierarchy; docs/groups.md).

Prints per group the subjects' shrunk estimates, the group mean and the between-subject spread with
95 % intervals and, with two groups, their difference; ``--out`` also writes ``group.json`` (the
report and every trial's estimates) and ``group.png``.
"""

from __future__ import annotations

import argparse
import glob
import json
import re
import warnings

from ..io.files import json_ready, write_text_atomic
from ..io.read import FORMATS
from ._common import (
    CommandError,
    add_output_arguments,
    emit,
    output_folder,
    positive_int,
    progress,
    seed,
    warning,
)

FILES = ("group.json", "group.png")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


def group_option(text: str) -> tuple[str, str]:
    """``NAME=GLOB``: a group name (a letter, then letters, digits, ``_`` or ``-``) and a glob."""
    name, sep, pattern = text.partition("=")
    if not sep or not _NAME.fullmatch(name) or not pattern:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME=GLOB, e.g. controls='data/control_*.tsv'"
        )
    return name, pattern


def pattern_option(text: str) -> str:
    """A regular expression with a ``subject`` group or at least one group."""
    try:
        compiled = re.compile(text)
    except re.error as error:
        raise argparse.ArgumentTypeError(f"{text!r}: not a regular expression ({error})") from None
    if compiled.groups == 0:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a group that captures the subject, e.g. '(?P<subject>.+)_trial'"
        )
    return text


def add_arguments(parser) -> None:
    parser.add_argument(
        "--group",
        type=group_option,
        action="append",
        required=True,
        metavar="NAME=GLOB",
        help="a group and its recordings (repeat for a second group; quote the glob)",
    )
    parser.add_argument("--format", choices=list(FORMATS), help="file format (default: header)")
    parser.add_argument(
        "--controller",
        choices=("pd",),
        default="pd",
        help="the per-trial model: delayed PD feedback (the only one: the groups are compared on "
        "its gains)",
    )
    parser.add_argument(
        "--subject-pattern",
        type=pattern_option,
        metavar="REGEX",
        help="the subject of a file's stem (default: the stem up to _trial_<n>)",
    )
    sampler = parser.add_argument_group("sampler (NUTS, numpyro)")
    sampler.add_argument("--draws", type=positive_int, default=2000, metavar="N")
    sampler.add_argument("--warmup", type=positive_int, default=1000, metavar="N")
    sampler.add_argument("--chains", type=positive_int, default=4, metavar="N")
    sampler.add_argument("--seed", type=seed, default=0)
    add_output_arguments(parser)


def recordings(args) -> list[tuple[str, str, str]]:
    """``(path, subject, group)`` of every file of every ``--group``, checked before any work: a
    glob without files, a file or a subject in two groups, a repeated group name (status 2)."""
    from fit.hierarchy import SUBJECT_PATTERN, GroupError, subject_of

    names = [name for name, _ in args.group]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise CommandError(f"--group {repeated[0]}: given twice; expected distinct group names")
    if len(names) > 2:
        raise CommandError(f"--group: {len(names)} groups; expected one or two")
    out, owner, subject_group = [], {}, {}
    for name, pattern in args.group:
        paths = sorted(glob.glob(pattern))
        if not paths:
            raise CommandError(f"--group {name}={pattern}: no file matches")
        for path in paths:
            if path in owner:
                raise CommandError(f"{path}: in groups {owner[path]!r} and {name!r}")
            owner[path] = name
            try:
                subject = subject_of(path, args.subject_pattern or SUBJECT_PATTERN)
            except GroupError as error:
                raise CommandError(str(error)) from None
            known = subject_group.setdefault(subject, name)
            if known != name:
                raise CommandError(
                    f"{path}: subject {subject!r} has trials in groups {known!r} and {name!r}; "
                    "expected each subject in one group (see --subject-pattern)"
                )
            out.append((path, subject, name))
    if len(subject_group) < 2:
        raise CommandError(f"--group: {len(subject_group)} subject; expected at least two")
    return out


def read_all(files, fmt):
    """The traces, each read as ``stance fit`` reads it (bad files: status 2, naming them)."""
    from ..io import TraceError, read_trace

    traces = []
    for path, _, _ in files:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # in metadata: printed below
                trace = read_trace(path, fmt)
        except FileNotFoundError:
            raise CommandError(f"{path}: no such file") from None
        except (TraceError, ValueError) as error:
            raise CommandError(str(error)) from None
        for message in trace.metadata.get("warnings", []):
            warning("fit-group", message)
        traces.append(trace)
    return traces


def fit_trials(files, traces):
    """Each trace's active fit (one vmapped batch); ``(trials, excluded)``: the trials of the
    converged fits, and ``{source: reason}`` of the others."""
    import fit
    from fit.hierarchy import trial
    from stance_jax.model.control import DEFAULT_PD

    free = [
        fit.Scale("stiffness"),
        *(fit.ControlGain(n) for n in ("stiffness", "damping", "delay")),
    ]
    progress(f"fitting {len(traces)} trials (delayed PD, one batch)")
    results = fit.fit_batch(traces, free, "stochastic", controller=DEFAULT_PD)
    trials, excluded = [], {}
    for (path, subject, group), trace, result in zip(files, traces, results, strict=True):
        if not result.converged:
            excluded[path] = result.message
            warning("fit-group", f"{path}: left out: the fit did not converge ({result.message})")
            continue
        trials.append(trial(result, trace, subject, group, _legs(trace)))
    return trials, excluded


def _legs(trace):
    """The leg shares of a trace with a plate per leg (``docs/legs.md``), else None."""
    if len(trace.legs) < 2:
        return None
    from ..analysis.legs import leg_shares

    return leg_shares(trace)


def run(args) -> int:
    from fit.hierarchy import GroupError, compare_groups

    files = recordings(args)
    with output_folder(args, FILES) as staging:
        traces = read_all(files, args.format)
        trials, excluded = fit_trials(files, traces)
        progress(f"sampling the hierarchical model ({args.chains} chains of {args.draws} draws)")
        try:
            report, table = compare_groups(
                trials, draws=args.draws, warmup=args.warmup, chains=args.chains, seed=args.seed
            )
        except GroupError as error:
            raise CommandError(str(error), status=1) from None
        out = report | {
            "trials": [
                {"source": t.source, "subject": t.subject, "group": t.group}
                | {"values": dict(t.values), "std_errors": dict(t.std_errors)}
                for t in trials
            ],
            "excluded": excluded,
        }
        if not report["sampler"]["converged"]:
            emit(out | {"files": []}, args, summary(report))
            raise CommandError(f"{report['sampler']['message']}; no files written", status=1)
        if staging is not None:
            from fit.hierarchy.figure import group_figure  # matplotlib only for --out

            text = json.dumps(json_ready(out, "null"), indent=1) + "\n"
            write_text_atomic(staging / FILES[0], text)
            group_figure(report, table, staging / FILES[1])
    emit(
        out | {"files": [str(args.out / f) for f in FILES] if args.out else []},
        args,
        summary(report),
    )
    return 0


def summary(report) -> str:
    """One line per group and quantity (mean and spread), then the differences."""
    lines = []
    for name, group in report["groups"].items():
        lines.append(f"group {name}: {len(group['subjects'])} subjects")
        for q, mean in group["mean"].items():
            lo, hi = mean["interval_95"]
            spread = group["spread"][q]["estimate"]
            lines.append(
                f"  {q:>28s} = {mean['estimate']:.4g} ({lo:.4g} .. {hi:.4g}), spread {spread:.3g}"
            )
    for q, d in report.get("difference", {}).items():
        lo, hi = d["interval_95"]
        lines.append(
            f"difference {report['difference_of']}: {q} {d['estimate']:+.4g} "
            f"({lo:+.4g} .. {hi:+.4g})"
        )
    lines.append(f"sampler: {report['sampler']['message']}")
    return "\n".join(lines)
