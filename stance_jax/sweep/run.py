"""Running a sweep: the option checks, the start, and the loop over chunks.

The points are evaluated chunk by chunk, sharded over the local devices, by
:mod:`~stance_jax.sweep.evaluate`.  The trajectory metrics come from the model given as a value —
:class:`~stance_jax.model.FullModel` (3.15), :class:`~stance_jax.model.QuasiStaticModel`, or
:class:`~stance_jax.model.Auto` (:mod:`~stance_jax.sweep.model_choice`); the linearisation always
uses the full model.  The chunks are checkpointed, resumed, gathered and saved by
:mod:`~stance_jax.sweep.store`.
"""

from __future__ import annotations

import functools
import math
import os
import shutil
import typing
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from .. import processes
from ..model import Auto, FullModel, QuasiStaticModel
from ..model.control import DelayedPD, Passive
from ..model.falls import DEFAULT_FALLS, AbstractFallCriterion, check_standing
from ..model.params import Params, thesis_parameters
from ..model.perturbation import AbstractPerturbation, NoisePerturbation
from ..progress import progress_bar
from ..simulate import check_sampling, sample_times
from ..solver import AbstractIntegrator
from ..stimulus.kinds import AbstractStimulus
from . import evaluate, model_choice, store
from .grid import GEOMETRY_BLOCK, Plan, SweepError, check_controller

# -------------------------------------------------------------------------------- the start


@eqx.filter_jit
def _start_margins(falls, alpha0, params):
    return jax.vmap(lambda p: falls.margin(alpha0, p))(params)


def check_start(plan: Plan, base: Params, alpha0: float, falls) -> None:
    """:class:`SweepError` if ``alpha0`` starts a point of ``plan`` already fallen by ``falls``
    (:func:`~stance_jax.model.falls.check_standing`): for the base parameters, or where parameters
    are swept for each distinct row of them (their fall margin, and a lean within pi/2: upside
    down the margin sees ``sin(alpha0)``), naming the first such point in grid order."""
    if falls is None:
        return
    if not plan.names:
        try:
            check_standing(falls, float(alpha0), base)
        except ValueError as error:
            raise SweepError(str(error)) from None
        return
    first = np.sort(np.unique(plan.values, axis=0, return_index=True)[1])
    start = jnp.asarray(alpha0, dtype=jnp.float64)
    for k in range(0, len(first), GEOMETRY_BLOCK):
        index = first[k : k + GEOMETRY_BLOCK]
        margins = np.asarray(_start_margins(falls, start, plan.parameters(base, index)))
        fallen = ~(margins > 0) | (not abs(float(alpha0)) < math.pi / 2)
        if fallen.any():
            point = int(index[np.argmax(fallen)])
            params = jax.tree.map(lambda x: x[0], plan.parameters(base, np.asarray([point])))
            try:
                check_standing(falls, float(alpha0), params)
                message = f"alpha0 = {alpha0!r} rad starts the body fallen ({falls!r})"
            except ValueError as error:
                message = str(error)
            raise SweepError(f"sweep point {plan.label(point)}: {message}")


# -------------------------------------------------------------------------------- sweeping


