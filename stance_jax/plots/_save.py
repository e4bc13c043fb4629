"""Writing a figure: atomically, in the format its file name asks for."""

from __future__ import annotations

import os
import pathlib

import matplotlib
from matplotlib.figure import Figure

from ..io.files import write_atomic

PathLike = str | os.PathLike


def save(figure: Figure, path: PathLike, dpi: int) -> None:
    """Write ``figure`` to ``path`` (replacing it) in the format of its suffix (default:
    rcParams)."""
    path = pathlib.Path(path)
    kind = path.suffix[1:] or matplotlib.rcParams["savefig.format"]
    write_atomic(path, lambda tmp: figure.savefig(tmp, format=kind, dpi=dpi), overwrite=True)
