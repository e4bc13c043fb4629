"""Vectorised sweeps: simulate and linearise every point of a parameter grid with one ``vmap``.

A sweep is a grid (outer product) of named axes, in the order given:

* ``"stiffness_scale"``, ``"damping_scale"``: multiply every tissue stiffness / damping;
* ``"condition"``: names of :data:`stance_jax.model.conditions.CONDITIONS` (their scales multiply
  the two above);
* any name of :data:`stance_jax.model.params.PARAMETER_NAMES` (``"k_b_CD"``, ``"m"``, ``"d_AB"``, ...):
  the value replaces the base value, *before* the scales (so ``k_b_CD`` = 1e5 at stiffness
  scale 0.5 simulates 5e4);
* ``"seed"``: integer seeds of the perturbation torque (``jax.random.PRNGKey(seed)``).

Every point is evaluated by the same pure function (equilibrium, ``jax.jacfwd`` state space,
diffrax solve from the thesis initial condition, :mod:`stance_jax.metrics`), ``vmap``-ed over a
chunk of points.  The trajectory metrics come from the full model (3.15) or, with
``model="quasistatic"`` (the default for sweeps of at least :data:`QUASISTATIC_MIN_POINTS` points),
from the quasi-static tendon model of :mod:`stance_jax.model.quasistatic`, checked against the full
model at a few points before sweeping (:data:`CHECK_TOLERANCE`); the linearisation always uses
the full model.  Each chunk is padded to a multiple of the device count and sharded over the
local devices along a 1-D mesh axis ``"points"`` (``jax.sharding.NamedSharding``); every
device runs the same jitted program on its shard (see :func:`_evaluate_chunk`), so the same
call uses one CPU or every GPU of a machine and the numbers do not depend on the device count.  Eigenvalues are taken on the CPU (JAX's
non-symmetric eigensolver runs there).  Memory is bounded by the chunk: only per-point
metrics are kept.  With ``path`` each finished chunk is written atomically to
``<path>.partial/``; rerunning the same call resumes from the chunks there, and the final
file is written atomically at the end.  Several hosts: see ``docs/sweeps.md``.

Failed points (solver failure, non-finite state, equilibrium not found) keep ``ok = False``
and NaN metrics; they are counted in ``attrs["failed_points"]``, never dropped.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import pathlib
import shutil
import sys
import warnings
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Float
from tqdm.auto import tqdm

from . import __version__
from .model import full as dyn
from . import metrics as mx
from .model import quasistatic as qs
from .model.conditions import CONDITIONS
from .model.equilibrium import equilibrium, static_residual
from .model.inputs import ZeroTorque
from .linear import StateSpace, state_space
from .model.params import (ANGLE_SIGN, PARAMETER_NAMES, UNITS, ParameterError, Params, _split,
                     thesis_parameters)
from .model.params import set as set_parameter
from .model.perturbation import band_limited_noise, thesis_perturbation
from .simulate import SolverSettings, sample_times, solve

SCALE_AXES = ("stiffness_scale", "damping_scale")
CONDITION_AXIS = "condition"
SEED_AXIS = "seed"
PERTURBATIONS = ("none", "thesis", "noise")
MODELS = ("auto", "full", "quasistatic")
QUASISTATIC_MIN_POINTS = 256
"""``model="auto"`` simulates sweeps of at least this many points with the quasi-static model."""
CHECK_TOLERANCE = 1e-6
"""Largest max |alpha_full - alpha_quasistatic| (rad) at the checked points that keeps the
quasi-static model: 1 % of the smallest marker / force-plate angle noise (>= 1e-4 rad)."""
CHECK_POINTS = 4
POINT_AXIS = "points"
"""Name of the 1-D device-mesh axis the points are sharded over."""

EQUILIBRIUM_TOLERANCE = 1e-8
"""Largest static acceleration (rad/s^2, m/s^2) accepted at a found equilibrium."""

FLAGS = {"ok": "solve and equilibrium succeeded and every value is finite",
         "solve_ok": "diffrax reported success and the states are finite",
         "linear_ok": "the equilibrium solve converged (static accelerations < 1e-8) and A is finite",
         "stable": "every eigenvalue of A has Re < -metrics.STABILITY_MARGIN"}


class SweepError(ValueError):
    """A sweep specification is invalid; raised before anything is compiled."""


class ModelCheckWarning(UserWarning):
    """An explicitly requested quasi-static sweep failed its full-model check."""


# ----------------------------------------------------------------------------- the grid


def _axis_values(name: str, values) -> np.ndarray:
    if isinstance(values, (str, bytes)) or not isinstance(values, (Sequence, np.ndarray)):
        raise SweepError(f"axis {name!r}: expected a sequence of values, got {values!r}")
    if len(values) == 0:
        raise SweepError(f"axis {name!r}: no values (an empty range)")
    if name == CONDITION_AXIS:
        unknown = [v for v in values if v not in CONDITIONS]
        if unknown:
            raise SweepError(f"axis 'condition': unknown condition(s) {unknown}; "
                             f"expected names from: {', '.join(CONDITIONS)}")
        array = np.asarray(list(values), dtype=object).astype(str)
    elif name == SEED_AXIS:
        array = np.asarray(values)
        if array.dtype.kind not in "iu" or np.any(array < 0) or np.any(array >= 2**32):
            raise SweepError(f"axis 'seed': expected integers in [0, 2**32), got {list(values)}")
        array = array.astype(np.int64)
    elif name in SCALE_AXES or name in PARAMETER_NAMES:
        try:
            array = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise SweepError(f"axis {name!r}: expected numbers, got {list(values)!r}") from None
        if array.ndim != 1 or not np.all(np.isfinite(array)):
            raise SweepError(f"axis {name!r}: expected finite numbers, got {list(values)!r}")
        if name in SCALE_AXES and np.any(array < 0):
            raise SweepError(f"axis {name!r}: scales must not be negative, got {list(values)!r}")
    else:
        raise SweepError(f"unknown sweep axis {name!r}; expected 'stiffness_scale', 'damping_scale', "
                         f"'condition', 'seed' or a parameter name ({', '.join(PARAMETER_NAMES)})")
    if len(np.unique(array)) != len(array):
        raise SweepError(f"axis {name!r}: repeated values in {list(values)!r}")
    return array


def linspace_axis(text: str, name: str = "range") -> np.ndarray:
    """Parse ``"START:STOP:N"`` (N >= 1 points, START <= STOP; N = 1 needs START == STOP)."""
    parts = text.split(":")
    if len(parts) != 3:
        raise SweepError(f"{name}: {text!r} is not START:STOP:N")
    try:
        start, stop = float(parts[0]), float(parts[1])
        n = int(parts[2])
    except ValueError:
        raise SweepError(f"{name}: {text!r} is not START:STOP:N with numbers START, STOP and an integer N") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise SweepError(f"{name}: {text!r} has a non-finite bound")
    if n < 1:
        raise SweepError(f"{name}: {text!r} asks for N = {n} points; expected N >= 1")
    if stop < start:
        raise SweepError(f"{name}: {text!r} is reversed (STOP < START)")
    if n > 1 and stop == start:
        raise SweepError(f"{name}: {text!r} is an empty range (START == STOP) with N = {n} > 1")
    if n == 1 and stop != start:
        raise SweepError(f"{name}: {text!r} has N = 1 but START != STOP; give START:START:1")
    return np.linspace(start, stop, n)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The validated grid flattened to per-point numbers (host numpy arrays, row-major order)."""

    axes: dict
    names: tuple
    values: np.ndarray        # (points, len(names)) parameter values, SI
    stiffness: np.ndarray     # (points,)
    damping: np.ndarray       # (points,)
    seeds: np.ndarray         # (points,)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))


