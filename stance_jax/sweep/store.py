"""Storing a sweep: the Dataset, its checkpointed chunks, and its files.

Results are an ``xarray.Dataset`` whose dimensions are the axis names (coordinates: the swept
values) plus ``unit``; ``attrs["metadata"]`` holds the sweep's specification as JSON.  While a
sweep runs with a ``path``, every finished chunk is written atomically to ``<path>.partial/``
beside a manifest of the specification's digest, so a rerun of the same sweep resumes and a
different one (another model, seed, grid, ...) is refused instead of mixed in.  One process at a
time writes there (:func:`one_writer`, a lock in ``<path>.partial/``); an unreadable chunk (a
truncated file) is computed again, with a :class:`CheckpointWarning`.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import pathlib
import shutil
import threading
import warnings
import zipfile

import numpy as np
import xarray as xr

from .. import __version__
from ..analysis import simulation_metrics as mx
from ..io.exclusive import OutputLocked, exclusive_lock, interrupts_deferred
from ..io.files import json_ready, write_atomic, write_text_atomic
from ..model.names import UNITS
from .grid import Plan, SweepError

FLAGS = {
    "ok": "solve and equilibrium succeeded and every value is finite",
    "solve_ok": "diffrax reached the end or a fall and the states before it are finite",
    "fell": (
        "the body fell (centre of mass past the toe or heel): trajectory metrics are up to the fall"
    ),
    "fall_time_s": "when the body fell (s; NaN if it did not)",
    "linear_ok": "the equilibrium solve converged (static accelerations < 1e-8) and A is finite",
    "stable": (
        "every eigenvalue of A has Re < -metrics.STABILITY_MARGIN (under a controller: no "
        "characteristic root of the exact-delay loop in the right half-plane)"
    ),
    "pade_stable": "under a controller: the Pade closed loop's A is stable, as 'stable' passive",
    "unstable_roots": "under a controller: right-half-plane roots of the exact-delay loop",
}


# ------------------------------------------------------------------------ chunks and resuming


def specification(plan: Plan, options: dict) -> dict:
    """The sweep's specification: its axes and options (JSON-ready)."""
    return {"axes": {name: values.tolist() for name, values in plan.axes.items()}, **options}


