"""Memory estimates made before allocating: an impossible request is refused with the estimate and
the limit, not attempted until the machine runs out.

The limit is ``$STANCE_JAX_MEMORY_LIMIT`` (bytes) or half of this machine's physical memory: JAX,
the compiled program and the caller's own arrays need the rest.
"""

from __future__ import annotations

import os

MEMORY_FRACTION = 0.5
"""The share of physical memory one request may take, unless ``$STANCE_JAX_MEMORY_LIMIT`` says
otherwise."""


class MemoryLimitError(ValueError):
    """A request would need more memory than :func:`memory_limit` allows."""


def memory_limit() -> int:
    """Bytes one request may allocate: ``$STANCE_JAX_MEMORY_LIMIT`` or half of physical memory."""
    given = os.environ.get("STANCE_JAX_MEMORY_LIMIT")
    if given:
        try:
            return int(float(given))
        except ValueError:
            raise MemoryLimitError(
                f"STANCE_JAX_MEMORY_LIMIT = {given!r}; expected a number of bytes"
            ) from None
    return int(MEMORY_FRACTION * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def check_memory(what: str, n_bytes: int | float) -> None:
    """Raise :class:`MemoryLimitError` if ``what`` needs more than :func:`memory_limit` bytes."""
    limit = memory_limit()
    if not n_bytes <= limit:
        source = (
            "STANCE_JAX_MEMORY_LIMIT"
            if os.environ.get("STANCE_JAX_MEMORY_LIMIT")
            else "half of this machine's memory; set STANCE_JAX_MEMORY_LIMIT to change it"
        )
        raise MemoryLimitError(
            f"{what} needs about {_size(n_bytes)}, more than the limit of {_size(limit)} ({source})"
        )


def _size(n_bytes: int | float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.3g} {unit}"
    return f"{n_bytes:.0f} bytes"