def _check_options(
    model,
    perturbation,
    settings,
    falls,
    duration,
    sample_rate,
    alpha0,
    chunk_size,
    seed,
    controller=Passive(),
    stimulus=None,
) -> None:
    """Refuse wrong types and values with :class:`SweepError`, before anything is compiled."""
    if not isinstance(model, (Auto, FullModel, QuasiStaticModel)):
        raise SweepError(
            f"model {model!r}; expected Auto(), FullModel() or QuasiStaticModel() "
            f"(stance_jax.model)"
        )
    if not isinstance(controller, (Passive, DelayedPD)):
        raise SweepError(
            f"controller {controller!r}; expected Passive() or DelayedPD(...) "
            "(stance_jax.model.control)"
        )
    if not (stimulus is None or isinstance(stimulus, AbstractStimulus)):
        raise SweepError(
            f"stimulus {stimulus!r}; expected None or ExternalTorque(...), SurfaceTilt(...) or "
            "VisualTilt(...) of a signal (stance_jax.stimulus)"
        )
    if not (perturbation is None or isinstance(perturbation, AbstractPerturbation)):
        raise SweepError(
            f"perturbation {perturbation!r}; expected None, ThesisPerturbation() or "
            f"NoisePerturbation(std=..., cutoff_hz=...) (stance_jax.model.perturbation)"
        )
    if not (settings is None or isinstance(settings, AbstractIntegrator)):
        raise SweepError(
            f"settings {settings!r}; expected None, a stance_jax.solver.SolverSettings "
            "or ExpAB2 (an AbstractIntegrator)"
        )
    if not (falls is None or isinstance(falls, AbstractFallCriterion)):
        raise SweepError(
            f"falls {falls!r}; expected None, BaseOfSupport(...) or AngleLimit(...) "
            f"(stance_jax.model.falls)"
        )
    if not math.isfinite(float(alpha0)):
        raise SweepError(f"alpha0 = {alpha0!r} rad; expected a finite number")
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise SweepError(f"chunk_size = {chunk_size!r}; expected an integer >= 1")
    try:
        check_sampling(
            duration, sample_rate, trajectories=chunk_size
        )  # a chunk's trajectories are held at once
    except ValueError as error:
        raise SweepError(str(error)) from None
    if not (isinstance(seed, (int, np.integer)) and 0 <= seed < 2**32):
        raise SweepError(f"seed = {seed!r}; expected an integer in [0, 2**32)")
    if perturbation is not None:
        try:
            perturbation.torque(
                jax.random.PRNGKey(0), float(duration)
            )  # checks its options against the duration
        except ValueError as error:
            raise SweepError(f"perturbation {perturbation!r}: {error}") from None


def _options(
    perturbation,
    model,
    settings,
    falls,
    base,
    duration,
    alpha0,
    sample_rate,
    seed,
    chunk,
    controller=Passive(),
    stimulus=None,
) -> dict:
    """The specification's options, as before perturbations and models were values: the noise
    options are recorded (at :class:`NoisePerturbation`'s defaults) for every perturbation; the
    controller and the stimulus only where given (a passive sweep's record is as before them)."""
    noise = NoisePerturbation().describe() | (
        {} if perturbation is None else perturbation.describe()
    )
    return {
        "duration_s": float(duration),
        "alpha0_rad": float(alpha0),
        "sample_rate_hz": float(sample_rate),
        "perturbation": "none" if perturbation is None else perturbation.name,
        "seed": int(seed),
        "friction": bool(model.friction),
        "noise_std_Nm": noise["noise_std_Nm"],
        "noise_cutoff_hz": noise["noise_cutoff_hz"],
        "model": model.name,
        "solver": settings.describe() | {"max_steps": settings.max_steps},
        "base_parameters": base.to_dict(),
        "chunk_points": chunk,
        "falls": None if falls is None else falls.describe(base),
    } | (
        ({} if isinstance(controller, Passive) else {"controller": controller.describe()})
        | ({} if stimulus is None else {"stimulus": stimulus.describe()})
    )


_point_torques = eqx.filter_jit(evaluate.point_torques)


