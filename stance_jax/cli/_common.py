"""Shared pieces of the sub-commands: parser, errors, parameters, output folders."""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import shutil
import sys
import tempfile
import warnings
from contextlib import ExitStack, contextmanager

from ..io.exclusive import OutputLocked, exclusive_lock, interrupts_deferred
from ..io.files import json_ready
from ..model import Auto, FullModel, QuasiStaticModel
from ..model.conditions import CONDITIONS, condition
from ..model.names import ParameterError
from ..model.params import load, thesis_parameters

MODELS = {"auto": Auto(), "full": FullModel(), "quasistatic": QuasiStaticModel()}
"""The command line's ``--model`` names and the model values they stand for."""


class CommandError(Exception):
    """Bad input (status 2) or a failed computation (status 1), reported on one line."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = status


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def make_parser():
    parser = _Parser(
        prog="stance",
        description="Simulate, linearise, sweep, fit and analyse the quiet-stance ankle model.",
    )
    subparsers = parser.add_subparsers(dest="command", parser_class=_Parser)
    return parser, subparsers


def cache_directory() -> pathlib.Path:
    """``$STANCE_JAX_CACHE`` or ~/.cache/stance_jax."""
    return pathlib.Path(
        os.environ.get("STANCE_JAX_CACHE") or pathlib.Path.home() / ".cache" / "stance_jax"
    )


def setup_compilation_cache() -> None:
    """Use JAX's persistent compilation cache in :func:`cache_directory`."""
    import jax

    jax.config.update("jax_compilation_cache_dir", str(cache_directory()))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def fall_angle(text: str) -> float:
    """A ``--fall-angle`` above 0 and below pi/2: within it a start is a lean, not upside down."""
    value = positive_float(text)
    if not value < math.pi / 2:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not below pi/2 = 1.5708 rad (the body horizontal: a start beyond it "
            "is upside down)"
        )
    return value


def integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def positive_int(text: str) -> int:
    value = integer(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def non_negative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must not be negative")
    return value


SCALE_RANGE = (0.0, 100.0)
"""``--stiffness-scale`` / ``--damping-scale``: from no tissue stiffness (damping) to 100 times the
parameter file's; the thesis conditions span 0.1-1, and at stiffness x100 the sway mode is already
at 11.6 Hz, far above quiet stance."""


def scale(text: str) -> float:
    """A tissue scale within :data:`SCALE_RANGE`."""
    value = finite_float(text)
    low, high = SCALE_RANGE
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(
            f"{text!r} is outside {low:g}..{high:g} (a multiple of "
            "the parameter file's tissue values)"
        )
    return value


SEED_LIMIT = 2**32
"""``--seed`` takes 0 <= N < 2**32 (a PRNG key's seed)."""


def seed(text: str) -> int:
    """A PRNG seed in ``[0, 2**32)``."""
    value = integer(text)
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"{text!r} is outside 0..2**32-1")
    return value


def bounded(
    low: float | int, high: float | int, unit: str = "", why: str = "", *, whole: bool = False
):
    """An argparse type: a finite number (an integer if ``whole``) in ``low..high``, ends included;
    outside it the one line names the range, its unit and ``why`` (status 2)."""

    def parse(text: str):
        value = integer(text) if whole else finite_float(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{text!r} is outside {_number(low, whole)}..{_number(high, whole)}"
                + (f" {unit}" if unit else "")
                + (f" ({why})" if why else "")
            )
        return value

    parse.__name__ = "bounded number"
    return parse


def _number(value: float | int, whole: bool) -> str:
    return str(value) if whole else f"{value:g}"


MAX_STEPS_LIMIT = 2**31 - 1
"""``--max-steps`` takes 1..2**31-1 (a solver's step counter; 1e20 overflowed it)."""

max_steps = bounded(1, MAX_STEPS_LIMIT, whole=True)
"""A solver step limit in ``1..``:data:`MAX_STEPS_LIMIT`."""


def add_model_arguments(parser, *, scales: bool = True) -> None:
    """``--condition``, ``--stiffness-scale``, ``--damping-scale``, ``--params``."""
    parser.add_argument(
        "--condition",
        choices=list(CONDITIONS),
        default="damped-100",
        metavar="NAME",
        help=f"mechanical condition, one of {', '.join(CONDITIONS)} (default damped-100)",
    )
    if scales:
        parser.add_argument(
            "--stiffness-scale",
            type=scale,
            default=1.0,
            metavar="X",
            help="multiply every tissue stiffness (on top of the condition), 0..100",
        )
        parser.add_argument(
            "--damping-scale",
            type=scale,
            default=1.0,
            metavar="X",
            help="multiply every tissue damping (on top of the condition), 0..100",
        )
    parser.add_argument(
        "--params",
        type=pathlib.Path,
        metavar="FILE",
        help="parameter file (JSON, default: the thesis set in data/)",
    )


