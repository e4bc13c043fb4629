"""The ``stance`` command: one sub-command per module of this package.

Every sub-command prints one JSON object with ``--json``; bad input exits with status 2
and one line on standard error; a failed computation exits with status 1.

The console script (:func:`console`) sets ``EQX_ON_ERROR=nan``, unless it is set already,
before equinox is imported: equinox's run-time checks otherwise embed host callbacks, and JAX
never writes programs with host callbacks to its persistent compilation cache, so every solve
would be compiled again on every run.  A failed check then yields NaNs, which every command
reports as a failure (non-finite states are never returned as results).  :func:`main` (the same
command, e.g. from tests) leaves the process's configuration alone.
"""

import importlib
import os
import sys

SUBCOMMANDS = {
    "simulate": "Simulate the model from an initial lean (chapter 5).",
    "linearise": "Linearise (jax.jacfwd): modes, stability, reduction and margins (5.6-5.7).",
    "sweep": "Simulate and linearise a grid of conditions and parameters (vmap, sharded).",
    "sensitivity": "Elasticities of sway and stability metrics w.r.t. every parameter (gradients).",
    "fit": "Fit stiffness and damping groups to a recorded sway trace (issue 5).",
}


def console() -> int:
    """Entry point of the ``stance`` script and of ``python -m stance_jax``."""
    if "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    return main()


def main(argv=None) -> int:
    from ..model.names import ParameterError
    from ._common import CommandError, make_parser, setup_compilation_cache

    argv = sys.argv[1:] if argv is None else list(argv)
    parser, subparsers = make_parser()
    # Import only the sub-command asked for: start-up time is part of what users wait for.
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name in [chosen] if chosen in SUBCOMMANDS else SUBCOMMANDS:
        module = importlib.import_module(f"{__name__}.{name}")
        help_text = SUBCOMMANDS[name]
        module.add_arguments(subparsers.add_parser(name, help=help_text, description=help_text))
        modules[name] = module
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    setup_compilation_cache()
    try:
        return modules[args.command].run(args)
    except CommandError as error:
        print(f"stance {args.command}: error: {error}", file=sys.stderr)
        return error.status
    except ParameterError as error:   # an impossible parameter set: bad input
        print(f"stance {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"stance {args.command}: interrupted; no output written", file=sys.stderr)
        return 130
