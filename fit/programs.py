"""Where the fits' compiled programs come from.

A function decorated with :func:`compiled` runs as ``eqx.filter_jit(fn)``.  Inside
:func:`stored_by` it runs through ``call(name, fn, args)`` instead, a store that may keep
programs between processes: the ``stance`` command passes one that loads ``jax.export``-ed
programs, so that a warm ``stance fit`` skips tracing (``stance_jax/cli/_exported.py``;
docs/benchmarks.md, "Start-up").  The store sees ``args`` as ``eqx.filter_jit`` does: array
leaves are arguments, everything else is static.
"""

from __future__ import annotations

import functools
from contextlib import contextmanager

import equinox as eqx

_STORES: list = []


def compiled(fn):
    """``eqx.filter_jit(fn)``, or the innermost :func:`stored_by` store's program of ``fn``."""
    jitted = eqx.filter_jit(fn)
    name = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def run(*args):
        return _STORES[-1](name, fn, args) if _STORES else jitted(*args)

    return run


@contextmanager
def stored_by(call):
    """Run :func:`compiled` functions through ``call(name, fn, args)`` in the block."""
    _STORES.append(call)
    try:
        yield
    finally:
        _STORES.pop()
