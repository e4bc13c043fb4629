"""Speed of stance_jax against scipy and CasADi/SUNDIALS, measured in one run.

    python benchmarks/run.py [--quick] [--json] [--cases sim,sweep,grad,fit,startup,memory,batchfit]

Every case runs JAX and its peers interleaved in the same process (round-robin repeats,
medians), so the ratios hold on a shared, noisy machine even where absolute times do not.
Every peer's trajectory is checked against the JAX one before it is timed.  The full run writes
``benchmarks/results.json`` and the generated section of ``docs/benchmarks.md``; ``--quick``
(shorter lists, fewer repeats) writes ``benchmarks/results_quick.json`` only.  The last line on
stdout is one JSON object with the headline ratios.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time
import traceback

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import diffrax as dfx  # noqa: E402
import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

import stance_jax  # noqa: E402


class _Missing:
    """Stands in for a peer's module that is not installed: the cases that use it fail (recorded
    in ``errors``, the other cases run; ``--cases bigsweep`` needs no peer)."""

    def __init__(self, error: ImportError):
        self.error = error

    def __getattr__(self, name):
        raise RuntimeError(f"{self.error} (the peers: pip install -r benchmarks/requirements.txt)")


try:
    import casadi  # noqa: E402

    import peers  # noqa: E402
except ImportError as error:
    casadi = peers = _Missing(error)

from batch_fit import case_batchfit  # noqa: E402,F401 (a case, called by name)
from multiprocess import case_bigsweep, case_multiprocess  # noqa: E402,F401 (cases, called by name)
from stance_jax.model import FullModel, QuasiStaticModel  # noqa: E402
from stance_jax.model.params import Tissue, thesis_parameters  # noqa: E402
from stance_jax.simulate import sample_times, solve  # noqa: E402
from stance_jax.solver import DEFAULT, ArrowSolve, ExpAB2, Rodas5, SolverSettings, solver_settings  # noqa: E402
from stance_jax.solver.exponential_adams import step_count  # noqa: E402

FULL, QUASISTATIC = FullModel(), QuasiStaticModel()

TARGET_ERRORS = (1e-5, 1e-8)
DEFAULT_KIND = f"jax-{DEFAULT.name}"
"""The row of the full model's default solver: the headline ratios are its."""
ALPHA0 = 0.01
EXPAB2_SAMPLES_PER_STEP = 5
"""ExpAB2's step in the sweep case, in 100-Hz sample intervals: 50 ms, its fastest step within
1e-5 rad over the
sweep's points (4.4e-6 rad, every point kept; at 80 ms 169 of 256 estimates exceed 1e-5 rad and
the fallback
re-solves them: `benchmarks/fixed_step_sweep.json`), as the other solvers run at their fastest
tolerance within
1e-5 rad."""


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def interleaved(tasks: dict, repeats: int, slow_after_s: float = 5.0) -> dict:
    """Median wall time of each task; every round runs every task once, in rotating order.

    Tasks whose first timing exceeds ``slow_after_s`` are not repeated.
    """
    names = list(tasks)
    times = {n: [] for n in names}
    for r in range(repeats):
        order = names[r % len(names) :] + names[: r % len(names)]
        for n in order:
            if times[n] and times[n][0] > slow_after_s:
                continue
            times[n].append(timed(tasks[n])[0])
    return {n: float(np.median(t)) for n, t in times.items()}


def block(x):
    return jax.block_until_ready(x)


# --------------------------------------------------------------------------------------------
# The model in each tool
# --------------------------------------------------------------------------------------------


def jax_alpha_function(method: str, rtol: float, ts):
    """Jitted ``params -> (alpha, steps, ok)``: ``stance_jax.simulate.solve`` with ``method``, or
    the variant ``"rodas5-filtered"`` of Rodas5 (Shampine's error filter; same diffeqsolve call as
    ``solve``)."""
    options = dict(rtol=rtol, atol=rtol * 1e-3, max_steps=400_000)
    if method == "rodas5-filtered":
        settings = SolverSettings(
            solver=Rodas5(linear_solve=ArrowSolve(), filter_error=True), **options
        )
    else:
        settings = solver_settings(method, **options)

    @jax.jit
    def run(params):
        sol = solve(FULL, params, FULL.initial_state(ALPHA0, params), ts, settings=settings)
        return sol.alpha, sol.num_steps, sol.ok

    return run


def expab2_alpha_function(samples_per_step: int, ts):
    """Jitted ``params -> (alpha, steps, ok)``: ``solve`` with ``ExpAB2`` (its fallback: the default
    ExpRK4)."""
    settings = ExpAB2(samples_per_step=samples_per_step)

    @jax.jit
    def run(params):
        sol = solve(FULL, params, FULL.initial_state(ALPHA0, params), ts, settings=settings)
        return sol.alpha, sol.num_steps, sol.ok

    return run


def qs_alpha_function(rtol: float, ts, method: str = "tsit5"):
    settings = solver_settings(method, rtol=rtol, atol=rtol * 1e-3, max_steps=400_000)

    @jax.jit
    def run(params):
        sol = solve(
            QUASISTATIC, params, QUASISTATIC.initial_state(ALPHA0, params), ts, settings=settings
        )
        return sol.alpha, sol.num_steps, sol.ok

    return run


def make_runner(kind: str, rtol: float, params, ts):
    """A zero-argument callable returning alpha (n,) as NumPy, and a label of the solver."""
    z0 = np.asarray(FULL.initial_state(ALPHA0, params))
    if kind.startswith("jax-qs"):
        f = qs_alpha_function(rtol, ts)
        block(f(params))
        return lambda: np.asarray(block(f(params))[0])
    if kind.startswith("jax-"):
        f = jax_alpha_function(kind[4:], rtol, ts)
        out = block(f(params))
        if not bool(out[2]):
            raise RuntimeError(f"{kind} at rtol {rtol} failed")
        return lambda: np.asarray(block(f(params))[0])
    if kind == "cvodes":
        F = peers.casadi_integrator(params, ts, rtol, rtol * 1e-3)
        pv = peers.tissue_vector(params)
        return lambda: peers.casadi_solve(F, z0, pv)[:, 0]
    method = kind.split("-")[1]
    return lambda: peers.scipy_solve(params, z0, ts, method, rtol, rtol * 1e-3)[0][:, 0]


