"""Work shared between the processes of a ``jax.distributed`` job, and its results gathered.

Every process of the job runs the same script on the same inputs (after
``jax.distributed.initialize(...)``); :func:`shared` gives this process every ``count``-th item
from its ``jax.process_index()`` and gathers all the results on every process, in the items'
order, by an all-gather over JAX's collectives (``multihost_utils.process_allgather`` of the
pickled results: gloo on CPU, NCCL on GPU).  On one process it only calls the function.
"""

from __future__ import annotations

import hashlib
import pickle
from collections.abc import Callable, Sequence

import numpy as np


class ProcessMismatch(RuntimeError):
    """The processes of a ``jax.distributed`` job were given different work."""


def layout() -> tuple[int, int]:
    """``(jax.process_index(), jax.process_count())``: (0, 1) unless ``jax.distributed`` runs."""
    import jax

    return jax.process_index(), jax.process_count()


def allgather(obj) -> list:
    """``obj`` of every process, in process order, on every process (a collective: every process
    calls it).

    Pickled to bytes, then two all-gathers: the sizes, then the bytes padded to the largest.
    """
    from jax.experimental import multihost_utils

    data = np.frombuffer(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL), dtype=np.uint8)
    sizes = np.asarray(
        multihost_utils.process_allgather(np.asarray([data.size], dtype=np.int64))
    ).reshape(-1)
    padded = np.zeros(int(sizes.max()), dtype=np.uint8)
    padded[: data.size] = data
    gathered = np.asarray(multihost_utils.process_allgather(padded))
    return [pickle.loads(gathered[k, : int(n)].tobytes()) for k, n in enumerate(sizes)]


def barrier(name: str) -> None:
    """Wait until every process of the job has reached ``barrier(name)``."""
    from jax.experimental import multihost_utils

    multihost_utils.sync_global_devices(name)


def digest(*arrays) -> str:
    """A short digest of arrays (to check that every process was given the same inputs)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def check_same(key, what: str) -> None:
    """Raise :class:`ProcessMismatch` unless every process of the job passes the same ``key`` (a
    collective)."""
    keys = allgather(key)
    if len(set(keys)) > 1:
        raise ProcessMismatch(
            f"the processes of this jax.distributed job were given different {what} (per "
            f"process: {keys}); every process must make the same call on the same data"
        )


def shared(batch: Callable[[list], list], items: Sequence, key: Callable[[], object] = str) -> list:
    """``batch(items)``, with each process of a ``jax.distributed`` job evaluating its share.

    Process ``i`` of ``n`` calls ``batch(items[i::n])`` (nothing if its share is empty); the
    results are gathered on every process and returned in the order of ``items``.  ``key()``
    (e.g. a :func:`digest` of the inputs; called only with several processes) is first checked
    to be the same on every process (:func:`check_same`).
    """
    index, count = layout()
    items = list(items)
    if count == 1:
        return list(batch(items))
    check_same((len(items), key()), "inputs")
    mine = items[index::count]
    shares = allgather(list(batch(mine)) if mine else [])
    out = [None] * len(items)
    for k, results in enumerate(shares):
        out[k::count] = results
    return out