def _plan(axes: Mapping[str, Sequence], base: Params, seed: int) -> _Plan:
    if not isinstance(axes, Mapping) or not axes:
        raise SweepError("a sweep needs at least one axis, e.g. {'stiffness_scale': [0.25, 0.5]}")
    axes = {name: _axis_values(name, values) for name, values in axes.items()}
    index = np.meshgrid(*(np.arange(len(v)) for v in axes.values()), indexing="ij")
    flat = {name: values[i.ravel()] for (name, values), i in zip(axes.items(), index)}
    n = index[0].size
    stiffness = flat.get("stiffness_scale", np.ones(n))
    damping = flat.get("damping_scale", np.ones(n))
    if CONDITION_AXIS in flat:
        stiffness = stiffness * np.array([CONDITIONS[c].stiffness_scale for c in flat[CONDITION_AXIS]])
        damping = damping * np.array([CONDITIONS[c].damping_scale for c in flat[CONDITION_AXIS]])
    names = tuple(name for name in axes if name in PARAMETER_NAMES)
    values = np.stack([flat[name] for name in names], axis=1) if names else np.zeros((n, 0))
    seeds = flat[SEED_AXIS] if SEED_AXIS in flat else np.full(n, seed, dtype=np.int64)
    _validate_points(base, names, values)
    return _Plan(axes, names, values, stiffness, damping, seeds)