@typing.no_type_check  # its options are checked by _check_options, whose SweepError names
# what was expected
@store.one_writer  # holds <path>.partial/'s lock while it runs
def sweep(
    axes: Mapping[str, Sequence | np.ndarray],
    *,
    base: Params | None = None,
    duration: float = 20.0,
    alpha0: float = 0.01,
    sample_rate: float = 100.0,
    perturbation: AbstractPerturbation | None = None,
    seed: int | np.integer = 0,
    model: Auto | FullModel | QuasiStaticModel = Auto(),
    settings: AbstractIntegrator | None = None,
    falls: AbstractFallCriterion | None = DEFAULT_FALLS,
    controller: Passive | DelayedPD = Passive(),
    stimulus: AbstractStimulus | None = None,
    chunk_size: int = 64,
    devices=None,
    path: str | os.PathLike | None = None,
    overwrite: bool = False,
    progress: bool = True,
    process_index: int | None = None,
    process_count: int | None = None,
    max_chunks: int | None = None,
) -> xr.Dataset | None:
    """Simulate and linearise every point of the grid ``axes``; return an ``xarray.Dataset``.

    Dimensions are the axis names (coordinates: the swept values) plus ``unit`` for
    ``peak_unit_torque_Nm``; variables are the metrics of
    :mod:`stance_jax.analysis.simulation_metrics` and the flags ``ok``, ``solve_ok``,
    ``linear_ok``, ``stable`` and ``num_steps``; ``attrs["metadata"]``
    holds the sweep specification as JSON.  ``perturbation`` is ``None`` (no input torque),
    :class:`~stance_jax.model.perturbation.ThesisPerturbation` or
    :class:`~stance_jax.model.perturbation.NoisePerturbation`, drawn per point from ``seed`` or
    the ``"seed"`` axis.

    ``model`` simulates the trajectories: ``FullModel()`` (3.15), ``QuasiStaticModel()`` or
    ``Auto(min_points, tolerance)`` (the default: quasi-static from ``min_points`` = 256 points on);
    ankle friction is the model's ``friction``.  A quasi-static sweep is first checked: up to
    :data:`CHECK_POINTS` points (:func:`check_points`) are simulated by both models; above the
    tolerance ``Auto`` falls back to the full model and an explicit ``QuasiStaticModel()`` warns
    (:class:`ModelCheckWarning`, tolerance of :data:`QUASISTATIC_CHECK`).  The model and the check
    are in ``attrs["model"]``, ``attrs["model_check_max_abs_diff_rad"]`` and
    ``metadata(ds)["model_check"]``.  ``settings`` default to the used model's ``default_settings``;
    :class:`~stance_jax.solver.ExpAB2` is the fast choice for large full-model sweeps (each point's
    ``num_steps`` says whether it kept the fixed step or was re-solved by the fallback).  ``falls``
    ends a point's solve at a fall (:mod:`stance_jax.model.falls`; default ``BaseOfSupport()``
    from each point's geometry, ``None``: never), recorded as ``metadata(ds)["falls"]``.

    ``controller`` closes the loop at every point (:class:`~stance_jax.model.control.DelayedPD`;
    its gains are swept by the ``control_*`` axes of :mod:`~stance_jax.sweep.grid`): the
    trajectory and the state space are the closed loop's (the Pade delay), ``stable`` is the
    exact delay's verdict (``unstable_roots``), and ``pade_stable`` the Pade loop's.  ``stimulus``
    (an :class:`~stance_jax.stimulus.ExternalTorque`, :class:`~stance_jax.stimulus.SurfaceTilt`
    or :class:`~stance_jax.stimulus.VisualTilt` of a signal) is applied at every point, on top of
    the perturbation; both are recorded in ``metadata(ds)``.

    Chunks of ``chunk_size`` points (rounded up to a multiple of the device count) are sharded
    over ``devices`` (default: every local device).  With ``path`` (``.nc`` or ``.csv``) the
    result is also saved there, chunks are checkpointed in ``<path>.partial/`` and a rerun
    resumes; an existing ``path`` is refused unless ``overwrite``.  Under ``jax.distributed``
    (``jax.process_count() > 1``) process *i* of *n* evaluates the chunks *k* with
    *k* mod *n* = *i*; the chunks are all-gathered (:mod:`stance_jax.processes`) and every process
    returns the same Dataset as one process would; process 0 writes ``path``.  Without it, explicit
    ``process_index`` / ``process_count`` split the chunks between independent jobs sharing
    ``<path>.partial/``; a job returns ``None`` while other jobs' chunks are missing.
    ``max_chunks`` stops after evaluating that many chunks (returns ``None`` if unfinished).

    Raises :class:`SweepError` / ``ParameterError`` for bad input, and
    :class:`~stance_jax.memory.MemoryLimitError` for a grid too large to hold, before anything is
    compiled.
    """
    base = thesis_parameters() if base is None else base
    _check_options(
        model,
        perturbation,
        settings,
        falls,
        duration,
        sample_rate,
        alpha0,
        chunk_size,
        seed,
        controller,
        stimulus,
    )
    duration, sample_rate = float(duration), float(sample_rate)
    plan = Plan.from_axes(axes, base, int(seed))
    check_controller(plan, controller)
    check_start(plan, base, alpha0, falls)
    distributed = jax.process_count() > 1
    if distributed and (process_index, process_count) not in ((None, None), processes.layout()):
        raise SweepError(
            f"process_index = {process_index!r}, process_count = {process_count!r}: under "
            f"jax.distributed they are JAX's ({jax.process_index()}, {jax.process_count()}); "
            "leave them out"
        )
    process_index = jax.process_index() if process_index is None else process_index
    process_count = jax.process_count() if process_count is None else process_count
    path = None if path is None else store.check_path(path, overwrite)
    if path is None and process_count > 1 and not distributed:
        raise SweepError(
            "a sweep split by process_index/process_count without jax.distributed needs `path` on "
            "a shared file system"
        )

    ts = sample_times(duration, sample_rate)
    torques_of = functools.partial(_point_torques, perturbation, duration=duration)
    used, check = model_choice.choose_model(
        model, plan, base, torques_of, alpha0, ts, settings, falls, controller, stimulus
    )
    settings = model_choice.default_settings(used, controller) if settings is None else settings
    sharding = evaluate.points_sharding(devices)
    n_devices = sharding.mesh.size
    chunk = min(chunk_size, plan.size)
    chunk = n_devices * math.ceil(chunk / n_devices)
    n_chunks = math.ceil(plan.size / chunk)
    options = _options(
        perturbation,
        used,
        settings,
        falls,
        base,
        duration,
        alpha0,
        sample_rate,
        seed,
        chunk,
        controller,
        stimulus,
    )
    spec = store.specification(plan, options)
    partial = None if path is None else store.partial_folder(path)
    if (
        partial is not None
        and overwrite
        and partial.exists()
        and not store.same_sweep(partial, spec)
    ):
        store.clear_partial(partial)  # asked to replace: stale chunks of another sweep go too
    if distributed:
        processes.check_same(store.digest(spec), "sweeps")
    done = store.open_partial(partial, spec) if partial is not None else {}

    mine = [i for i in range(n_chunks) if i % process_count == process_index]
    todo = [i for i in mine if i not in done]
    size = lambda i: min(chunk, plan.size - i * chunk)  # noqa: E731
    bar = progress_bar(
        sum(map(size, mine)),
        "sweep" if process_count == 1 else f"sweep (process {process_index})",
        "points",
        enabled=progress,
        initial=sum(size(i) for i in mine if i in done),
    )
    try:
        for count, i in enumerate(todo):
            if max_chunks is not None and count >= max_chunks:
                break
            start, stop = i * chunk, min((i + 1) * chunk, plan.size)
            done[i] = evaluate.run_chunk(
                plan,
                base,
                start,
                stop,
                chunk,
                sharding,
                ts,
                alpha0,
                torques_of,
                used,
                settings,
                falls,
                controller,
                stimulus,
            )
            if partial is not None:
                store.write_chunk(partial, i, done[i])
            bar.update(stop - start)
    finally:
        bar.close()
    if distributed:  # every process's own chunks, on every process
        done = {
            i: c
            for share in processes.allgather({i: done[i] for i in mine if i in done})
            for i, c in share.items()
        }
    elif partial is not None:
        done.update(store.open_partial(partial, spec))
    if len(done) < n_chunks:
        return None
    results = {
        name: np.concatenate([done[i][name] for i in range(n_chunks)], axis=0) for name in done[0]
    }
    dataset = store.dataset(plan, results, spec | {"model_check": check})
    dataset.attrs["devices"] = n_devices
    dataset.attrs["model"] = used.name
    if check["max_abs_diff_rad"] is not None:
        dataset.attrs["model_check_max_abs_diff_rad"] = check["max_abs_diff_rad"]
    if path is not None:
        if process_index == 0 or not distributed:
            store.save(dataset, path, overwrite=overwrite)
        if distributed:
            processes.barrier(
                "stance_jax.sweep: saved"
            )  # the checkpoints go only once the file is there
        shutil.rmtree(partial, ignore_errors=True)
    return dataset