SOLVER_LABELS = {
    "jax-rodas5": (
        "JAX diffrax + Rodas5, arrow linear solve (SolverSettings(); the reverse-mode choice)"
    ),
    "jax-rodas5-lu": "JAX diffrax + Rodas5, dense LU (solver_settings('rodas5-lu'))",
    "jax-rodas5-filtered": "JAX diffrax + Rodas5, Shampine-filtered error estimate",
    "jax-kvaerno5": "JAX diffrax Kvaerno5 + optx.Newton (the previous default)",
    "jax-exprk4": (
        "JAX diffrax + ExpRK4, exponential Runge-Kutta, one linearisation per trajectory "
        "(the default)"
    ),
    "jax-expab2": (
        "JAX ExpAB2, fixed-step exponential Adams-Bashforth 2 with an error estimate and an "
        "ExpRK4 fallback"
    ),
    "jax-qs": "JAX quasi-static 2-state model, Tsit5",
    "scipy-BDF": "scipy solve_ivp BDF",
    "scipy-LSODA": "scipy solve_ivp LSODA",
    "scipy-Radau": "scipy solve_ivp Radau",
    "cvodes": "CasADi 3.8 + SUNDIALS CVODES (BDF, Newton, exact Jacobian)",
}


def at_error(points, target):
    """Time at ``target`` error by log-log interpolation of (error, time) points on their Pareto
    front (a point both slower and less accurate than another is dropped: a tolerance whose rejected
    steps cost more than a tighter one's is not what a user would choose).

    Returns (time, how) where how is "interpolated", "extrapolated" (beyond the tightest point,
    from the last two) or "upper bound" (even the loosest point is more accurate).
    """
    pts = sorted((e, t) for e, t in points if e > 0 and np.isfinite(e))
    pts = [p for p in pts if not any(q[0] <= p[0] and q[1] < p[1] for q in pts)]
    if not pts:
        return None, "no data"
    errors = np.log([p[0] for p in pts])
    times = np.log([p[1] for p in pts])
    lt = math.log(target)
    if lt >= errors[-1]:
        return float(np.exp(times[-1])), "upper bound"
    for i in range(len(pts) - 1):
        if errors[i] <= lt <= errors[i + 1]:
            w = (lt - errors[i]) / (errors[i + 1] - errors[i]) if errors[i + 1] > errors[i] else 0.0
            return float(np.exp(times[i] + w * (times[i + 1] - times[i]))), "interpolated"
    if len(pts) >= 2 and errors[1] > errors[0]:
        slope = (times[1] - times[0]) / (errors[1] - errors[0])
        return float(np.exp(times[0] + slope * (lt - errors[0]))), "extrapolated"
    return None, "not reached"


# --------------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------------


def case_sim(quick: bool) -> dict:
    params = thesis_parameters()
    ts = np.asarray(sample_times(100.0, 100.0))
    log("sim: reference CVODES rtol 1e-12 ...")
    ref_time, reference = timed(make_runner("cvodes", 1e-12, params, ts))
    check = make_runner("jax-rodas5", 1e-8, params, ts)()
    ref_vs_jax = float(np.abs(check - reference).max())
    if ref_vs_jax > 1e-8:
        raise RuntimeError(f"reference and JAX Rodas5 at rtol 1e-8 differ by {ref_vs_jax:.2e} rad")
    if quick:
        lists = {
            "jax-rodas5": [1e-4, 3e-5, 1e-6],
            "jax-rodas5-lu": [3e-5],
            "jax-kvaerno5": [1e-5, 1e-6],
            "jax-exprk4": [1e-3, 3e-4, 1e-5, 1e-6],
            "jax-qs": [1e-6, 1e-9],
            "cvodes": [1e-5, 1e-6, 1e-9, 1e-10],
            "scipy-BDF": [1e-5, 1e-6, 1e-8, 1e-9],
        }
        repeats = 3
    else:
        lists = {
            "jax-rodas5": [1e-3, 1e-4, 3e-5, 1e-5, 1e-6, 1e-7],
            "jax-rodas5-filtered": [1e-4, 1e-6],
            "jax-rodas5-lu": [1e-4, 3e-5, 1e-6],
            "jax-kvaerno5": [1e-4, 1e-5, 1e-6, 1e-7],
            "jax-exprk4": [1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 1e-7],
            "jax-qs": [1e-4, 1e-6, 1e-8, 1e-9],
            "cvodes": [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10],
            "scipy-BDF": [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9],
            "scipy-LSODA": [1e-4, 1e-5, 1e-6],
            "scipy-Radau": [1e-4],
        }
        repeats = 3
    runners, errors, agreement = {}, {}, {}
    jax_tight = check
    for kind, rtols in lists.items():
        for rtol in rtols:
            log(f"sim: preparing and checking {kind} rtol {rtol:g} ...")
            run = make_runner(kind, rtol, params, ts)
            alpha = run()
            errors[kind, rtol] = float(np.abs(alpha - reference).max())
            agreement[kind, rtol] = float(np.abs(alpha - jax_tight).max())
            if agreement[kind, rtol] > 10 * errors[kind, rtol] + 1e-6:
                raise RuntimeError(
                    f"{kind} rtol {rtol:g} disagrees with JAX by {agreement[kind, rtol]:.2e} rad"
                )
            runners[kind, rtol] = run
    log(f"sim: timing {len(runners)} solver settings interleaved, {repeats} rounds ...")
    times = interleaved(runners, repeats)
    rows = [
        dict(
            solver=k,
            rtol=r,
            max_alpha_error_rad=errors[k, r],
            vs_jax_rad=agreement[k, r],
            time_s=times[k, r],
        )
        for (k, r) in runners
    ]
    at = {}
    for kind in lists:
        pts = [(errors[kind, r], times[kind, r]) for r in lists[kind]]
        at[kind] = {f"{e:g}": dict(zip(("time_s", "how"), at_error(pts, e))) for e in TARGET_ERRORS}
    return dict(
        duration_s=100.0,
        alpha0_rad=ALPHA0,
        sample_rate_hz=100.0,
        atol_over_rtol=1e-3,
        reference="CasADi CVODES rtol 1e-12 atol 1e-15",
        reference_time_s=ref_time,
        reference_vs_jax_rodas5_rad=ref_vs_jax,
        rows=rows,
        at_error=at,
        repeats=repeats,
    )


def _choose_rtol(sim: dict, kind: str, target: float = 1e-5):
    """The tolerance of ``kind`` with the shortest sim-case time among those whose error is at most
    ``target`` (the loosest is not always the fastest: ExpRK4 rejects more steps at rtol 1e-3 than
    3e-4)."""
    ok = [r for r in sim["rows"] if r["solver"] == kind and r["max_alpha_error_rad"] <= target]
    return (
        min(ok, key=lambda r: r["time_s"])["rtol"]
        if ok
        else min(r["rtol"] for r in sim["rows"] if r["solver"] == kind)
    )


