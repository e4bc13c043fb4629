"""The ``stance`` command: one sub-command per module of this package.

Every sub-command prints one JSON object with ``--json``; bad input exits with status 2
and one line on standard error; a failed computation exits with status 1.  No traceback reaches
a user: an exception no sub-command expected is one line too (:func:`unexpected_error`; status 1,
or 2 for this project's input errors and unusable files); ``STANCE_DEBUG=1`` re-raises it.

The console script (:func:`console`) sets ``EQX_ON_ERROR=nan``, unless it is set already,
before equinox is imported: equinox's run-time checks otherwise embed host callbacks, and JAX
never writes programs with host callbacks to its persistent compilation cache, so every solve
would be compiled again on every run.  A failed check then yields NaNs, which every command
reports as a failure (non-finite states are never returned as results).  It also sets
``PJRT_NPROC=1``, unless it is set already (:func:`configure_process`): one thread in XLA's CPU
pool, so that jaxlib 0.10's batched LAPACK kernels cannot deadlock (``docs/troubleshooting.md``;
importing the package sets neither).  When the command is done
it flushes its output, runs the ``atexit`` handlers and ends the process with ``os._exit``, which
skips tearing down JAX's runtime and its modules (what that saves: ``docs/benchmarks.md``,
"Start-up").  :func:`main` (the same command, e.g. from tests) leaves the process's configuration
alone and returns.
"""

import atexit
import importlib
import os
import sys
import typing

SUBCOMMANDS = {
    "simulate": "Simulate the model from an initial lean (chapter 5).",
    "linearise": "Linearise (jax.jacfwd): modes, stability, reduction and margins (5.6-5.7).",
    "sweep": "Simulate and linearise a grid of conditions and parameters (vmap, sharded).",
    "sensitivity": "Elasticities of sway and stability metrics w.r.t. every parameter (gradients).",
    "fit": "Fit stiffness and damping groups to a recorded sway trace.",
    "fit-group": "Compare groups of subjects: trials within subjects within groups (NUTS).",
    "design": "Design the perturbation that measures a target best (Fisher information).",
}


def configure_process() -> None:
    """The environment :func:`console` sets, each only where the user has not: ``EQX_ON_ERROR=nan``
    (before equinox is imported) and ``PJRT_NPROC=1`` (one thread in XLA's CPU pool, read when JAX
    creates its CPU backend: jaxlib 0.10's batched LAPACK kernels then never wait on the pool, which
    could deadlock; ``docs/troubleshooting.md``)."""
    if "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    os.environ.setdefault("PJRT_NPROC", "1")


def console() -> typing.NoReturn:
    """Entry point of the ``stance`` script and of ``python -m stance_jax``: runs :func:`main` and
    exits with its status."""
    configure_process()
    try:
        status = main()
    except KeyboardInterrupt:  # while the sub-command is imported, before main's own handler
        print("stance: interrupted", file=sys.stderr)
        status = 130
    _exit(status)


def _exit(status: int) -> typing.NoReturn:
    """End the process with ``status`` once its output and ``atexit`` handlers are done, skipping
    the interpreter's teardown (every file the commands write is closed and renamed into place
    before this)."""
    sys.stdout.flush()
    sys.stderr.flush()
    atexit._run_exitfuncs()
    os._exit(status)


def main(argv=None) -> int:
    from ..model.names import ParameterError
    from ._common import (
        CommandError,
        add_quiet_argument,
        make_parser,
        set_quiet,
        setup_compilation_cache,
    )

    argv = sys.argv[1:] if argv is None else list(argv)
    parser, subparsers = make_parser()
    # Import only the sub-command asked for: start-up time is part of what users wait for.
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name in [chosen] if chosen in SUBCOMMANDS else SUBCOMMANDS:
        module = importlib.import_module(f"{__name__}.{name.replace('-', '_')}")
        help_text = SUBCOMMANDS[name]
        subparser = subparsers.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(subparser)
        add_quiet_argument(subparser)
        modules[name] = module
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    setup_compilation_cache()
    set_quiet(args.quiet)
    try:
        return modules[args.command].run(args)
    except CommandError as error:
        print(f"stance {args.command}: error: {error}", file=sys.stderr)
        return error.status
    except ParameterError as error:  # an impossible parameter set: bad input
        print(f"stance {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"stance {args.command}: interrupted; nothing half-written is left", file=sys.stderr)
        return 130
    except Exception as error:  # noqa: BLE001 - the last line of defence: no traceback
        # reaches a user
        if os.environ.get("STANCE_DEBUG") == "1":
            raise
        status, message = unexpected_error(error)
        print(f"stance {args.command}: error: {message}", file=sys.stderr)
        return status


MESSAGE_LIMIT = 300
"""Characters of an unexpected exception's message that are shown (its first line only)."""


def unexpected_error(error: Exception) -> tuple[int, str]:
    """Exit status and one-line message of an exception no sub-command turned into a
    ``CommandError``.

    A ``ValueError`` subclass of this project (``TraceError``, ``FitError``, ``SweepError``,
    ``MemoryLimitError``, ...) is bad input (2); an ``OSError`` naming a file is a file that cannot
    be used (2); ``MemoryError`` is a computation that ran out of memory (1); anything else is an
    internal error (1), its traceback shown with ``STANCE_DEBUG=1``."""
    text = (str(error).strip().splitlines() or [""])[0][:MESSAGE_LIMIT]
    if isinstance(error, MemoryError):
        return (
            1,
            "out of memory: the request needs more memory than this machine has (ask for fewer "
            "samples or points)",
        )
    if isinstance(error, ValueError) and type(error).__module__.split(".")[0] in (
        "stance_jax",
        "fit",
    ):
        return 2, text
    if isinstance(error, OSError) and error.filename is not None:
        return 2, f"{error.filename}: {error.strerror or text}"
    return (
        1,
        f"internal error: {type(error).__name__}: {text} (set STANCE_DEBUG=1 for the traceback)",
    )
