"""Synthetic recovery under delayed neural feedback: traces simulated by the nonlinear FULL
model closed by ``DelayedPD`` and driven by low-pass torque noise, fitted by the stochastic
objective.

All seeds are simulated in one vmapped solve (``stance_jax.simulate.solve`` under
``eqx.filter_vmap`` over the noise torques) and fitted as one vmapped batch (``fit.fit_batch``).
Per seed it records the estimates, their standard errors, whether each 2-sigma interval covers the
truth and the error of the total stiffness (passive elastic 3129 x stiffness_scale + K_p); it writes
them, the settings, the machine and the wall times to JSON and prints a markdown table
(docs/fitting.md, "Synthetic recovery").

    python benchmarks/recovery.py --seeds 20 --duration 600 --json benchmarks/recovery.json

The passive stiffness is known (fixed at the truth), as quiet stance needs (docs/fitting.md,
"Identifiability"); ``--prior`` also fits the same traces with it free under the prior
``stiffness_scale ~ N(0.15, 0.06)`` (JSON key ``prior_fit``; the fixed stiffness_scale of
``settings`` then applies to the first fit only).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time
import warnings

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
if "--xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()

import diffrax as dfx  # noqa: E402
import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_enable_async_dispatch", False)

import stance_jax  # noqa: E402
from fit import ControlGain, FisherScoring, ParameterSpace, Scale, fit_batch  # noqa: E402
from stance_jax.io.trace import Trace  # noqa: E402
from stance_jax.model import FullModel  # noqa: E402
from stance_jax.model.control import ClosedLoop, DelayedPD  # noqa: E402
from stance_jax.model.perturbation import lowpass_torque_noise  # noqa: E402
from stance_jax.simulate import sample_times, solve  # noqa: E402
from stance_jax.solver.settings import SolverSettings  # noqa: E402

TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": 400.0,
    "control_damping": 250.0,
    "control_delay": 0.15,
    "noise_corner_hz": 0.5,
    "noise_torque": 3.0,
    "measurement_noise": 1e-4,
}
"""Passive elastic 0.15 x 3129 = 469 N m/rad (0.73 m g h), K_p 400 N m/rad: total 869 N m/rad
(1.36 m g h)."""
PASSIVE_ELASTIC_AT_SCALE_1 = 3129.0  # N m/rad: static 2489 + 2 g-bar (thesis set)
TOTAL = PASSIVE_ELASTIC_AT_SCALE_1 * TRUTH["stiffness_scale"] + TRUTH["control_stiffness"]
START = DelayedPD(600.0, 200.0, 0.12)
"""The fit's start controller (the truth is not the start)."""
CONTROL_FREE = [ControlGain("stiffness"), ControlGain("damping"), ControlGain("delay")]
PRIOR = (0.15, 0.06)
"""The prior (mean, sd) of ``stiffness_scale`` in the fit where it is free."""
NOISE_RATE_HZ = 100.0
"""The noise torque's grid (exact OU samples, linearly interpolated; the solver steps to every
knot)."""
TRACE_RATE_HZ = 100.0


def simulate_traces(seeds, duration: float, rtol: float = 1e-4, atol: float = 1e-8):
    """Sway angles (rad) of the full model under ``DelayedPD`` at the truth, one per seed, from one
    vmapped solve; the solver steps to every knot of the noise torque
    (``diffrax.ClipStepSizeController``), which measured 2.3x fewer steps than stepping across the
    knots at rtol 1e-5 and 1/6 of its error (8e-7 rad over 60 s against rtol 1e-8).  White
    measurement noise of ``TRUTH["measurement_noise"]`` is added per seed (numpy, seeded)."""
    params = ParameterSpace([Scale("stiffness")]).apply(
        stance_jax.thesis_parameters(), jnp.array([TRUTH["stiffness_scale"]])
    )
    model = ClosedLoop(
        FullModel(),
        DelayedPD(TRUTH["control_stiffness"], TRUTH["control_damping"], TRUTH["control_delay"]),
    )
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)))
    torques = jax.vmap(
        lambda k: lowpass_torque_noise(
            k,
            duration,
            intensity=TRUTH["noise_torque"],
            corner_hz=TRUTH["noise_corner_hz"],
            sample_rate=NOISE_RATE_HZ,
        )
    )(keys)
    ts = sample_times(duration, TRACE_RATE_HZ)
    knots = jnp.arange(torques.values.shape[-1], dtype=jnp.float64) / NOISE_RATE_HZ
    alpha, steps, ok = _solve_seeds(
        model,
        params,
        model.initial_state(0.0, params),
        ts,
        knots,
        torques,
        rtol,
        atol,
        int(400 * duration) + 10_000,
    )
    if not bool(jnp.all(ok)):
        raise RuntimeError(
            f"the full-model solve failed for seeds {np.asarray(seeds)[~np.asarray(ok)]}"
        )
    traces = [
        Trace(
            np.asarray(ts),
            np.asarray(a)
            + TRUTH["measurement_noise"] * np.random.default_rng(seed).normal(size=len(ts)),
            f"full model under DelayedPD, seed {seed}",
        )
        for seed, a in zip(seeds, alpha)
    ]
    return params, traces, np.asarray(steps)


