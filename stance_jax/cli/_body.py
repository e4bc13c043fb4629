"""The subject's body on the command line: ``--mass``, ``--height`` and ``--sex``
(docs/subjects.md)."""

import argparse
import functools

from ..io.read import infer_format
from ._common import CommandError, positive_float, progress


def _subject(what: str, text: str) -> float:
    """``--mass`` or ``--height`` within the readers' ranges
    (:data:`stance_jax.model.anthropometry.RANGES`)."""
    from ..model.anthropometry import check_range
    from ..model.names import ParameterError

    try:
        return check_range(what, positive_float(text), "--" + what)
    except ParameterError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_body_arguments(parser) -> None:
    """``--height``, ``--mass``, ``--sex``."""
    parser.add_argument(
        "--height",
        type=functools.partial(_subject, "height"),
        metavar="M",
        help="subject height: the fit's body (docs/subjects.md); force plates: also the CoM height "
        "of the angle (default: heights_m.tsv beside the file)",
    )
    parser.add_argument(
        "--mass",
        type=functools.partial(_subject, "mass"),
        metavar="KG",
        help="subject mass: the fit's body (force plates: default from the vertical force)",
    )
    parser.add_argument(
        "--sex",
        choices=["female", "male"],
        help="the subject's sex: de Leva's CoM height fraction (docs/subjects.md)",
    )


def body_options(args) -> dict:
    """``com_fraction`` of ``--sex`` for the force-plate reader, whose angle uses the CoM height."""
    from ..model.anthropometry import COM_FRACTIONS

    if args.sex is None or (args.format or infer_format(args.trace)) != "forceplate":
        return {}
    return {"com_fraction": COM_FRACTIONS[args.sex]}


def subject_body(args, trace, params):
    """The fit's body (:func:`~stance_jax.model.anthropometry.body_of` the trace, which carries
    ``--mass`` and ``--height``), or ``params``' own (one line on stderr); CommandError (status
    2) for ``--mass``, ``--height`` or ``--sex`` where the trace lacks the rest of the body."""
    from ..model.anthropometry import body_of, reference_body

    body = body_of(trace, args.sex)
    if body is not None:
        return body
    given = [f"--{n}" for n in ("mass", "height", "sex") if getattr(args, n) is not None]
    if given:
        lacks = "mass" if trace.metadata.get("mass_kg") is None else "height"
        raise CommandError(
            f"{', '.join(given)}: a {trace.metadata.get('format', 'csv')} trace does not know the "
            f"subject's {lacks}; pass --{lacks} too"
        )
    m, h = float(params.body.m), float(params.body.h)
    source = "thesis" if args.params is None else f"--params {args.params}"
    progress(
        f"body: {source} ({m:g} kg, {h:g} m CoM height); pass --mass and --height for the subject's"
    )
    return reference_body(params, source)


def body_report(result, files) -> dict:
    """The JSON's ``body`` (docs/subjects.md) and ``files``."""
    return {"body": result.options["body"], "files": files}
