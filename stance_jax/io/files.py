"""The one place where files are written atomically, JSON documents are read, and non-finite
numbers are made JSON-safe.

JSON has no NaN or infinity.  Two encodings serve two readers, chosen by ``nonfinite``:

* ``"string"`` (``"nan"``, ``"inf"``, ``"-inf"``) for documents this package reads back
  (fit reports, sweep metadata): :func:`restore_nonfinite` turns them into floats again;
* ``"null"`` for command-line output read by other programs, where a missing number is ``null``.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Callable, Mapping

import numpy as np

NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def write_atomic(
    path: str | os.PathLike, write: Callable[[pathlib.Path], None], *, overwrite: bool = False
) -> None:
    """Call ``write(temporary)`` beside ``path``, then rename it onto ``path`` in one step.

    Readers see the old file or the new one, never a half-written one; the temporary file is
    removed if ``write`` fails.  An existing ``path`` is refused unless ``overwrite``.
    """
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> None:
    """:func:`write_atomic` of a text file."""
    write_atomic(path, lambda tmp: tmp.write_text(text), overwrite=overwrite)


def read_json(path: str | os.PathLike, what: str, error: type[Exception] = ValueError):
    """The parsed JSON document at ``path``; ``error`` names the file and ``what`` it should be."""
    path = pathlib.Path(path)
    if (
        path.exists() and not path.is_dir() and not path.is_file()
    ):  # a device or pipe: never ends, or blocks
        raise error(f"{path}: not a regular file, expected a {what} (JSON file)")
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, expected a {what} (JSON file)") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, an integer of over 4300 digits
        raise error(f"{path}: not valid JSON, expected a {what} ({exc})") from None
    except RecursionError:
        raise error(f"{path}: nested too deeply to be a {what} (JSON file)") from None
    except OSError as exc:
        raise error(
            f"{path}: cannot be read ({exc.strerror or exc}), expected a {what} (JSON file)"
        ) from None


def json_ready(value, nonfinite: str = "null"):
    """``value`` with numpy scalars made Python numbers and non-finite floats encoded.

    ``nonfinite`` is ``"null"`` (``None``) or ``"string"`` (see the module docstring); mappings,
    lists and tuples are converted recursively.
    """
    if nonfinite not in ("null", "string"):
        raise ValueError(f"nonfinite = {nonfinite!r}; expected 'null' or 'string'")
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        if nonfinite == "null":
            return None
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, Mapping):
        return {k: json_ready(v, nonfinite) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v, nonfinite) for v in value]
    return value


def restore_nonfinite(value):
    """Inverse of ``json_ready(..., nonfinite="string")``."""
    if isinstance(value, str) and value in NONFINITE:
        return NONFINITE[value]
    if isinstance(value, Mapping):
        return {k: restore_nonfinite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [restore_nonfinite(v) for v in value]
    return value
