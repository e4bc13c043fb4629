"""``fit.fit``: the one entry point of the fits.

``fit(objective, free, solver)`` maximises the objective's likelihood over the free quantities
from each start, keeps the best restart of every recording, and reports its estimates with their
uncertainty (:mod:`fit.uncertainty`) as a :class:`~fit.result.FitResult`.  A sequence of
objectives of one kind fits many recordings: stackable ones (spontaneous sway) as one vmapped
optimisation (traces of unequal length padded with zero-weight samples), the others in turn.
"""

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .free import FitError
from .groups import ParameterSpace
from .objective import AbstractObjective
from .result import FitResult, Outcome, fit_result
from .solvers import RESULTS, Run, as_solver, linearise, optimise

RESTART_SPREAD = 0.3
"""Restarts perturb every log-scaled or bounded free quantity by this SD in ``u``."""


def fit(
    objective: AbstractObjective | Sequence[AbstractObjective],
    free: Sequence,
    solver=None,
    *,
    start: Mapping[str, float] | None = None,
    start_variants: Sequence[Mapping] = (),
    restarts: int = 1,
    seed: int = 0,
    max_steps: int | None = None,
    progress=None,
    throw: bool = False,
    label: str = "start",
    pad_to: int = 0,
):
    """Fit the free quantities ``free`` (:mod:`fit.free`) of ``objective`` with ``solver``.

    ``solver``: a solver of :mod:`fit.solvers`, an optimistix solver or an optax transformation
    (None: the objective's default).  ``start`` maps names to start values (others: the
    objective's defaults); ``restarts - 1`` further starts perturb it with PRNG ``seed``, and
    each of ``start_variants`` is one more start, ``start`` with those values replaced.
    ``progress(label, iterations, value)`` reports after every step, ``label`` (``"start"``)
    naming the start in those reports.  ``throw=True`` raises
    :class:`~fit.result.NotConvergedError` for a fit that did not converge.  A sequence of
    objectives gives a list of results; ``pad_to`` pads a stackable batch to that many samples
    (a share of a larger batch gets the numbers of the whole).
    """
    single = isinstance(objective, AbstractObjective)
    objectives = [objective] if single else list(objective)
    if not objectives:
        raise FitError("fit needs at least one objective")
    kinds = {type(o) for o in objectives}
    if len(kinds) > 1 or not isinstance(objectives[0], AbstractObjective):
        raise FitError(f"objectives of one kind expected, got {sorted(k.__name__ for k in kinds)}")
    first = objectives[0]
    space = ParameterSpace(first.free_quantities(list(free)))
    objectives = [o.bind(space) for o in objectives]
    solver = as_solver(first.default_solver() if solver is None else solver)
    max_steps = first.default_max_steps() if max_steps is None else int(max_steps)
    batches = [objectives] if first.stackable else [[o] for o in objectives]
    results = []
    for batch in batches:
        results.extend(
            _fit_batch(
                batch,
                space,
                solver,
                start or {},
                start_variants,
                restarts,
                seed,
                max_steps,
                progress,
                label,
                pad_to,
            )
        )
    if throw:
        for result in results:
            result.check()
    return results[0] if single else results


def _fit_batch(
    objectives, space, solver, start, variants, restarts, seed, max_steps, progress, label, pad_to
) -> list[FitResult]:
    """One optimisation of every restart of the batch ``objectives``, the best of each kept."""
    values = [o.start_values(start) for o in objectives]
    U0 = np.stack(
        [_starts(o, v, variants, restarts, seed) for o, v in zip(objectives, values)], axis=1
    )  # (starts, recordings, q)
    length = max([o.length() for o in objectives] + [pad_to])
    batch = _stack([o.optimised_form(length) for o in objectives])
    runs = [
        _stages(batch, solver, U0[k], max_steps, progress, f"{label} {k + 1}/{U0.shape[0]}")
        for k in range(U0.shape[0])
    ]
    final = batch.stages()[-1][0]
    lins = [linearise(final, jnp.asarray(run.u)) for run in runs]
    results = []
    for i, objective in enumerate(objectives):
        ok = [bool(lin.ok[i]) for lin in lins]
        scores = [
            float(lin.value[i]) if o and run.status[i] != RESULTS.nonfinite else np.inf
            for lin, run, o in zip(lins, runs, ok)
        ]
        best = int(np.argmin(scores))
        run, lin = runs[best], jax.tree.map(lambda x: x[i], lins[best])
        status = int(run.status[i]) if ok[best] else RESULTS.nonfinite
        u = np.asarray(run.u[i])
        report = objective.report(u, lin, value=scores[best], seed=seed)
        outcome = Outcome(scores, best, int(run.iterations[i]), status, run.history[i])
        result = fit_result(
            objective.name,
            objective.source,
            space,
            report.stats,
            outcome,
            report.goodness,
            report.curves,
            seed=seed,
            restarts=restarts,
            start=values[i],
            options={"method": solver.name} | report.options,
        )
        for key, value in report.extras.items():
            setattr(result, key, value)
        results.append(result)
    return results


def _stages(batch, solver, U, max_steps, progress, label) -> Run:
    """Optimise ``batch`` from ``U`` over its stages in turn (each but the last with the
    solver's tolerance loosened to 0.1 standard errors)."""
    stages = batch.stages()
    iterations, history, status = np.zeros(U.shape[0], int), [[] for _ in U], None
    for k, (stage, suffix) in enumerate(stages):
        method = solver if k == len(stages) - 1 else solver.loosened(0.1)
        run = optimise(stage, method, U, maxiter=max_steps, progress=progress, label=label + suffix)
        U, status = run.u, run.status
        iterations = iterations + run.iterations
        history = [h + m for h, m in zip(history, run.history)]
        if (status == RESULTS.nonfinite).all():
            break
    return Run(U, iterations, status, history)


def _starts(objective, values, variants, restarts, seed) -> np.ndarray:
    """The unconstrained starts (restarts + variants, q): ``values``, its perturbations (PRNG
    ``seed``) and the variants."""
    u0 = objective.internal_start(values)
    p = len(objective.space)
    rows = [u0]
    if restarts > 1:
        noise = np.asarray(jax.random.normal(jax.random.PRNGKey(seed), (restarts - 1, p)))
        scale = np.array(
            [
                RESTART_SPREAD if (q.positive or q.bounds is not None) else 0.0
                for q in objective.space.groups
            ]
        )
        perturbed = np.tile(u0, (restarts - 1, 1))
        perturbed[:, :p] += scale * noise
        rows.extend(perturbed)
    rows.extend(objective.internal_start(values | dict(v)) for v in variants)
    return np.stack(rows)


def _stack(objectives):
    """The objectives as one batch: a leading axis on every array."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *objectives)