@eqx.filter_jit
def _solve_seeds(model, params, z0, ts, knots, torques, rtol, atol, max_steps):
    """``solve`` vmapped over the noise torques; the knots are traced (as a static constant XLA
    would spend seconds constant-folding diffrax's sort of them)."""
    with (
        warnings.catch_warnings()
    ):  # SolverSettings holds its controller as static; here it is built under jit
        warnings.filterwarnings("ignore", message="A JAX array is being set as static")
        controller = dfx.ClipStepSizeController(
            dfx.PIDController(rtol=rtol, atol=atol), step_ts=knots
        )
        settings = SolverSettings(
            model.default_settings.solver, stepsize_controller=controller, max_steps=max_steps
        )
    sol = jax.vmap(lambda torque: solve(model, params, z0, ts, torque, settings=settings))(torques)
    return sol.state[:, :, 0], sol.num_steps, sol.ok


def fit_traces(params, traces, prior: bool = False, method: str = "fisher"):
    """One vmapped stochastic fit of all traces: K_p, K_d, tau free (+ the nuisances), the corner
    known; the passive stiffness known, or free under :data:`PRIOR`; returns the names of the free
    quantities and the results.  ``method``: ``"fisher"``
    (``FisherScoring()``: with the passive stiffness known the information is well conditioned) or
    ``"bfgs"`` (the active fits' default ``optx.BFGS``, always used under the prior: Fisher scoring
    stalls on the near-singular information there)."""
    free = ([Scale("stiffness").with_prior(*PRIOR)] if prior else []) + CONTROL_FREE
    base = (
        stance_jax.thesis_parameters() if prior else params
    )  # stiffness_scale multiplies the base's stiffness
    return [q.name for q in free], fit_batch(
        traces,
        free,
        "stochastic",
        controller=START,
        base=base,
        noise_corner_hz=TRUTH["noise_corner_hz"],
        method=FisherScoring() if method == "fisher" and not prior else None,
    )


def seed_row(seed, result, free) -> dict:
    """Estimates, standard errors, 2-sigma coverage and the total-stiffness error of one fit."""
    names = free + ["noise_torque", "measurement_noise"]
    scale = result.estimates.get("stiffness_scale", TRUTH["stiffness_scale"])
    total = PASSIVE_ELASTIC_AT_SCALE_1 * scale + result.estimates["control_stiffness"]
    covered = {}
    for n in names:  # a fit that did not converge counts as a miss
        lo, hi = result.interval(n)
        covered[n] = bool(result.converged and lo <= TRUTH[n] <= hi)
    return {
        "seed": int(seed),
        "converged": bool(result.converged),
        "message": result.message,
        "estimates": {n: result.estimates[n] for n in names},
        "std_errors": {n: result.std_errors[n] for n in names},
        "covered_2sigma": covered,
        "total_stiffness_Nm_per_rad": total,
        "total_stiffness_relative_error": total / TOTAL - 1,
    }


def summary(rows, free) -> dict:
    names = free + ["noise_torque", "measurement_noise"]
    est = {n: np.array([r["estimates"][n] for r in rows]) for n in names}
    se = {n: np.array([r["std_errors"][n] for r in rows]) for n in names}
    err = np.array([r["total_stiffness_relative_error"] for r in rows])
    return {
        "seeds": len(rows),
        "converged": sum(r["converged"] for r in rows),
        "covered_2sigma": {n: sum(r["covered_2sigma"][n] for r in rows) for n in names},
        "mean": {n: float(est[n].mean()) for n in names},
        "sd": {n: float(est[n].std(ddof=1)) for n in names},
        "median_se": {n: float(np.median(se[n])) for n in names},
        "total_within_5_percent": int(np.sum(np.abs(err) < 0.05)),
        "total_max_abs_relative_error": float(np.abs(err).max()),
        "total_rms_relative_error": float(np.sqrt(np.mean(err**2))),
        "total_mean_relative_error": float(err.mean()),
    }