def validate_axes(axes: Mapping[str, Sequence], base: Params | None = None) -> int:
    """Check a grid as :func:`sweep` does (names, values, every point's geometry); return its size."""
    return _plan(axes, thesis_parameters() if base is None else base, 0).size


def _validate_points(base: Params, names: tuple[str, ...], values: np.ndarray,
                     angle_range=(-0.5, 0.5)) -> None:
    """``params.validate`` for every point, vectorised: signs per value, unit lengths per point."""
    for j, name in enumerate(names):
        stem, _ = _split(name)
        column = values[:, j]
        if stem in ("m", "h", "I_zz", "g", "d", "r", "m_a") and np.any(column <= 0):
            raise ParameterError(f"sweep axis {name!r}: value {float(column[column <= 0][0])!r} must be positive")
        if stem not in ("alpha", "rest_angle") and np.any(column < 0):
            raise ParameterError(f"sweep axis {name!r}: value {float(column[column < 0][0])!r} must not be negative")
    geometry = {stem: np.broadcast_to(np.asarray(getattr(base.geometry, stem)), (len(values), 4)).copy()
                for stem in ("d", "r", "alpha", "rest_angle")}
    for j, name in enumerate(names):
        stem, unit = _split(name)
        if stem in geometry:
            geometry[stem][:, unit] = values[:, j]
    d, r = geometry["d"], geometry["r"]
    angles = np.concatenate([np.broadcast_to(np.linspace(*angle_range, 201)[:, None, None], (201,) + d.shape),
                             geometry["rest_angle"][None]], axis=0)
    squared = d**2 + r**2 - 2 * d * r * np.cos(angles + ANGLE_SIGN * geometry["alpha"])
    bad = ~np.all(squared > 1e-12, axis=0)
    if np.any(bad):
        point, unit = np.argwhere(bad)[0]
        swept = {n: float(v) for n, v in zip(names, values[point])}
        raise ParameterError(
            f"sweep point {swept}: unit {UNITS[unit]} (d={float(d[point, unit])!r} m, r={float(r[point, unit])!r} m, "
            f"alpha={float(geometry['alpha'][point, unit])!r} rad) has no real positive length for sway angles "
            f"in {angle_range} rad")


# ------------------------------------------------------------------------- the point function


def point_parameters(base: Params, names: tuple[str, ...], values: Float[Array, "points k"],
                     stiffness: Float[Array, "points"], damping: Float[Array, "points"]) -> Params:
    """A batch of ``Params`` (leading axis = points): names set to ``values``, then scaled."""

    def one(v, s, c):
        p = base
        for j, name in enumerate(names):
            p = set_parameter(p, name, v[j])
        return p.scaled(s, c)

    return jax.vmap(one)(values, stiffness, damping)


