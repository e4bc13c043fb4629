"""Delimited text tables with a header row, read with line numbers for error messages."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np


class TraceError(ValueError):
    """A recording cannot be read as a sway trace; the message names file, column and line."""


QUOTE_LIMIT = 200
"""Most characters of a file's content (a line, a header, a name) that an error message quotes."""


def shown(value, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)`` cut to ``limit`` characters, saying how long the whole was."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


@dataclasses.dataclass(frozen=True)
class Where:
    """Where each sample came from: ``rows[i]`` is the file line (or C3D frame) of sample i."""

    source: str
    rows: np.ndarray
    row_word: str = "line"

    def at(self, i: int | np.integer) -> str:
        return f"{self.row_word} {int(self.rows[i])}"


@dataclasses.dataclass(frozen=True)
class Table:
    """Columns of a numeric table by header name; missing or empty fields are NaN."""

    source: str
    names: tuple[str, ...]
    data: np.ndarray  # (n_rows, n_columns)
    where: Where

    def require(self, names) -> np.ndarray:
        """The named columns as an (n_rows, k) array; one error lists every missing name."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise TraceError(
                f"{self.source}: missing column(s) {shown(missing)}; "
                f"the header has {shown(list(self.names))}"
            )
        return self.data[:, [self.names.index(n) for n in names]]


_MISSING = {"", "nan", "na", "n/a", "null", "none"}


def _delimiter(header: str) -> str | None:
    return "\t" if "\t" in header else "," if "," in header else ";" if ";" in header else None


def _field(text: str, source: str, line: int, name: str) -> float:
    text = text.strip().strip('"').strip()
    if text.lower() in _MISSING:
        return float("nan")
    try:
        return float(text)
    except ValueError:
        raise TraceError(
            f"{source}: line {line}, column {shown(name, 60)}: {shown(text, 60)} is not a number"
        ) from None


def read_table(path) -> Table:
    """Read a text table: first non-blank, non-``#`` line is the header; delimiter is tab,
    comma or semicolon (whichever the header contains), else whitespace."""
    path = pathlib.Path(path)
    source = str(path)
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise TraceError(f"{source}: cannot read file ({error.strerror or error})") from None
    if b"\x00" in raw[:4096]:
        raise TraceError(f"{source}: binary file, not a text table")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    numbered = [(i + 1, line.rstrip("\r")) for i, line in enumerate(text.split("\n"))]
    numbered = [
        (i, line) for i, line in numbered if line.strip() and not line.lstrip().startswith("#")
    ]
    if not numbered:
        raise TraceError(f"{source}: empty file (no header row)")
    (_, header), body = numbered[0], numbered[1:]
    delimiter = _delimiter(header)
    names = tuple(n.strip().strip('"').strip() for n in header.split(delimiter))
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise TraceError(
            f"{source}: column(s) {shown(duplicated)} appear more than once in the header"
        )
    rows = []
    for line, content in body:
        fields = content.split(delimiter)
        if len(fields) != len(names):
            raise TraceError(
                f"{source}: line {line} has {len(fields)} fields, the header has {len(names)}"
            )
        rows.append([_field(f, source, line, n) for f, n in zip(fields, names)])
    data = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return Table(source, names, data, Where(source, np.array([i for i, _ in body], dtype=int)))


def header_names(path) -> tuple[str, ...]:
    """The header of a text table without parsing the rest (for format inference)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(65536)
    except OSError as error:
        raise TraceError(f"{path}: cannot read file ({error.strerror or error})") from None
    if b"\x00" in head:
        return ()
    for line in head.decode("utf-8-sig", errors="replace").splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            return tuple(n.strip().strip('"').strip() for n in line.split(_delimiter(line)))
    return ()