def table(s) -> str:
    units = {
        "stiffness_scale": "",
        "control_stiffness": " N m/rad",
        "control_damping": " N m s/rad",
        "control_delay": " s",
        "noise_torque": " N m s^0.5",
        "measurement_noise": " rad",
    }
    lines = [
        f"converged: {s['converged']} / {s['seeds']} (coverage counts a fit that did not converge "
        "as a miss)",
        "",
        "| group (truth) | 2-sigma covers truth | mean of estimates | SD of estimates | "
        "median s.e. |",
        "| --- | --- | --- | --- | --- |",
    ]
    for n, k in s["covered_2sigma"].items():
        lines.append(
            f"| `{n}` ({TRUTH[n]:g}{units[n]}) | {k} / {s['seeds']} | {s['mean'][n]:.4g} | "
            f"{s['sd'][n]:.3g} | {s['median_se'][n]:.3g} |"
        )
    lines.append(
        f"| total stiffness ({TOTAL:.0f} N m/rad) | within 5 %: {s['total_within_5_percent']} / "
        f"{s['seeds']} | mean error {100 * s['total_mean_relative_error']:+.2f} % | rms error "
        f"{100 * s['total_rms_relative_error']:.2f} % | max error "
        f"{100 * s['total_max_abs_relative_error']:.2f} % |"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0 .. N-1 (default 20)")
    parser.add_argument(
        "--duration", type=float, default=600.0, help="record length, s (default 600)"
    )
    parser.add_argument(
        "--rtol", type=float, default=1e-4, help="the solver's rtol (atol = 1e-4 rtol)"
    )
    parser.add_argument(
        "--prior",
        action="store_true",
        help="also fit the same traces with stiffness_scale free under the prior N(0.15, 0.06)",
    )
    parser.add_argument(
        "--method",
        choices=("fisher", "bfgs"),
        default="fisher",
        help="FisherScoring() (default) or the active fits' default optx.BFGS (the prior fit "
        "always uses BFGS)",
    )
    parser.add_argument("--json", type=pathlib.Path, help="write the results here")
    args = parser.parse_args(argv)
    if args.seeds < 1 or not args.duration > 0 or not args.rtol > 0:
        print(
            f"error: seeds = {args.seeds}, duration = {args.duration}, rtol = {args.rtol}: "
            "expected positive values",
            file=sys.stderr,
        )
        return 2
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    params, traces, steps = simulate_traces(seeds, args.duration, args.rtol, 1e-4 * args.rtol)
    wall = {"simulation": time.perf_counter() - t0}
    document = {"truth": TRUTH, "total_stiffness_Nm_per_rad": TOTAL}
    for prior in (False, True) if args.prior else (False,):
        t0 = time.perf_counter()
        free, results = fit_traces(params, traces, prior, args.method)
        wall["fit_prior" if prior else "fit"] = time.perf_counter() - t0
        rows = [seed_row(s, r, free) for s, r in zip(seeds, results)]
        s = summary(rows, free)
        print(
            ("stiffness_scale free, prior N(0.15, 0.06)" if prior else "passive stiffness known")
            + ":"
        )
        print(table(s))
        part = {
            "summary": s,
            "seeds": rows,
            "free": free + ["noise_torque", "measurement_noise"],
            "priors": {"stiffness_scale": PRIOR} if prior else {},
        }
        document |= {"prior_fit": part} if prior else part
    print(
        f"wall times (s): {', '.join(f'{k} {v:.0f}' for k, v in wall.items())}; "
        f"{int(steps.max())} solver steps per seed at most"
    )
    if args.json is not None:
        document |= {
            "settings": {
                "seeds": seeds,
                "duration_s": args.duration,
                "trace_rate_Hz": TRACE_RATE_HZ,
                "noise_rate_Hz": NOISE_RATE_HZ,
                "solver": settings_of(args.rtol),
                "fixed": {
                    "noise_corner_hz": TRUTH["noise_corner_hz"],
                    "stiffness_scale": TRUTH["stiffness_scale"],
                },
                "start": START.describe(),
                "method": args.method,
                "method_prior_fit": "bfgs",
                "likelihood_sample_rate_Hz": results[0].options["likelihood_sample_rate_Hz"],
            },
            "solver_steps_per_seed": steps.tolist(),
            "wall_s": wall,
            "machine": {
                "platform": platform.platform(),
                "processor": platform.processor() or platform.machine(),
                "cpu_count": os.cpu_count(),
                "jax": jax.__version__,
                "device": str(jax.devices()[0]),
            },
        }
        args.json.write_text(json.dumps(document, indent=1) + "\n")
    return 0


def settings_of(rtol: float) -> dict:
    return {
        "name": "rodas5-lu (ClosedLoop default)",
        "rtol": rtol,
        "atol": 1e-4 * rtol,
        "step_to_noise_knots": True,
    }


if __name__ == "__main__":
    sys.exit(main())