def point_torques(kind: str, seeds, duration: float, *, noise_std: float, noise_cutoff_hz: float):
    """A batch of torque inputs, one per point, from ``jax.random.PRNGKey(seed)``."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, dtype=jnp.uint32))
    if kind == "thesis":
        return jax.vmap(lambda k: thesis_perturbation(k, duration))(keys)
    if kind == "noise":
        return jax.vmap(lambda k: band_limited_noise(k, duration, std=noise_std, cutoff_hz=noise_cutoff_hz,
                                                     sample_rate=max(20.0, 10 * noise_cutoff_hz)))(keys)
    return jax.vmap(lambda k: ZeroTorque())(keys)


def simulate_point(params: Params, torque, alpha0, ts: Float[Array, "n"], *, friction: bool,
                   settings: SolverSettings, model: str = "full"):
    """The :class:`~stance_jax.simulate.Solution` of one point from rest at ``alpha0`` (tendon
    balance), by the full model or by :func:`stance_jax.model.quasistatic.solve`."""
    if model == "quasistatic":
        return qs.solve(params, alpha0, ts, torque, friction=friction, settings=settings)
    return solve(params, dyn.initial_state(alpha0, params), ts, torque, friction=friction, settings=settings)


def evaluate_point(params: Params, torque, alpha0, ts: Float[Array, "n"], *, friction: bool,
                   settings: SolverSettings, model: str = "full"):
    """Equilibrium, state space, solve and trajectory metrics of one point (pure; vmapped by sweeps).

    ``model`` simulates the trajectory; the equilibrium and state space are the full model's.
    """
    z_eq = equilibrium(params, throw=False)  # NaN where Levenberg-Marquardt did not converge
    ss = state_space(params, z_eq, friction=friction)
    residual = static_residual(z_eq[:9], (params, jnp.asarray(0.0)))
    linear_ok = (jnp.max(jnp.abs(residual)) < EQUILIBRIUM_TOLERANCE) & jnp.all(jnp.isfinite(ss.A))
    solution = simulate_point(params, torque, alpha0, ts, friction=friction, settings=settings, model=model)
    out = mx.trajectory_metrics(solution, z_eq[0])
    out.update(solve_ok=solution.ok, linear_ok=linear_ok, num_steps=solution.num_steps,
               A=ss.A, B=ss.B, z_eq=z_eq)
    return out


_point_parameters = eqx.filter_jit(point_parameters)
_point_torques = eqx.filter_jit(point_torques)


@eqx.filter_jit
def _evaluate_local(params, torques, alpha0, ts, friction, settings, model):
    return jax.vmap(lambda p, u: evaluate_point(p, u, alpha0, ts, friction=friction, settings=settings,
                                                model=model))(params, torques)


def _evaluate_chunk(params, torques, alpha0, ts, friction, settings, model):
    """Evaluate a chunk sharded over the mesh ``"points"`` axis, one local program per device.

    Each addressable shard is ``vmap``-ed by the same jitted program on its own device; the
    calls are dispatched asynchronously, so the devices run concurrently, and the outputs are
    reassembled into arrays with the inputs' ``NamedSharding``.  Unlike one SPMD-partitioned
    ``jit`` (whose adaptive solver took different steps, 995 against 1006, and so differed at
    the solver tolerance) this gives a device the program of a one-device run with the same
    per-device batch: the numbers do not depend on the device count.
    """
    leaves = jax.tree.leaves((params, torques))
    sharding = leaves[0].sharding
    devices = [shard.device for shard in leaves[0].addressable_shards]

    def local(tree, device):
        return jax.tree.map(lambda x: next(s.data for s in x.addressable_shards if s.device == device), tree)

    outputs = [_evaluate_local(local(params, d), local(torques, d), jax.device_put(alpha0, d),
                               jax.device_put(ts, d), friction, settings, model) for d in devices]
    n = leaves[0].shape[0]
    return jax.tree.map(lambda *xs: jax.make_array_from_single_device_arrays(
        (n,) + xs[0].shape[1:], sharding, list(xs)), *outputs)


@jax.jit
def _linear_chunk(A, B, z_eq, linear_ok):
    def one(a, b, z, good):
        ss = StateSpace(A=jnp.where(good, a, -jnp.eye(a.shape[0])), B=b,
                        C=jnp.zeros((1, a.shape[0])).at[0, 0].set(1.0), D=jnp.zeros((1, 1)), z_eq=z)
        values = mx.linear_metrics(ss)
        return {k: jnp.where(good, v, jnp.nan if k != "stable" else False) for k, v in values.items()}
    return jax.vmap(one)(A, B, z_eq, linear_ok)


# -------------------------------------------------------------------------------- sweeping


def _mesh(devices) -> NamedSharding:
    devices = list(jax.local_devices() if devices is None else devices)
    return NamedSharding(Mesh(np.asarray(devices), (POINT_AXIS,)), PartitionSpec(POINT_AXIS))


def _spec(plan: _Plan, options: dict) -> dict:
    axes = {name: values.tolist() for name, values in plan.axes.items()}
    return {"axes": axes, **options}


def _digest(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def _write_atomic(path: pathlib.Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def sweep(axes: Mapping[str, Sequence], *, base: Params | None = None, duration: float = 20.0,
          alpha0: float = 0.01, sample_rate: float = 100.0, perturbation: str = "none", seed: int = 0,
          noise_std: float = 0.01, noise_cutoff_hz: float = 1.0, friction: bool = False,
          model: str = "auto", settings: SolverSettings | None = None, chunk_size: int = 64, devices=None,
          path: str | os.PathLike | None = None, overwrite: bool = False, progress: bool = True,
          process_index: int | None = None, process_count: int | None = None,
          max_chunks: int | None = None) -> xr.Dataset | None:
    """Simulate and linearise every point of the grid ``axes``; return an ``xarray.Dataset``.

    Dimensions are the axis names (coordinates: the swept values) plus ``unit`` for
    ``peak_unit_torque_Nm``; variables are the metrics of :mod:`stance_jax.metrics` and the flags
    ``ok``, ``solve_ok``, ``linear_ok``, ``stable`` and ``num_steps``; ``attrs["metadata"]``
    holds the sweep specification as JSON.  ``perturbation`` is ``"none"``, ``"thesis"``
    (:func:`~stance_jax.model.perturbation.thesis_perturbation`) or ``"noise"``
    (:func:`~stance_jax.model.perturbation.band_limited_noise` with ``noise_std`` N m and
    ``noise_cutoff_hz``), keyed per point by ``seed`` or the ``"seed"`` axis.

    ``model`` simulates the trajectories: ``"full"`` (3.15), ``"quasistatic"``
    (:mod:`stance_jax.model.quasistatic`) or ``"auto"`` (quasi-static from :data:`QUASISTATIC_MIN_POINTS`
    points on).  A quasi-static sweep is first checked: up to :data:`CHECK_POINTS` points (first,
    last, smallest and largest damping and stiffness scale, then parameter values) are simulated
    by both models; above :data:`CHECK_TOLERANCE` ``"auto"`` falls back to the full model and an
    explicit ``"quasistatic"`` warns (:class:`ModelCheckWarning`).  The model and the check are in
    ``attrs["model"]``, ``attrs["model_check_max_abs_diff_rad"]`` and ``metadata(ds)["model_check"]``.
    ``settings`` default to ``SolverSettings()`` (full) or ``quasistatic.DEFAULT_SETTINGS``.

    Chunks of ``chunk_size`` points (rounded up to a multiple of the device count) are sharded
    over ``devices`` (default: every local device).  With ``path`` (``.nc`` or ``.csv``) the
    result is also saved there, chunks are checkpointed in ``<path>.partial/`` and a rerun
    resumes; an existing ``path`` is refused unless ``overwrite``.  ``process_index`` /
    ``process_count`` (default ``jax.process_index()`` / ``jax.process_count()``) split the
    chunks between hosts; a host returns ``None`` while other hosts' chunks are missing.
    ``max_chunks`` stops after evaluating that many chunks (returns ``None`` if unfinished).

    Raises :class:`SweepError` / ``ParameterError`` for bad input before anything is compiled.
    """
    base = thesis_parameters() if base is None else base
    if perturbation not in PERTURBATIONS:
        raise SweepError(f"perturbation {perturbation!r}; expected one of {', '.join(PERTURBATIONS)}")
    if model not in MODELS:
        raise SweepError(f"model {model!r}; expected one of {', '.join(MODELS)}")
    for name, value in (("duration", duration), ("sample_rate", sample_rate)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise SweepError(f"{name} = {value!r}; expected a positive finite number")
    if not math.isfinite(float(alpha0)):
        raise SweepError(f"alpha0 = {alpha0!r} rad; expected a finite number")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise SweepError(f"chunk_size = {chunk_size!r}; expected an integer >= 1")
    if not (isinstance(seed, (int, np.integer)) and 0 <= seed < 2**32):
        raise SweepError(f"seed = {seed!r}; expected an integer in [0, 2**32)")
    if perturbation == "noise":
        band_limited_noise(jax.random.PRNGKey(0), duration, std=noise_std, cutoff_hz=noise_cutoff_hz,
                           sample_rate=max(20.0, 10 * noise_cutoff_hz))  # validates the noise options
    plan = _plan(axes, base, int(seed))
    process_index = jax.process_index() if process_index is None else process_index
    process_count = jax.process_count() if process_count is None else process_count
    path = None if path is None else pathlib.Path(path)
    if path is not None:
        if path.suffix not in (".nc", ".csv"):
            raise SweepError(f"output {path}: expected a .nc (NetCDF) or .csv file name")
        if path.exists() and not overwrite:
            raise SweepError(f"output {path} exists; pass overwrite=True (--overwrite) to replace it")
    elif process_count > 1:
        raise SweepError("a sweep over several processes needs `path` on a shared file system")

    ts = sample_times(duration, sample_rate)
    torques_of = functools.partial(_point_torques, perturbation, duration=duration, noise_std=noise_std,
                                   noise_cutoff_hz=noise_cutoff_hz)
    check = _choose_model(model, plan, base, torques_of, alpha0, ts, friction, settings)
    used = check["used"]
    settings = _DEFAULT_SETTINGS[used] if settings is None else settings
    sharding = _mesh(devices)
    n_devices = sharding.mesh.size
    chunk = min(chunk_size, plan.size)
    chunk = n_devices * math.ceil(chunk / n_devices)
    n_chunks = math.ceil(plan.size / chunk)
    options = {"duration_s": float(duration), "alpha0_rad": float(alpha0), "sample_rate_hz": float(sample_rate),
               "perturbation": perturbation, "seed": int(seed), "friction": bool(friction),
               "noise_std_Nm": float(noise_std), "noise_cutoff_hz": float(noise_cutoff_hz),
               "model": used, "solver": settings.describe() | {"max_steps": settings.max_steps},
               "base_parameters": base.to_dict(), "chunk_points": chunk}
    spec = _spec(plan, options)
    partial = None if path is None else path.with_name(path.name + ".partial")
    if partial is not None and overwrite and partial.exists() and not _same_sweep(partial, spec):
        shutil.rmtree(partial)                  # asked to replace: stale chunks of another sweep go too
    done = _open_partial(partial, spec) if partial is not None else {}

    results: dict[str, np.ndarray] = {}
    todo = [i for i in range(n_chunks) if i % process_count == process_index and i not in done]
    bar = tqdm(total=plan.size, disable=not progress, unit="pt", desc="sweep", file=sys.stderr)
    bar.update(sum(min(chunk, plan.size - i * chunk) for i in done))
    try:
        for count, i in enumerate(todo):
            if max_chunks is not None and count >= max_chunks:
                break
            start, stop = i * chunk, min((i + 1) * chunk, plan.size)
            done[i] = _run_chunk(plan, base, start, stop, chunk, sharding, ts, alpha0, torques_of, friction,
                                 settings, used)
            if partial is not None:
                _write_atomic(partial / f"chunk_{i:06d}.npz", lambda p, r=done[i]: _savez(p, r))
            bar.update(stop - start)
    finally:
        bar.close()
    if partial is not None:
        done.update(_open_partial(partial, spec))
    if len(done) < n_chunks:
        return None
    for name in done[0]:
        results[name] = np.concatenate([done[i][name] for i in range(n_chunks)], axis=0)
    dataset = _dataset(plan, results, spec | {"model_check": check})
    dataset.attrs["devices"] = n_devices
    dataset.attrs["model"] = used
    if check["max_abs_diff_rad"] is not None:
        dataset.attrs["model_check_max_abs_diff_rad"] = check["max_abs_diff_rad"]
    if path is not None:
        save(dataset, path, overwrite=overwrite)
        shutil.rmtree(partial, ignore_errors=True)
    return dataset


_DEFAULT_SETTINGS = {"full": SolverSettings(), "quasistatic": qs.DEFAULT_SETTINGS}


def check_points(plan: _Plan, count: int = CHECK_POINTS) -> list[int]:
    """Flat indices of the points a quasi-static sweep is checked at: the first and last point, then
    those with the smallest and largest damping scale, stiffness scale and swept parameter values."""
    picks = [0, plan.size - 1]
    for column in (plan.damping, plan.stiffness, *plan.values.T):
        picks += [int(np.argmin(column)), int(np.argmax(column))]
    return list(dict.fromkeys(picks))[:count]


@eqx.filter_jit
def _model_differences(params, torques, alpha0, ts, friction, full_settings, qs_settings):
    """max |alpha_full - alpha_quasistatic| per point (NaN where either solve failed)."""
    def one(p, u):
        full = simulate_point(p, u, alpha0, ts, friction=friction, settings=full_settings)
        reduced = simulate_point(p, u, alpha0, ts, friction=friction, settings=qs_settings, model="quasistatic")
        return jnp.where(full.ok & reduced.ok, jnp.max(jnp.abs(full.alpha - reduced.alpha)), jnp.nan)
    return jax.vmap(one)(params, torques)


def _choose_model(model, plan, base, torques_of, alpha0, ts, friction, settings) -> dict:
    """Which model simulates the sweep, and the full-model check behind a quasi-static choice."""
    record = {"requested": model, "used": "full", "points": [], "max_abs_diff_rad": None,
              "tolerance_rad": CHECK_TOLERANCE}
    if model == "full" or (model == "auto" and plan.size < QUASISTATIC_MIN_POINTS):
        reason = "full model requested" if model == "full" else (
            f"{plan.size} points < {QUASISTATIC_MIN_POINTS}: full model")
        return record | {"reason": reason}
    index = np.asarray(check_points(plan))
    diffs = np.asarray(_model_differences(_plan_parameters(plan, base, index), torques_of(plan.seeds[index]),
                                          jnp.asarray(alpha0, dtype=jnp.float64), ts, friction,
                                          _DEFAULT_SETTINGS["full"],
                                          _DEFAULT_SETTINGS["quasistatic"] if settings is None else settings))
    worst = float(np.max(diffs)) if np.all(np.isfinite(diffs)) else math.inf
    labels = [{name: _plain(values[np.unravel_index(i, plan.shape)[k]]) for k, (name, values) in
               enumerate(plan.axes.items())} | {"max_abs_diff_rad": _plain(d)} for i, d in zip(index, diffs)]
    within = worst <= CHECK_TOLERANCE
    reason = (f"checked {len(index)} point(s) against the full model: max |alpha_full - alpha_quasistatic| = "
              f"{worst:.3g} rad {'<=' if within else '>'} {CHECK_TOLERANCE:g} rad")
    record |= {"points": labels, "max_abs_diff_rad": worst}
    if within:
        return record | {"used": "quasistatic", "reason": reason}
    if model == "auto":
        return record | {"reason": reason + "; falling back to the full model"}
    reason += "; quasi-static model requested, kept"
    warnings.warn(f"quasi-static sweep: {reason}", ModelCheckWarning, stacklevel=3)
    return record | {"used": "quasistatic", "reason": reason}


def _plain(value):
    """A JSON-ready Python scalar (NaN and inf as strings)."""
    value = value.item() if isinstance(value, np.generic) else value
    return value if not isinstance(value, float) or math.isfinite(value) else str(value)


def _savez(path: pathlib.Path, arrays: dict[str, np.ndarray]) -> None:
    with path.open("wb") as file:
        np.savez(file, **arrays)


def _same_sweep(partial: pathlib.Path, spec: dict) -> bool:
    manifest = partial / "sweep.json"
    return manifest.exists() and json.loads(manifest.read_text()).get("digest") == _digest(spec)


def _open_partial(partial: pathlib.Path, spec: dict) -> dict[int, dict[str, np.ndarray]]:
    """Finished chunks of an earlier run of the same sweep; a different sweep there is an error."""
    digest = _digest(spec)
    manifest = partial / "sweep.json"
    if manifest.exists():
        if not _same_sweep(partial, spec):
            raise SweepError(f"{partial} holds chunks of a different sweep; delete it, use another output "
                             f"name or pass overwrite=True (--overwrite)")
    else:
        partial.mkdir(parents=True, exist_ok=True)
        _write_atomic(manifest, lambda p: p.write_text(json.dumps({"digest": digest, "spec": spec})))
    done = {}
    for file in sorted(partial.glob("chunk_*.npz")):
        with np.load(file) as data:
            done[int(file.stem.split("_")[1])] = {k: data[k] for k in data.files}
    return done


def _plan_parameters(plan: _Plan, base: Params, index: np.ndarray) -> Params:
    return _point_parameters(base, plan.names, jnp.asarray(plan.values[index]), jnp.asarray(plan.stiffness[index]),
                             jnp.asarray(plan.damping[index]))


def _run_chunk(plan, base, start, stop, chunk, sharding, ts, alpha0, torques_of, friction, settings,
               model) -> dict[str, np.ndarray]:
    index = np.minimum(np.arange(start, start + chunk), stop - 1)  # pad with the last point
    params, torques = jax.device_put((_plan_parameters(plan, base, index), torques_of(plan.seeds[index])), sharding)
    out = _evaluate_chunk(params, torques, jnp.asarray(alpha0, dtype=jnp.float64), ts, friction, settings, model)
    cpu = jax.devices("cpu")[0]
    linear_out = _linear_chunk(*jax.device_put((out.pop("A"), out.pop("B"), out.pop("z_eq"), out["linear_ok"]), cpu))
    out.update(linear_out)
    out = {k: np.asarray(v)[: stop - start] for k, v in out.items()}
    out["ok"] = out["solve_ok"] & out["linear_ok"]
    return out


def _dataset(plan: _Plan, results: dict[str, np.ndarray], spec: dict) -> xr.Dataset:
    dims = tuple(plan.axes)
    shape = plan.shape
    ok = results["ok"]
    data = {}
    descriptions = mx.TRAJECTORY_METRICS | mx.LINEAR_METRICS | mx.UNIT_METRICS | FLAGS
    for name, values in results.items():
        if name in mx.UNIT_METRICS:
            data[name] = (dims + ("unit",), np.where(ok[:, None], values, np.nan).reshape(shape + (4,)))
        elif values.dtype == bool or name == "num_steps":
            data[name] = (dims, values.reshape(shape))
        else:
            data[name] = (dims, np.where(ok, values, np.nan).reshape(shape))
        data[name] += ({"description": descriptions.get(name, "solver steps")},)
    coords = {name: values for name, values in plan.axes.items()} | {"unit": list(UNITS)}
    failed = int(np.sum(~ok))
    return xr.Dataset(data, coords=coords, attrs={
        "metadata": json.dumps(spec), "failed_points": failed, "points": plan.size,
        "stance_jax_version": __version__})


# --------------------------------------------------------------------------- save and load


def metadata(dataset: xr.Dataset) -> dict:
    """The sweep specification stored in ``dataset.attrs["metadata"]``."""
    return json.loads(dataset.attrs["metadata"])


def to_table(dataset: xr.Dataset):
    """A tidy ``pandas.DataFrame``: one row per point, the swept values then every variable."""
    frame = dataset.drop_dims("unit").to_dataframe()
    for name in (v for v in dataset.data_vars if "unit" in dataset[v].dims):
        for unit in dataset.unit.values:
            frame[f"{name.removesuffix('_Nm')}_{unit}_Nm"] = dataset[name].sel(unit=unit).to_dataframe()[name]
    return frame.reset_index()


def save(dataset: xr.Dataset, path: str | os.PathLike, *, overwrite: bool = False) -> None:
    """Write a sweep as NetCDF (``.nc``, h5netcdf) or as CSV plus ``<path>.json`` metadata; atomic."""
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    if path.suffix == ".nc":
        _write_atomic(path, lambda p: dataset.to_netcdf(p, engine="h5netcdf"))
    elif path.suffix == ".csv":
        sidecar = {"attrs": dict(dataset.attrs),
                   "dims": [d for d in dataset.dims if d != "unit"],
                   "coords": {d: dataset[d].values.tolist() for d in dataset.dims if d != "unit"},
                   "variables": {v: {"dims": list(dataset[v].dims), "dtype": str(dataset[v].dtype),
                                     **dataset[v].attrs} for v in dataset.data_vars}}
        _write_atomic(path.with_name(path.name + ".json"), lambda p: p.write_text(json.dumps(sidecar, indent=1)))
        _write_atomic(path, lambda p: to_table(dataset).to_csv(p, index=False, float_format="%.17g"))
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
        raise SweepError(f"{path}: {len(frame)} rows; its metadata describes {int(np.prod(shape))} points")
    data = {}
    for name, info in sidecar["variables"].items():
        attrs = {k: v for k, v in info.items() if k not in ("dims", "dtype")}
        if "unit" in info["dims"]:
            columns = [f"{name.removesuffix('_Nm')}_{u}_Nm" for u in UNITS]
            values = frame[columns].to_numpy().reshape(shape + (len(UNITS),))
        else:
            values = frame[name].to_numpy().astype(info["dtype"]).reshape(shape)
        data[name] = (tuple(info["dims"]), values, attrs)
    return xr.Dataset(data, coords={d: coords[d] for d in dims} | {"unit": list(UNITS)}, attrs=sidecar["attrs"])


def points(dataset: xr.Dataset) -> list[dict]:
    """One ``{axis: value, metric: value}`` dict per point (JSON-ready; NaN becomes None)."""
    records = to_table(dataset).to_dict(orient="records")

    def clean(v):
        if isinstance(v, (np.floating, float)):
            return None if not math.isfinite(v) else float(v)
        if isinstance(v, (np.bool_, bool)):
            return bool(v)
        if isinstance(v, np.integer):
            return int(v)
        return v

    return [{k: clean(v) for k, v in r.items()} for r in records]


__all__ = ["CHECK_TOLERANCE", "MODELS", "QUASISTATIC_MIN_POINTS", "ModelCheckWarning", "SweepError", "check_points",
           "simulate_point", "validate_axes", "linspace_axis", "load", "metadata", "point_parameters", "point_torques", "points",
           "save", "sweep", "to_table", "evaluate_point"]