def case_sweep(quick: bool, sim: dict) -> dict:
    params = thesis_parameters()
    n_points = 64 if quick else 256
    scales = np.linspace(0.6, 1.4, n_points)
    ts = np.asarray(sample_times(100.0, 100.0))
    jax_kinds = ("jax-rodas5", "jax-rodas5-lu", "jax-exprk4", "jax-expab2", "jax-qs")
    rtol = {
        k: _choose_rtol(sim, k) for k in jax_kinds + ("cvodes", "scipy-BDF") if k != "jax-expab2"
    }

    def batch_solver(kind):
        if kind == "jax-expab2":
            one = expab2_alpha_function(EXPAB2_SAMPLES_PER_STEP, ts)
        elif kind == "jax-qs":
            one = qs_alpha_function(rtol[kind], ts)
        else:
            one = jax_alpha_function(kind[4:], rtol[kind], ts)
        f = jax.jit(
            jax.vmap(
                lambda s: (lambda alpha, steps, ok: (alpha, ok, steps))(*one(params.scaled(s, 1.0)))
            )
        )
        return lambda: block(f(jnp.asarray(scales)))

    log("sweep: compiling the vmapped solves ...")
    jax_runs = {k: batch_solver(k) for k in jax_kinds}
    compile_s = {k: timed(run)[0] for k, run in jax_runs.items()}
    outputs = {k: run() for k, run in jax_runs.items()}
    alphas = {k: np.asarray(alpha) for k, (alpha, _, _) in outputs.items()}
    oks = {k: bool(np.all(ok)) for k, (_, ok, _) in outputs.items()}
    fixed_steps = step_count(len(ts), EXPAB2_SAMPLES_PER_STEP)
    kept = int(
        np.sum(np.asarray(outputs["jax-expab2"][2]) == fixed_steps)
    )  # points the fixed step was trusted at
    n_bdf = 4 if quick else 16
    n_cv = 32 if quick else n_points
    bdf_idx = np.linspace(0, n_points - 1, n_bdf).round().astype(int)
    cv_idx = np.linspace(0, n_points - 1, n_cv).round().astype(int)
    cv = {
        i: make_runner("cvodes", rtol["cvodes"], params.scaled(scales[i], 1.0), ts) for i in cv_idx
    }
    bdf = {
        i: make_runner("scipy-BDF", rtol["scipy-BDF"], params.scaled(scales[i], 1.0), ts)
        for i in bdf_idx
    }
    log("sweep: checking peers against JAX ...")
    diff_cv = max(float(np.abs(cv[i]() - alphas["jax-rodas5"][i]).max()) for i in cv_idx)
    diff_bdf = max(float(np.abs(bdf[i]() - alphas["jax-rodas5"][i]).max()) for i in bdf_idx)
    diff_qs = float(np.abs(alphas["jax-qs"] - alphas["jax-rodas5"]).max())
    diff_lu = float(np.abs(alphas["jax-rodas5-lu"] - alphas["jax-rodas5"]).max())
    diff_exp = float(np.abs(alphas["jax-exprk4"] - alphas["jax-rodas5"]).max())
    diff_ab2 = float(np.abs(alphas["jax-expab2"] - alphas["jax-rodas5"]).max())
    if max(diff_cv, diff_bdf) > 1e-4:
        raise RuntimeError(
            f"sweep peers disagree with JAX: CVODES {diff_cv:.2e}, BDF {diff_bdf:.2e} rad"
        )
    tasks = dict(jax_runs)
    tasks["cvodes"] = lambda: [cv[i]() for i in cv_idx]
    tasks["scipy-BDF"] = lambda: [bdf[i]() for i in bdf_idx]
    log("sweep: timing interleaved ...")
    times = interleaved(tasks, 2 if quick else 3, slow_after_s=1.0)
    counts = {**{k: n_points for k in jax_kinds}, "cvodes": n_cv, "scipy-BDF": n_bdf}
    throughput = {k: counts[k] / times[k] for k in times}
    return dict(
        points=n_points,
        stiffness_scale=[float(scales[0]), float(scales[-1])],
        duration_s=100.0,
        rtol=rtol,
        points_timed=counts,
        time_s=times,
        throughput_points_per_s=throughput,
        jax_compile_s=compile_s,
        all_ok=oks,
        max_diff_vs_jax_rad=dict(
            cvodes=diff_cv,
            bdf=diff_bdf,
            quasistatic=diff_qs,
            dense_lu=diff_lu,
            exprk4=diff_exp,
            expab2=diff_ab2,
        ),
        expab2=dict(
            samples_per_step=EXPAB2_SAMPLES_PER_STEP, fixed_steps=fixed_steps, points_kept=kept
        ),
    )


def _tissue_vector(p):
    t = p.tissue
    return jnp.concatenate([t.mass.ravel(), t.stiffness.ravel(), t.damping.ravel()])


def _with_tissue(p, v):
    v = jnp.asarray(v)
    tissue = Tissue(v[:12].reshape(4, 3), v[12:24].reshape(4, 3), v[24:].reshape(4, 3))
    return eqx.tree_at(lambda q: q.tissue, p, tissue)