def add_output_arguments(parser) -> None:
    parser.add_argument("--out", type=pathlib.Path, metavar="DIR", help="write files into DIR")
    parser.add_argument("--overwrite", action="store_true", help="replace files already in --out")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def model_parameters(args):
    """The parameter set the arguments ask for: file, then condition, then scales."""
    try:
        params = load(args.params) if args.params is not None else thesis_parameters()
    except ParameterError as error:
        raise CommandError(str(error)) from None
    params = condition(args.condition).apply(params)
    return params.scaled(getattr(args, "stiffness_scale", 1.0), getattr(args, "damping_scale", 1.0))


_QUIET = {"on": False}


def add_quiet_argument(parser) -> None:
    """``--quiet`` (every sub-command): no progress lines; warnings and errors still print."""
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="print no progress on stderr (warnings and errors still print)",
    )


def set_quiet(quiet: bool) -> None:
    """Turn :func:`progress` (and the commands' progress bars and heartbeats) off for
    ``--quiet``."""
    _QUIET["on"] = bool(quiet)


def quiet() -> bool:
    return _QUIET["on"]


def progress(message: str) -> None:
    """An informational line on stderr, unless ``--quiet`` (never starting ``stance ``: only
    warnings and errors do)."""
    if not quiet():
        print(message, file=sys.stderr, flush=True)


def warning(command: str, message) -> None:
    """One line ``stance <command>: warning: <message>`` on stderr (printed even with
    ``--quiet``)."""
    print(f"stance {command}: warning: {message}", file=sys.stderr, flush=True)


@contextmanager
def warnings_as_lines(command: str):
    """Print Python warnings raised in the block as one line each (:func:`warning`)."""

    def show(message, category, filename, lineno, file=None, line=None):
        warning(command, message)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield


def emit(result: dict, args, summary: str) -> None:
    """Print ``result`` as one JSON object (non-finite numbers as ``null``) with ``--json``, else
    ``summary``."""
    print(json.dumps(json_ready(result, "null")) if args.json else summary)


STAGING_PREFIX = ".stance-"
"""Staging folders in ``--out`` are named ``.stance-<pid>-<random>``: a later run removes those of
dead processes."""


LOCK_NAME = ".stance.lock"
"""The lock file of an ``--out`` folder while a run writes into it (removed when the run ends)."""


@contextmanager
def output_folder(args, names):
    """Yield a temporary folder; on success move ``names`` into ``--out`` atomically.

    One run at a time writes into a folder: another one holding its lock is refused (status 2,
    naming its pid).  Refuses (status 2) before any work if a file exists and ``--overwrite`` was
    not given, or if ``--out`` cannot be written; on an error or interrupt nothing is written, and
    an ``--out`` folder this run created is removed again.  Staging folders left by runs that were
    killed are cleaned first.
    """
    if args.out is None:
        yield None
        return
    out = pathlib.Path(args.out)
    created = _make_folder(out)
    done = False
    try:
        with ExitStack() as lock:
            _lock(lock, out)
            clashes = [str(out / n) for n in names if (out / n).exists()]
            if clashes and not args.overwrite:
                raise CommandError(
                    f"--out: {', '.join(clashes)} exist(s); pass --overwrite to replace"
                )
            _remove_dead_staging(out)
            staging = pathlib.Path(
                tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out)
            )
            try:
                yield staging
                with interrupts_deferred():  # all of the files or none
                    for name in names:
                        os.replace(staging / name, out / name)
                    done = True
            finally:
                shutil.rmtree(staging, ignore_errors=True)
    finally:
        if created and not done and out.is_dir() and not any(out.iterdir()):
            out.rmdir()


def _make_folder(out: pathlib.Path) -> bool:
    """Create ``--out`` (and its parents); whether it was created.
    An impossible place: status 2."""
    try:  # exists() too can fail, e.g. in a folder the user may not read
        blocking = next((p for p in (out, *out.parents) if p.exists() and not p.is_dir()), None)
        if blocking is not None:
            raise CommandError(f"--out {out}: {blocking} is a file, expected a folder")
        created = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CommandError(
            f"--out {out}: cannot create the folder ({error.strerror or error})"
        ) from None
    return created


def _lock(stack: ExitStack, out: pathlib.Path) -> None:
    """Take ``out``'s lock into ``stack``; held by another run or not writable: status 2."""
    try:
        stack.enter_context(exclusive_lock(out, LOCK_NAME))
    except OutputLocked as error:
        raise CommandError(f"--out: {error}") from None
    except OSError as error:
        raise CommandError(f"--out {out}: cannot write there ({error.strerror or error})") from None


def _remove_dead_staging(out: pathlib.Path) -> None:
    """Remove ``out/.stance-<pid>-*`` folders whose process no longer runs (a killed run's
    leftovers)."""
    for folder in out.glob(f"{STAGING_PREFIX}*"):
        pid = folder.name[len(STAGING_PREFIX) :].split("-", 1)[0]
        if folder.is_dir() and (not pid.isdigit() or not _alive(int(pid))):
            shutil.rmtree(folder, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True
