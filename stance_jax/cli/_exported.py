"""Exported programs (``jax.export``) for the command line: a warm start skips tracing.

JAX's persistent compilation cache (:func:`._common.setup_compilation_cache`) removes the
compilation of a program, but JAX still traces the Python function to find the program's cache
key (for a diffrax solve a large share of a warm ``stance simulate``: docs/benchmarks.md,
"Start-up").  :func:`call` keeps the
exported StableHLO next to that cache, keyed by a name, the static options, the argument shapes,
the versions of JAX and its libraries and a digest of the source of this package and ``fit``, and
runs it without tracing.  Anything
that cannot be exported (e.g. equinox's host-callback checks, when ``EQX_ON_ERROR=raise``) runs
through ``jax.jit`` instead, with nothing written, as does a program whose static options print
an object's address (no stable key).  :func:`filter_call` is the same for ``eqx.filter_jit``'s
view of the arguments (the fits' programs, :mod:`fit.programs`).  Programs loaded once are kept
for the rest of the process.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import os
import pathlib
import re

import equinox as eqx
import jax
import jax.numpy as jnp

from ..io.files import write_atomic

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
SOURCES = (PACKAGE, PACKAGE.parent / "fit")
"""Packages whose source is part of every key (``fit`` sits beside ``stance_jax``)."""
LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax")
"""Libraries whose versions are part of every key."""
ABBREVIATED_ARRAY = re.compile(r"\b(?:bool|[fiuc]\d+)\[[\d,]*\]")
"""How equinox prints an array (``f64[3]``): a static option holding one has no exact text."""


@functools.cache
def _source_digest() -> str:
    digest = hashlib.sha256()
    for path in sorted(p for folder in SOURCES for p in folder.rglob("*.py")):
        digest.update(path.read_bytes())
    digest.update(repr([importlib.import_module(name).__version__ for name in LIBRARIES]).encode())
    return digest.hexdigest()


def _key(name: str, static_text: str, leaves, treedef) -> str | None:
    """The program's file name stem, or None where the static options have no stable text."""
    shapes = [(jnp.shape(x), str(jnp.result_type(x))) for x in leaves]
    parts = [
        name,
        static_text,
        str(treedef),
        repr(shapes),
        os.environ.get("EQX_ON_ERROR", ""),
        _source_digest(),
    ]
    text = "\n".join(parts)
    if " at 0x" in text or ABBREVIATED_ARRAY.search(
        text
    ):  # an address; an array printed without its values
        return None
    return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:32]}"


def call(directory: str | os.PathLike, name: str, fn, args: tuple, **static) -> dict:
    """``fn(*args, **static)`` (a dict of arrays) through the exported program in ``directory``,
    exporting and saving it (atomically) on first use."""
    leaves, treedef = jax.tree_util.tree_flatten(args)

    def flat(*xs):
        return fn(*jax.tree_util.tree_unflatten(treedef, xs), **static)

    return _run(
        directory,
        lambda: _key(name, repr(sorted(static.items())), leaves, treedef),
        flat,
        leaves,
        lambda: jax.jit(flat)(*leaves),
    )


def filter_call(directory: str | os.PathLike, name: str, fn, args: tuple):
    """``eqx.filter_jit(fn)(*args)`` through the exported program in ``directory``: array leaves of
    ``args`` are the program's arguments, the rest is static (its text part of the key).  ``fn``
    returns a pytree of arrays in tuples, lists and dicts."""
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)

    def flat(*xs):
        return fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, xs), static))

    return _run(
        directory,
        lambda: _key(name, repr(static), leaves, treedef),
        flat,
        leaves,
        lambda: _filter_jitted(fn)(*args),
    )


@functools.cache
def _filter_jitted(fn):
    return eqx.filter_jit(fn)


_LOADED: dict = {}
"""Programs already exported or read in this process, by file."""
_UNEXPORTABLE: set = set()
"""Files whose program could not be exported in this process (not tried again)."""


def _run(directory, stem, flat, leaves, fallback):
    """The program named ``stem()`` in ``directory`` on ``leaves``; ``fallback()`` where it cannot
    be exported (equinox's checks on: they would be host callbacks; no stable key; an export that
    failed). ``stem`` is called only when checks are off: the key reads the package's source and
    prints the options."""
    if os.environ.get("EQX_ON_ERROR", "raise") in ("raise", "breakpoint"):
        return fallback()
    name = stem()
    path = None if name is None else pathlib.Path(directory) / "exported" / f"{name}.bin"
    if path is None or path in _UNEXPORTABLE:
        return fallback()
    if path not in _LOADED and path.exists():
        _LOADED[path] = jax.export.deserialize(bytearray(path.read_bytes()))
    if path not in _LOADED:
        try:
            specs = [jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in leaves]
            exported = jax.export.export(jax.jit(flat))(*specs)
            data = exported.serialize()
        except (ValueError, ImportError, NotImplementedError):
            _UNEXPORTABLE.add(path)
            return fallback()
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, lambda tmp: tmp.write_bytes(data), overwrite=True)
        _LOADED[path] = exported
    return _LOADED[path].call(*leaves)