def case_grad(quick: bool) -> dict:
    params = thesis_parameters()
    duration = 5.0 if quick else 20.0
    ts = sample_times(duration, 100.0)
    rtol = 1e-7
    settings = SolverSettings(rtol=rtol, atol=rtol * 1e-3, max_steps=50_000)
    truth = params.scaled(1.05, 0.9)
    target = solve(FULL, truth, FULL.initial_state(ALPHA0, truth), ts, settings=settings).alpha
    v0 = _tissue_vector(params)

    def alpha_of(v):
        p = _with_tissue(params, v)
        return solve(FULL, p, FULL.initial_state(ALPHA0, p), ts, settings=settings).alpha

    def loss(v):
        return jnp.mean((alpha_of(v)[1:] - target[1:]) ** 2)

    def loss_const_jacobian(v):
        # Rodas5 with the step Jacobian held constant under autodiff (no second derivatives).
        p = _with_tissue(params, v)
        constant = dataclasses.replace(settings, solver=Rodas5(differentiate_jacobian=False))
        alpha = solve(FULL, p, FULL.initial_state(ALPHA0, p), ts, settings=constant).alpha
        return jnp.mean((alpha[1:] - target[1:]) ** 2)

    forward = jax.jit(loss)
    reverse = jax.jit(jax.grad(loss))
    const_jacobian_grad = jax.jit(jax.grad(loss_const_jacobian))

    scale_kind = np.concatenate([np.full(12, 0.05), np.full(12, 1e5), np.full(12, 50.0)])
    vn = np.asarray(v0)
    h = np.where(vn != 0, 1e-5 * np.abs(vn), 1e-5 * scale_kind)
    eye = np.eye(36)

    def fd():
        return np.array(
            [
                (float(forward(vn + h[i] * eye[i])) - float(forward(vn - h[i] * eye[i])))
                / (2 * h[i])
                for i in range(36)
            ]
        )

    log("grad: compiling ...")
    jitted = {"forward": forward, "reverse": reverse}
    if not quick:  # the variant with the step Jacobian held constant (reported, not used)
        jitted["reverse_const_jacobian"] = const_jacobian_grad
    compile_s = {name: timed(lambda f=f: block(f(v0)))[0] for name, f in jitted.items()}
    g_rev = np.asarray(reverse(v0))
    g_fd = fd()
    cas = peers.casadi_gradient_function(params, ALPHA0, np.asarray(ts), 1e-9, 1e-12)
    loss_cas, g_cas = cas(np.asarray(v0), np.asarray(target))
    scale = np.abs(g_rev).max()
    agree = dict(
        reverse_vs_fd=float(np.abs(g_rev - g_fd).max() / scale),
        reverse_vs_casadi=float(np.abs(g_rev - g_cas).max() / scale),
        loss_jax=float(forward(v0)),
        loss_casadi=loss_cas,
    )
    if not quick:
        agree["const_jacobian_vs_casadi"] = float(
            np.abs(np.asarray(const_jacobian_grad(v0)) - g_cas).max() / scale
        )
    if agree["reverse_vs_casadi"] > 1e-3:
        raise RuntimeError(f"gradients disagree: {agree}")
    tasks = {
        "jax_forward_solve": lambda: block(forward(v0)),
        "jax_grad_reverse": lambda: block(reverse(v0)),
        "central_fd_jax": fd,
        "casadi_cvodes_fsens": lambda: cas(np.asarray(v0), np.asarray(target)),
    }
    if not quick:
        tasks["jax_grad_reverse_const_jacobian"] = lambda: block(const_jacobian_grad(v0))
    log("grad: timing interleaved ...")
    times = interleaved(tasks, 3, slow_after_s=2.0)
    best = times["jax_grad_reverse"]  # the exact gradient; the const-Jacobian one is reported only
    extra = (
        {}
        if quick
        else dict(
            const_jacobian_grad_over_forward=times["jax_grad_reverse_const_jacobian"]
            / times["jax_forward_solve"]
        )
    )
    return dict(
        **extra,
        duration_s=duration,
        parameters=36,
        loss="mean (alpha - alpha_target)^2, target at stiffness x1.05, damping x0.9",
        jax_solver=f"rodas5 rtol {rtol:g}",
        casadi="CVODES rtol 1e-9, forward sensitivities",
        fd_step="1e-5 relative, central (72 solves)",
        compile_s=compile_s,
        time_s=times,
        agreement=agree,
        grad_over_forward=best / times["jax_forward_solve"],
        speedup_vs_fd=times["central_fd_jax"] / best,
        speedup_vs_casadi_fsens=times["casadi_cvodes_fsens"] / best,
    )


def case_fit(quick: bool) -> dict:
    import fit
    from stance_jax.io.trace import Trace
    from stance_jax.model import Auto

    params = thesis_parameters()
    duration = 5.0 if quick else 10.0
    ts = sample_times(duration, 100.0)
    truth = (0.8, 1.3)
    p_true = params.scaled(*truth)
    clean = solve(
        FULL,
        p_true,
        FULL.initial_state(ALPHA0, p_true),
        ts,
        settings=SolverSettings(rtol=1e-9, atol=1e-12),
    ).alpha
    noise = 1e-4 * np.random.default_rng(7).standard_normal(len(ts))
    data = np.asarray(clean) + noise
    trace = Trace(np.asarray(ts), data, "synthetic release (benchmarks/run.py)", {})

    def jax_fit(model=FULL):
        return fit.fit_trace(
            trace, free=(fit.Scale("stiffness"), fit.Scale("damping")), model=model
        )

    z0 = np.asarray(FULL.initial_state(float(data[0]), params))

    def scipy_fit(kind, rtol):
        def residual(log_u):
            u = np.exp(log_u)
            p = params.scaled(u[0], u[1])
            if kind == "cvodes":
                F = peers.casadi_integrator(p, np.asarray(ts), rtol, rtol * 1e-3)
                a = peers.casadi_solve(F, z0, peers.tissue_vector(p))[:, 0]
            else:
                a = peers.scipy_solve(p, z0, np.asarray(ts), "BDF", rtol, rtol * 1e-3)[0][:, 0]
            return a - data

        sol = least_squares(
            residual,
            x0=[0.0, 0.0],
            diff_step=1e-3,
            bounds=([-3, -3], [3, 3]),
            xtol=1e-6,
            ftol=1e-10,
            gtol=1e-10,
            max_nfev=100,
        )
        sol.x = np.exp(sol.x)
        return sol

    log("fit: JAX fits (first calls compile) ...")
    first_s, result = timed(jax_fit)
    first_auto_s, auto = timed(lambda: jax_fit(Auto()))
    tasks = {
        "jax_fit_trace": jax_fit,
        "jax_fit_trace_auto": lambda: jax_fit(Auto()),
        "least_squares_scipy_bdf": lambda: scipy_fit("bdf", 1e-8),
        "least_squares_cvodes": lambda: scipy_fit("cvodes", 1e-10),
    }
    outs = {k: f() for k, f in tasks.items()}
    estimates = {
        k: [float(outs[k].estimates[n]) for n in ("stiffness_scale", "damping_scale")]
        for k in ("jax_fit_trace", "jax_fit_trace_auto")
    }
    estimates |= {
        k: list(map(float, outs[k].x)) for k in ("least_squares_scipy_bdf", "least_squares_cvodes")
    }
    nfev = {k: int(outs[k].nfev) for k in ("least_squares_scipy_bdf", "least_squares_cvodes")}
    log("fit: timing interleaved ...")
    times = interleaved(tasks, 1 if quick else 3, slow_after_s=1.0)
    return dict(
        duration_s=duration,
        truth=list(truth),
        noise_std_rad=1e-4,
        free=["stiffness_scale", "damping_scale"],
        jax="fit.fit_trace (Gauss-Newton, forward-mode sensitivities): model='full', and the "
        "default model='auto' (quasi-static model, checked against the full model at the estimate)",
        jax_first_call_s=first_s,
        jax_auto_first_call_s=first_auto_s,
        jax_converged=bool(result.converged),
        jax_std_errors=dict(result.std_errors),
        jax_auto_model=auto.options["model"],
        jax_auto_std_errors=dict(auto.std_errors),
        least_squares="scipy.optimize.least_squares (trf, log scales, 2-point FD Jacobian, step "
        "1e-3); model by scipy BDF rtol 1e-8 or CVODES rtol 1e-10",
        nfev=nfev,
        least_squares_status={k: int(outs[k].status) for k in nfev},
        estimates=estimates,
        time_s=times,
        speedup_vs_least_squares_bdf=times["least_squares_scipy_bdf"] / times["jax_fit_trace"],
        auto_speedup_vs_least_squares_bdf=times["least_squares_scipy_bdf"]
        / times["jax_fit_trace_auto"],
        speedup_vs_least_squares_cvodes=times["least_squares_cvodes"] / times["jax_fit_trace"],
    )