def digest(spec: dict) -> str:
    """SHA-256 of the specification's JSON (the manifest's key)."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def partial_folder(path: pathlib.Path) -> pathlib.Path:
    """Where the chunks of a sweep saved to ``path`` are checkpointed."""
    return path.with_name(path.name + ".partial")


class CheckpointWarning(UserWarning):
    """A checkpointed chunk could not be read; its points are computed again."""


LOCK_NAME = "writer-{}.lock"
"""The lock file in ``<path>.partial/`` of the sweep process with that index (:func:`writer`)."""


SUFFIXES = (".nc", ".csv")
"""The file names a sweep is saved under: NetCDF, or CSV with ``<path>.json`` metadata."""


def check_path(path: str | os.PathLike, overwrite: bool) -> pathlib.Path:
    """``path`` as a ``Path``, after refusing (:class:`SweepError`) a suffix not in
    :data:`SUFFIXES`, a directory (``overwrite`` or not: it cannot be replaced by a file) and,
    unless ``overwrite``, an existing file."""
    path = pathlib.Path(path)
    if path.suffix not in SUFFIXES:
        raise SweepError(f"output {path}: expected a .nc (NetCDF) or .csv file name")
    if path.is_dir():
        raise SweepError(f"output {path} is a directory; expected a .nc or .csv file name")
    if path.exists() and not overwrite:
        raise SweepError(f"output {path} exists; pass overwrite=True to replace it")
    return path


_HELD = threading.local()
"""``folders``: the (partial folder, process index) locks this thread holds (:func:`writer`)."""


@contextlib.contextmanager
def writer(path: str | os.PathLike, process_index: int | None = None):
    """Hold the lock of ``<path>.partial/`` (``writer-<process_index>.lock``, by default
    ``jax.process_index()``'s) while the block runs; re-entrant within a thread, so a sweep of
    ``path`` called inside the block runs under it.

    A second process writing the same sweep is refused (:class:`SweepError` naming the holder's
    pid), as are a suffix :func:`check_path` refuses and a folder that cannot be written.  The
    kernel releases the lock of a killed process.  A folder created only for the lock is removed.
    """
    partial = partial_folder(check_path(path, overwrite=True)).absolute()
    if process_index is None:
        import jax

        process_index = jax.process_index()
    held = _HELD.__dict__.setdefault("folders", set())
    key = (partial, process_index)
    if key in held:
        yield
        return
    with contextlib.ExitStack() as stack:
        stack.callback(_remove_if_empty, partial)
        try:
            partial.mkdir(parents=True, exist_ok=True)
            stack.enter_context(exclusive_lock(partial, LOCK_NAME.format(process_index)))
        except OutputLocked as error:
            raise SweepError(f"output {path}: {error}") from None
        except OSError as error:
            raise SweepError(
                f"output {path}: cannot write its checkpoints to {partial} "
                f"({error.strerror or error})"
            ) from None
        held.add(key)
        stack.callback(held.discard, key)
        yield


def one_writer(sweep_function):
    """Decorate ``sweep``: with a ``path``, run it under :func:`writer` (one lock per process index:
    the hosts of a multi-process sweep share the folder)."""

    @functools.wraps(sweep_function)
    def locked(*args, path=None, **kwargs):
        if path is None:
            return sweep_function(*args, path=path, **kwargs)
        with writer(path, kwargs.get("process_index")):
            return sweep_function(*args, path=path, **kwargs)

    return locked


def _remove_if_empty(folder: pathlib.Path) -> None:
    with contextlib.suppress(OSError):
        folder.rmdir()


def clear_partial(partial: pathlib.Path) -> None:
    """Remove every checkpoint in ``partial`` (the folder and its lock files stay)."""
    for entry in partial.iterdir():  # tolerant of another process clearing the same folder
        if not (entry.name.startswith("writer-") and entry.name.endswith(".lock")):
            shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(
                missing_ok=True
            )


def _manifest_digest(partial: pathlib.Path) -> str | None:
    """The digest in ``partial/sweep.json``; None if there is none or it cannot be read."""
    try:
        return json.loads((partial / "sweep.json").read_text()).get("digest")
    except (OSError, ValueError, AttributeError):
        return None


def same_sweep(partial: pathlib.Path, spec: dict) -> bool:
    """Whether ``partial`` holds chunks of the sweep ``spec``."""
    return _manifest_digest(partial) == digest(spec)


def open_partial(partial: pathlib.Path, spec: dict) -> dict[int, dict[str, np.ndarray]]:
    """Finished chunks of an earlier run of the same sweep; a different sweep there is an error.

    The processes of one sweep open the folder at once: the first writes the manifest, and every
    process then checks the manifest it finds (one that lost the race to write it, too).
    """
    manifest = partial / "sweep.json"
    if not manifest.exists():
        partial.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):  # another process wrote it since: checked below
            write_text_atomic(manifest, json.dumps({"digest": digest(spec), "spec": spec}))
    if _manifest_digest(partial) is None:
        raise SweepError(
            f"{manifest}: unreadable manifest; delete {partial} or pass overwrite=True"
        )
    if not same_sweep(partial, spec):
        raise SweepError(
            f"{partial} holds chunks of a different sweep; delete it, use another output "
            "name or pass overwrite=True"
        )
    done = {}
    for file in sorted(partial.glob("chunk_*.npz")):
        try:
            with np.load(file) as data:
                done[int(file.stem.split("_")[1])] = {k: data[k] for k in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            warnings.warn(
                f"{file}: unreadable checkpoint ({type(error).__name__}: {error}); its points are "
                f"computed again",
                CheckpointWarning,
                stacklevel=2,
            )
    return done


def write_chunk(partial: pathlib.Path, index: int, arrays: dict[str, np.ndarray]) -> None:
    """Checkpoint chunk ``index`` (atomically, ``chunk_<index>.npz``)."""

    def savez(path: pathlib.Path) -> None:
        with path.open("wb") as file:
            np.savez(file, **arrays)

    write_atomic(partial / f"chunk_{index:06d}.npz", savez, overwrite=True)


# ----------------------------------------------------------------------------- the Dataset


def dataset(plan: Plan, results: dict[str, np.ndarray], spec: dict) -> xr.Dataset:
    """The labelled Dataset of per-point ``results``; metrics of failed points are NaN."""
    dims = tuple(plan.axes)
    shape = plan.shape
    ok = results["ok"]
    data = {}
    descriptions = mx.TRAJECTORY_METRICS | mx.LINEAR_METRICS | mx.UNIT_METRICS | FLAGS
    descriptions["num_steps"] = "solver steps"
    for name, values in results.items():
        if name in mx.UNIT_METRICS:
            data[name] = (
                dims + ("unit",),
                np.where(ok[:, None], values, np.nan).reshape(shape + (4,)),
            )
        elif values.dtype == bool or name == "num_steps":
            data[name] = (dims, values.reshape(shape))
        else:
            data[name] = (dims, np.where(ok, values, np.nan).reshape(shape))
        data[name] += ({"description": descriptions[name]},)
    coords = {name: values for name, values in plan.axes.items()} | {"unit": list(UNITS)}
    failed = int(np.sum(~ok))
    return xr.Dataset(
        data,
        coords=coords,
        attrs={
            "metadata": json.dumps(spec),
            "failed_points": failed,
            "fallen_points": int(np.sum(results["fell"] & ok)),
            "points": plan.size,
            "stance_jax_version": __version__,
        },
    )


def metadata(dataset: xr.Dataset) -> dict:
    """The sweep specification stored in ``dataset.attrs["metadata"]``."""
    return json.loads(dataset.attrs["metadata"])


def to_table(dataset: xr.Dataset):
    """A tidy ``pandas.DataFrame``: one row per point, the swept values then every variable."""
    frame = dataset.drop_dims("unit").to_dataframe()
    for name in (v for v in dataset.data_vars if "unit" in dataset[v].dims):
        for unit in dataset.unit.values:
            frame[f"{name.removesuffix('_Nm')}_{unit}_Nm"] = (
                dataset[name].sel(unit=unit).to_dataframe()[name]
            )
    return frame.reset_index()


def points(dataset: xr.Dataset) -> list[dict]:
    """One ``{axis: value, metric: value}`` dict per point (JSON-ready; NaN becomes None)."""
    return [json_ready(record, "null") for record in to_table(dataset).to_dict(orient="records")]


# --------------------------------------------------------------------------- save and load


def save(dataset: xr.Dataset, path: str | os.PathLike, *, overwrite: bool = False) -> None:
    """Write a sweep as NetCDF (``.nc``, h5netcdf) or as CSV plus ``<path>.json`` metadata;
    atomic."""
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    if path.suffix == ".nc":
        write_atomic(path, lambda p: dataset.to_netcdf(p, engine="h5netcdf"), overwrite=True)
    elif path.suffix == ".csv":
        sidecar = {
            "attrs": dict(dataset.attrs),
            "dims": [d for d in dataset.dims if d != "unit"],
            "coords": {d: dataset[d].values.tolist() for d in dataset.dims if d != "unit"},
            "variables": {
                v: {
                    "dims": list(dataset[v].dims),
                    "dtype": str(dataset[v].dtype),
                    **dataset[v].attrs,
                }
                for v in dataset.data_vars
            },
        }
        with interrupts_deferred():  # Ctrl-C cannot leave the metadata without its table
            write_text_atomic(
                path.with_name(path.name + ".json"), json.dumps(sidecar, indent=1), overwrite=True
            )
            write_atomic(
                path,
                lambda p: to_table(dataset).to_csv(p, index=False, float_format="%.17g"),
                overwrite=True,
            )
    else:
        raise SweepError(f"output {path}: expected a .nc or .csv file name")


def load(path: str | os.PathLike) -> xr.Dataset:
    """Read a sweep written by :func:`save` (NetCDF, or CSV with its ``.json`` metadata)."""
    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such sweep file")
    if path.suffix == ".nc":
        return xr.load_dataset(path, engine="h5netcdf")
    if path.suffix != ".csv":
        raise SweepError(f"{path}: expected a .nc or .csv sweep file")
    import pandas as pd

    sidecar_path = path.with_name(path.name + ".json")
    if not sidecar_path.exists():
        raise FileNotFoundError(f"{path}: its metadata file {sidecar_path} is missing")
    sidecar = json.loads(sidecar_path.read_text())
    frame = pd.read_csv(path)
    dims, coords = sidecar["dims"], sidecar["coords"]
    shape = tuple(len(coords[d]) for d in dims)
    if len(frame) != int(np.prod(shape)):
        raise SweepError(
            f"{path}: {len(frame)} rows; its metadata describes {int(np.prod(shape))} points"
        )
    data = {}
    for name, info in sidecar["variables"].items():
        attrs = {k: v for k, v in info.items() if k not in ("dims", "dtype")}
        if "unit" in info["dims"]:
            columns = [f"{name.removesuffix('_Nm')}_{u}_Nm" for u in UNITS]
            values = frame[columns].to_numpy().reshape(shape + (len(UNITS),))
        else:
            values = frame[name].to_numpy().astype(info["dtype"]).reshape(shape)
        data[name] = (tuple(info["dims"]), values, attrs)
    return xr.Dataset(
        data, coords={d: coords[d] for d in dims} | {"unit": list(UNITS)}, attrs=sidecar["attrs"]
    )
