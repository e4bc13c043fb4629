"""Exported programs (``jax.export``) for the command line: a warm start skips tracing.

JAX's persistent compilation cache (:func:`._common.setup_compilation_cache`) removes the
compilation of a program, but JAX still traces the Python function to find the program's cache
key: about 1 s for a diffrax solve, a third of a warm ``stance simulate``.  :func:`call` keeps the
exported StableHLO next to that cache, keyed by a name, the static options, the argument shapes,
the JAX version and a digest of this package's source, and runs it without tracing.  Anything
that cannot be exported (e.g. equinox's host-callback checks, when ``EQX_ON_ERROR=raise``) runs
through ``jax.jit`` instead, with nothing written.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib

import jax
import jax.numpy as jnp

from ..io.files import write_atomic

PACKAGE = pathlib.Path(__file__).resolve().parents[1]


@functools.cache
def _source_digest() -> str:
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _key(name: str, static: dict, leaves, treedef) -> str:
    shapes = [(jnp.shape(x), str(jnp.result_type(x))) for x in leaves]
    parts = [name, repr(sorted(static.items())), str(treedef), repr(shapes), jax.__version__,
             os.environ.get("EQX_ON_ERROR", ""), _source_digest()]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


def call(directory: str | os.PathLike, name: str, fn, args: tuple, **static) -> dict:
    """``fn(*args, **static)`` (a dict of arrays) through the exported program in ``directory``,
    exporting and saving it (atomically) on first use."""
    leaves, treedef = jax.tree_util.tree_flatten(args)

    def flat(*xs):
        return fn(*jax.tree_util.tree_unflatten(treedef, xs), **static)

    if os.environ.get("EQX_ON_ERROR", "raise") in ("raise", "breakpoint"):
        return jax.jit(flat)(*leaves)  # equinox's checks would be host callbacks: not exportable
    path = pathlib.Path(directory) / "exported" / f"{name}-{_key(name, static, leaves, treedef)}.bin"
    if path.exists():
        return jax.export.deserialize(bytearray(path.read_bytes())).call(*leaves)
    try:
        specs = [jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in leaves]
        exported = jax.export.export(jax.jit(flat))(*specs)
        data = exported.serialize()
    except (ValueError, ImportError, NotImplementedError):
        return jax.jit(flat)(*leaves)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda tmp: tmp.write_bytes(data), overwrite=True)
    return exported.call(*leaves)