def _stance_command():
    exe = pathlib.Path(sys.executable).with_name("stance")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "stance_jax"]


FIT_COMMAND = [
    "fit",
    "data/sample_release.csv",
    "--objective",
    "trajectory",
    "--free",
    "stiffness_scale,damping_scale",
]
"""The README's fit command (a 10-s release recording)."""


def case_startup(quick: bool) -> dict:
    """Wall time of ``stance simulate --json`` and of the README's ``stance fit --json``: per round
    a fresh ``STANCE_JAX_CACHE``, one cold run then two warm runs of each command; medians."""
    commands = {"simulate": ["simulate", "--json"], "fit": FIT_COMMAND + ["--json"]}
    times = {name: {"cold": [], "warm": []} for name in commands}
    out = {}
    for _ in range(1 if quick else 3):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, STANCE_JAX_CACHE=cache)
            for name, args in commands.items():
                for bucket in ("cold", "warm", "warm"):
                    t, proc = timed(
                        lambda: subprocess.run(
                            _stance_command() + args,
                            env=env,
                            capture_output=True,
                            text=True,
                            cwd=ROOT,
                        )
                    )
                    if proc.returncode != 0:
                        raise RuntimeError(f"stance {name} failed: {proc.stderr[-500:]}")
                    times[name][bucket].append(t)
                out[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    if not (out["fit"].get("converged") and out["fit"]["estimates"]["stiffness_scale"] > 0):
        raise RuntimeError(f"stance fit did not converge: {out['fit'].get('message')}")
    median = {name: {k: float(np.median(v)) for k, v in t.items()} for name, t in times.items()}
    return dict(
        command="stance simulate --json (100 s, thesis parameters, default solver)",
        cold_s=median["simulate"]["cold"],
        warm_s=median["simulate"]["warm"],
        cold_all=times["simulate"]["cold"],
        warm_all=times["simulate"]["warm"],
        solver=out["simulate"].get("solver"),
        fit_command="stance " + " ".join(FIT_COMMAND) + " --json",
        fit_cold_s=median["fit"]["cold"],
        fit_warm_s=median["fit"]["warm"],
        fit_cold_all=times["fit"]["cold"],
        fit_warm_all=times["fit"]["warm"],
        fit_estimates=out["fit"]["estimates"],
        fit_model=out["fit"]["options"]["model"]["used"],
    )


PEAK_RSS = r"""
def peak_rss_mb():
    # VmHWM of this process; ru_maxrss would include the forked parent's peak on Linux.
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
"""

MEMORY_SCRIPT = (
    PEAK_RSS
    + """
import json, sys, time
import numpy as np, jax, jax.numpy as jnp
import stance_jax
from stance_jax.model import FullModel
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import sample_times, solve
from stance_jax.solver import SolverSettings
kind, n, duration, chunk = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
params = thesis_parameters()
settings = SolverSettings(rtol=3e-5, atol=3e-8, max_steps=400_000)
t0 = time.perf_counter()
if kind == "vmap":
    ts = sample_times(duration, 100.0)
    def one(s):
        p = params.scaled(s, 1.0)
        sol = solve(FullModel(), p, FullModel().initial_state(0.01, p), ts, settings=settings)
        return sol.alpha, sol.ok
    a, ok = jax.block_until_ready(jax.jit(jax.vmap(one))(jnp.linspace(0.6, 1.4, n)))
    ok = bool(np.all(ok))
else:
    from stance_jax import sweep
    ds = sweep.sweep({"stiffness_scale": np.linspace(0.6, 1.4, n)}, duration=duration, \
chunk_size=chunk,
                     progress=False)  \
# default model=Auto(): the quasi-static model for large sweeps
    ok = bool(ds["ok"].all())
    model = {"model": ds.attrs["model"], \
"model_check_max_abs_diff_rad": ds.attrs.get("model_check_max_abs_diff_rad")}
print(json.dumps({"peak_rss_mb": peak_rss_mb(),
                  "wall_s": time.perf_counter() - t0, "ok": ok, \
**(model if kind != "vmap" else {})}))
"""
)


def case_memory(quick: bool) -> dict:
    n = 64 if quick else 256
    runs = {
        f"sweep_{n}_vmap": ("vmap", n, 100.0, n),
        "sweep_10000_chunked": ("chunked", 10_000, 100.0, 500)
        if not quick
        else ("chunked", 500, 20.0, 250),
    }
    out = {}
    for name, (kind, n, duration, chunk) in runs.items():
        name = name if kind == "vmap" or n == 10_000 else f"sweep_{n}_chunked"
        log(f"memory: {name} ({n} points x {duration:g} s) ...")
        proc = subprocess.run(
            [sys.executable, "-c", MEMORY_SCRIPT, kind, str(n), str(duration), str(chunk)],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        if proc.returncode != 0:
            out[name] = dict(
                error=proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"
            )
            continue
        out[name] = dict(
            points=n,
            duration_s=duration,
            chunk=chunk,
            how=kind,
            **json.loads(proc.stdout.strip().splitlines()[-1]),
        )
    baseline = subprocess.run(
        [sys.executable, "-c", PEAK_RSS + "import stance_jax, diffrax\nprint(peak_rss_mb())"],
        capture_output=True,
        text=True,
    )
    out["import_only_peak_rss_mb"] = float(baseline.stdout.strip() or "nan")
    return out


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def cpu_model() -> str:
    """The processor as /proc/cpuinfo names it, with its family and model numbers (peers' speeds
    differ by processor: serial CVODES took 1.4-2.3x longer on one 2-core machine than on another,
    single JAX trajectories 1.2-1.5x, vmapped JAX programs no longer)."""
    try:
        info = dict(
            line.split(":", 1)
            for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines()
            if ":" in line
        )
    except OSError:
        return platform.processor() or platform.machine()
    fields = {k.strip(): v.strip() for k, v in info.items()}
    return (
        f"{fields.get('model name', '?')} (family {fields.get('cpu family', '?')}, model "
        f"{fields.get('model', '?')})"
    )


def machine() -> dict:
    return dict(
        platform=platform.platform(),
        processor=platform.processor() or platform.machine(),
        cpu_model=cpu_model(),
        cpus=os.cpu_count(),
        python=platform.python_version(),
        jax=jax.__version__,
        diffrax=dfx.__version__,
        scipy=scipy.__version__,
        casadi=None if isinstance(casadi, _Missing) else casadi.__version__,
        numpy=np.__version__,
        stance_jax=stance_jax.__version__,
        jax_backend=jax.default_backend(),
        load_average_start=os.getloadavg(),
        pjrt_nproc=os.environ.get("PJRT_NPROC", "unset"),
        xla_pool_threads=xla_pool_threads(),
    )


def xla_pool_threads() -> int:
    """Threads of XLA's CPU pool (``tf_XLAEigen``) in this process, once JAX's backend is up."""
    names = []
    for task in os.listdir("/proc/self/task"):
        try:
            names.append(pathlib.Path(f"/proc/self/task/{task}/comm").read_text().strip())
        except OSError:
            pass
    return names.count("tf_XLAEigen")


def headline(results: dict) -> dict:
    h = {}
    sim = results.get("sim")
    if sim:
        at = sim["at_error"]
        h["sim_solver"] = DEFAULT_KIND
        for e in ("1e-05", "1e-08"):
            j = at[DEFAULT_KIND][e]["time_s"]
            if at["jax-rodas5"][e]["time_s"]:
                h[f"sim_ratio_vs_casadi_rodas5_{e}"] = (
                    at["jax-rodas5"][e]["time_s"] / at["cvodes"][e]["time_s"]
                )
            if j:
                h[f"sim_speedup_vs_scipy_bdf_{e}"] = at["scipy-BDF"][e]["time_s"] / j
                h[f"sim_ratio_vs_casadi_{e}"] = j / at["cvodes"][e]["time_s"]
                h[f"sim_speedup_default_kvaerno5_vs_scipy_bdf_{e}"] = (
                    at["scipy-BDF"][e]["time_s"] / at["jax-kvaerno5"][e]["time_s"]
                    if at["jax-kvaerno5"][e]["time_s"]
                    else None
                )
        h["sim_speedup_vs_scipy_bdf"] = h.get("sim_speedup_vs_scipy_bdf_1e-05")
        h["sim_ratio_vs_casadi"] = h.get("sim_ratio_vs_casadi_1e-05")
    sw = results.get("sweep")
    if sw:
        tp = sw["throughput_points_per_s"]
        # the fastest full-model solver
        full = max(("jax-rodas5", "jax-rodas5-lu", "jax-exprk4", "jax-expab2"), key=tp.get)
        h["sweep_full_model_solver"] = full
        h["sweep_speedup_vs_scipy"] = tp[full] / tp["scipy-BDF"]
        h["sweep_speedup_vs_casadi"] = tp[full] / tp["cvodes"]
        h["sweep_quasistatic_speedup_vs_casadi"] = tp["jax-qs"] / tp["cvodes"]
    g = results.get("grad")
    if g:
        h["grad_over_forward"] = g["grad_over_forward"]
        h["grad_speedup_vs_fd"] = g["speedup_vs_fd"]
        h["grad_speedup_vs_casadi_fsens"] = g["speedup_vs_casadi_fsens"]
    f = results.get("fit")
    if f:
        h["fit_speedup_vs_least_squares"] = f["speedup_vs_least_squares_bdf"]
        h["fit_speedup_vs_least_squares_cvodes"] = f["speedup_vs_least_squares_cvodes"]
        h["fit_auto_speedup_vs_least_squares"] = f["auto_speedup_vs_least_squares_bdf"]
    s = results.get("startup")
    if s:
        h["cold_cli_s"] = s["cold_s"]
        h["warm_cli_s"] = s["warm_s"]
        h["cold_fit_cli_s"] = s.get("fit_cold_s")
        h["warm_fit_cli_s"] = s.get("fit_warm_s")
    b = results.get("batchfit")
    if b:
        h["batch_fit_active_over_passive"] = b["active_over_passive"]
        h["batch_fit_active_over_passive_5Hz"] = b["active_over_passive_5Hz"]
    mp = results.get("multiprocess")
    if mp:
        h["multiprocess_sweep_speedup"] = mp["speedup"]
    bs = results.get("bigsweep")
    if bs:
        h["bigsweep_time_per_point_ms"] = bs["time_per_point_ms"]
        h["bigsweep_peak_rss_mb"] = bs["peak_rss_mb"]
        h["full_sweep_rss_mb_per_chunk_point"] = bs["full_model_memory"]["mb_per_point_of_chunk"]
        h["full_sweep_rss_mb_per_grid_point"] = bs["full_model_memory"]["mb_per_point_of_grid"]
    m = results.get("memory")
    if m:
        for k, v in m.items():
            if isinstance(v, dict) and "peak_rss_mb" in v:
                h[f"peak_rss_mb_{k}"] = v["peak_rss_mb"]
    if results.get("errors"):
        h["failed_cases"] = sorted(results["errors"])
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in h.items()}


def _fmt(x, digits=3):
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def markdown(results: dict) -> str:
    m = results["machine"]
    lines = [
        "<!-- generated by benchmarks/run.py: do not edit by hand -->",
        "",
        f"Run {results['finished']} on {m['platform']}, {m.get('cpu_model', m['processor'])}, "
        f"{m['cpus']} CPUs (shared: load average {m['load_average_start'][0]:.1f} at start, "
        f"{results['load_average_end'][0]:.1f} at end), jax {m['jax']}, diffrax {m['diffrax']}, "
        f"scipy {m['scipy']}, casadi {m['casadi']}, numpy {m['numpy']}, "
        f"PJRT_NPROC={m.get('pjrt_nproc', 'unset')}. Medians of interleaved repeats; ratios are "
        "the meaningful numbers.",
        "",
    ]
    for case, message in results.get("errors", {}).items():
        lines += [f"**Case {case} failed**: {message}", ""]
    for rerun in results.get("reruns", []):
        lines += [
            f"Cases {', '.join(rerun['cases'])} re-run {rerun['finished']} (load average "
            f"{rerun['load_average_start'][0]:.1f} at start) and merged: {rerun['why']}",
            "",
        ]
    h = results["headline"]
    lines += (
        ["| headline | value |", "|---|---|"]
        + [f"| `{k}` | {_fmt(v)} |" for k, v in h.items()]
        + [""]
    )
    sim = results.get("sim")
    if sim:
        lines += [
            "### Simulation: work-precision (100 s from 0.01 rad, 100 Hz output)",
            "",
            f"Reference: {sim['reference']} (agrees with JAX Rodas5 at rtol 1e-8 to "
            f"{sim['reference_vs_jax_rodas5_rad']:.1e} rad). atol = 1e-3 rtol everywhere.",
            "",
            "| solver | rtol | max alpha error (rad) | time (s) |",
            "|---|---|---|---|",
        ]
        for r in sim["rows"]:
            lines.append(
                f"| {r['solver']} | {r['rtol']:g} | {r['max_alpha_error_rad']:.2e} | "
                f"{r['time_s']:.4f} |"
            )
        lines += [
            "",
            "Time to reach a given maximum error (log-log interpolation of the rows above):",
            "",
            "| solver | at 1e-5 rad (s) | at 1e-8 rad (s) |",
            "|---|---|---|",
        ]
        for k, v in sim["at_error"].items():
            cells = [f"{_fmt(v[e]['time_s'])} ({v[e]['how']})" for e in ("1e-05", "1e-08")]
            lines.append(f"| {SOLVER_LABELS.get(k, k)} | {cells[0]} | {cells[1]} |")
        lines.append("")
    sw = results.get("sweep")
    if sw:
        lines += [
            f"### Sweep: {sw['points']} stiffness levels "
            f"{sw['stiffness_scale'][0]}–{sw['stiffness_scale'][1]} x 100 s",
            "",
            "Each solver at its fastest tolerance with error <= 1e-5 rad in the simulation "
            "case. Peers run serially on a subset of the points (counted).",
            "",
            "| solver | rtol | points timed | time (s) | points / s |",
            "|---|---|---|---|---|",
        ]
        fixed = sw.get("expab2", {}).get("samples_per_step")
        for k, t in sw["time_s"].items():
            rtol = f"{sw['rtol'][k]:g}" if k in sw["rtol"] else f"fixed {fixed} samples per step"
            lines.append(
                f"| {k} | {rtol} | {sw['points_timed'][k]} | {t:.3f} | "
                f"{sw['throughput_points_per_s'][k]:.1f} |"
            )
        lines += [
            "",
            f"Peers vs JAX (max over checked points): {json.dumps(sw['max_diff_vs_jax_rad'])} rad; "
            f"compile: {json.dumps({k: round(v, 1) for k, v in sw['jax_compile_s'].items()})} s.",
            "",
        ]
    g = results.get("grad")
    if g:
        lines += [
            "### Gradient of a trajectory loss w.r.t. the 36 tissue parameters "
            f"({g['duration_s']:g} s)",
            "",
            f"Loss: {g['loss']}. JAX: {g['jax_solver']}; CasADi: {g['casadi']}; "
            f"FD: {g['fd_step']}.",
            "",
            "| task | time (s) |",
            "|---|---|",
        ] + [f"| {k} | {v:.4f} |" for k, v in g["time_s"].items()]
        lines += [
            "",
            f"Agreement (max abs difference / max |gradient|): {json.dumps(g['agreement'])}; "
            f"compile {json.dumps({k: round(v, 1) for k, v in g['compile_s'].items()})} s.",
            "",
        ]
    f = results.get("fit")
    if f:
        lines += [
            f"### Release fit of stiffness and damping scales ({f['duration_s']:g} s, truth "
            f"{f['truth']}, noise {f['noise_std_rad']:g} rad)",
            "",
            "| fit | time (s) | estimates |",
            "|---|---|---|",
        ]
        for k, t in f["time_s"].items():
            lines.append(f"| {k} | {t:.3f} | {', '.join(f'{x:.5f}' for x in f['estimates'][k])} |")
        lines += [
            "",
            f"JAX first calls (compiling) {f['jax_first_call_s']:.1f} s (full), "
            f"{f['jax_auto_first_call_s']:.1f} s (auto); auto used "
            f"{json.dumps(f['jax_auto_model'])}; least_squares function evaluations "
            f"{json.dumps(f['nfev'])}.",
            "",
        ]
    s = results.get("startup")
    if s:
        lines += [
            "### Start-up",
            "",
            f"`{s['command']}`: cold cache {s['cold_s']:.1f} s, warm "
            f"{s['warm_s']:.1f} s (all: cold {[round(x, 1) for x in s['cold_all']]}, "
            f"warm {[round(x, 1) for x in s['warm_all']]}).",
        ]
        if "fit_warm_s" in s:
            lines += [
                "",
                f"`{s['fit_command']}`: cold cache {s['fit_cold_s']:.1f} s, warm "
                f"{s['fit_warm_s']:.1f} s (all: cold {[round(x, 1) for x in s['fit_cold_all']]}, "
                f"warm {[round(x, 1) for x in s['fit_warm_all']]}; {s['fit_model']} model).",
            ]
        lines.append("")
    b = results.get("batchfit")
    if b:
        lines += [
            f"### Batch fit of spontaneous sway: {b['n_traces']} {b['traces']}, one `fit_batch` "
            "call each (compilation included)",
            "",
            "| fit | time (s) | converged |",
            "|---|---|---|",
        ]
        lines += [
            f"| {k} | {t:.1f} | {b['converged'][k]} / {b['n_traces']} |"
            for k, t in b["time_s"].items()
        ]
        lines.append("")
    mem = results.get("memory")
    if mem:
        lines += [
            "### Peak resident memory",
            "",
            "| run | points | duration (s) | model | peak RSS (MB) | wall (s) |",
            "|---|---|---|---|---|---|",
        ]
        for k, v in mem.items():
            if isinstance(v, dict) and "peak_rss_mb" in v:
                model = v.get("model", "full (Rodas5 rtol 3e-5)")
                if v.get("model_check_max_abs_diff_rad") is not None:
                    model += f", check {v['model_check_max_abs_diff_rad']:.1e} rad"
                lines.append(
                    f"| {k} ({v['how']}) | {v['points']} | {v['duration_s']:g} | {model} | "
                    f"{v['peak_rss_mb']:.0f} | {v['wall_s']:.1f} |"
                )
        lines += [
            "",
            f"Import only: {mem.get('import_only_peak_rss_mb', float('nan')):.0f} MB.",
            "",
        ]
    mp = results.get("multiprocess")
    if mp:
        lines += [
            f"### Across processes: {mp['points']} points x {mp['duration_s']:g} s, {mp['model']}, "
            f"chunks of {mp['chunk']}",
            "",
            f"{mp['how']}.",
            "",
            "| processes | sweep (s) | points / s | cores busy | wall, start to exit (s) |",
            "|---|---|---|---|---|",
        ]
        busy = {
            c: f"{v:.2f}" for c, v in mp.get("cores_busy", {}).items()
        }  # recorded since 18 December
        lines += [
            f"| {c} | {mp['sweep_s'][c]:.1f} | {mp['points_per_s'][c]:.1f} | {busy.get(c, '')} | "
            f"{mp['wall_s'][c]:.1f} |"
            for c in mp["sweep_s"]
        ]
        lines += [
            "",
            f"Speedup {mp['speedup']:.2f} (sweep), {mp['wall_speedup']:.2f} (wall); "
            "identical Datasets."
            + (
                f" Held to one core, one process took {mp['one_core_slowdown']:.2f}x its time on "
                f"both cores; two processes held to a core each were {mp['pinned_speedup']:.2f}x "
                "one held to one core."
                if "pinned_speedup" in mp
                else ""
            ),
            "",
        ]
    bs = results.get("bigsweep")
    if bs:
        fm = bs["full_model_memory"]
        lines += (
            [
                f"### {bs['points']}-point quasi-static sweep with --out, interrupted and resumed",
                "",
                f"`{bs['command']}`: SIGINT after {bs['interrupted_after_chunks']} chunks of "
                f"{bs['chunk']} (exit {bs['first_run']['returncode']}), resumed "
                f"({bs['resumed_points']} points, {bs['resumed_run']['wall_s']:.0f} s, "
                f"{bs['time_per_point_ms']:.2f} ms per point with start-up); peak RSS "
                f"{bs['first_run']['peak_rss_mb']:.0f} / {bs['resumed_run']['peak_rss_mb']:.0f} "
                f"MB; {bs['resumed_run']['progress_lines']} progress lines; {bs['ok_points']} / "
                f"{bs['file_points']} ok, {bs['file_mb']:.1f} MB file.",
                "",
                f"Chunked full-model sweeps ({fm['duration_s']:g} s): peak RSS per point of a "
                f"chunk {fm['mb_per_point_of_chunk']:.2f} MB, per point of the grid "
                f"{fm['mb_per_point_of_grid']:.4f} MB (import {fm['import_peak_rss_mb']:.0f} MB).",
                "",
                "| chunk | points | peak RSS (MB) | wall (s) |",
                "|---|---|---|---|",
            ]
            + [
                f"| {r['chunk']} | {r['points']} | {r['peak_rss_mb']:.0f} | {r['wall_s']:.0f} |"
                for r in fm["rows"]
            ]
            + [""]
        )
    return "\n".join(lines)


def write_doc(text: str, path: pathlib.Path) -> None:
    start, end = "<!-- results:start -->", "<!-- results:end -->"
    doc = path.read_text() if path.exists() else f"# Benchmarks\n\n{start}\n{end}\n"
    if start not in doc or end not in doc:
        doc += f"\n{start}\n{end}\n"
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(f"{head}{start}\n{text}\n{end}{tail}")
    tmp.replace(path)


CASES = ("sim", "sweep", "grad", "fit", "startup", "memory", "batchfit", "multiprocess", "bigsweep")


def _jsonable(x):
    return x.tolist() if hasattr(x, "tolist") else float(x)


def run_case(case: str, quick: bool, results: dict) -> dict:
    """One case's results (the sweep case takes its tolerances from the sim case's)."""
    if case == "sweep":
        if "sim" not in results:
            raise RuntimeError("the sim case, which it takes its tolerances from, failed")
        return case_sweep(quick, results["sim"])
    return globals()[f"case_{case}"](quick)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="shorter lists and fewer repeats (a few minutes)"
    )
    parser.add_argument(
        "--json", action="store_true", help="print the headline JSON object as the last line"
    )
    parser.add_argument(
        "--cases", default=",".join(CASES), help=f"comma-separated subset of {','.join(CASES)}"
    )
    parser.add_argument(
        "--out",
        type=pathlib.Path,
        default=None,
        help="results JSON (default benchmarks/results.json, or results_quick.json with --quick)",
    )
    args = parser.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        parser.exit(
            2, f"run.py: error: unknown case(s) {unknown}; expected some of {list(CASES)}\n"
        )
    if "sweep" in cases and "sim" not in cases:
        parser.exit(
            2, "run.py: error: the sweep case needs the sim case (it picks tolerances from it)\n"
        )
    results = {"machine": machine(), "quick": args.quick, "cases": cases}
    out = args.out or HERE / ("results_quick.json" if args.quick else "results.json")
    partial = out.with_name(out.stem + ".partial.json")
    t_start = time.perf_counter()
    errors = results["errors"] = {}
    for case in cases:
        log(f"== {case} ==")
        t0 = time.perf_counter()
        try:
            results[case] = run_case(case, args.quick, results)
        except Exception as error:  # noqa: BLE001 - recorded; the other cases' results are kept
            errors[case] = f"{type(error).__name__}: {error}"
            log(traceback.format_exc().rstrip())
            log(f"== {case} FAILED after {time.perf_counter() - t0:.0f} s: {errors[case]} ==")
        else:
            log(f"== {case} done in {time.perf_counter() - t0:.0f} s ==")
        partial.write_text(json.dumps(results, indent=1, default=_jsonable) + "\n")
    partial.unlink(missing_ok=True)
    results["total_s"] = time.perf_counter() - t_start
    results["load_average_end"] = os.getloadavg()
    results["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    results["headline"] = headline(results)
    try:
        text = markdown(results)
    except Exception as error:  # noqa: BLE001 - recorded; the results and headline are kept
        errors["markdown"] = f"{type(error).__name__}: {error}"
        log(traceback.format_exc().rstrip())
        results["headline"] = headline(results)
        text = None
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps(results, indent=1, default=_jsonable) + "\n")
    tmp.replace(out)
    if text is not None and not args.quick and set(cases) == set(CASES) and not errors:
        write_doc(text, ROOT / "docs" / "benchmarks.md")
    elif text is not None:
        (out.with_suffix(".md")).write_text(text + "\n")
    if args.json or text is None:
        print(json.dumps(results["headline"]))
    else:
        print(text)
    for case, message in errors.items():
        log(f"run.py: case {case} failed: {message}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
