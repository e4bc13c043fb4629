"""What a fixed step buys a vmapped sweep: a probe of ExpRK4 at fixed steps,
and ExpAB2, the fixed-step method that ships, at four step lengths.

    python benchmarks/fixed_step_sweep.py [--quick]

``ExpRK4`` evaluates its phi-functions at every step, because every step has its own length; with
one fixed step per trajectory they can be evaluated once, in ``init``, which is what an
ETD2 scheme does.  ``FixedStepExpRK4`` below is that variant (``diffrax.ConstantStepSize``; it
has no error control: its error is measured here against Rodas5 at rtol 1e-10).  ``ExpAB2``
(``stance_jax.solver``) is that scheme made a solver: one right-hand side per step, an error
estimate and a fallback; its step is a whole number of sample intervals, so it runs at 100 Hz only.
Timed in one process on the benchmark's sweep (the thesis set, stiffness 0.6-1.4, 100 s from 0.01
rad, ``jax.vmap`` over a jitted ``solve``), interleaved with the adaptive default at the sweep
case's tolerance (rtol 3e-4) and serial CVODES at its own (rtol 1e-6), at 100 Hz output (the
benchmark's) and 1 Hz (what the output costs).  Results: ``benchmarks/fixed_step_sweep.json``;
discussed in ``docs/benchmarks.md`` ("What bounds the sweep").
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from run import ALPHA0, FULL, HERE, block, cpu_model, interleaved, log, make_runner
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import sample_times, solve
from stance_jax.solver import ExpAB2, ExpRK4, SolverSettings
from stance_jax.solver.exponential import _FRACTIONS, split_phi_functions
from stance_jax.solver.exponential_adams import step_count

ADAPTIVE_RTOL = 3e-4
"""The sweep case's ExpRK4 tolerance of the full run (its fastest with a sim-case error under 1e-5
rad)."""
CVODES_RTOL = 1e-6
"""The sweep case's CVODES tolerance, chosen the same way."""


class FixedStepExpRK4(ExpRK4):
    """ExpRK4 whose phi-functions are evaluated once, for steps of ``step_size`` (only such
    steps)."""

    step_size: float = eqx.field(static=True, default=0.2)

    def init(self, terms, t0, t1, y0, args):
        lin = super().init(terms, t0, t1, y0, args)
        h_lam = jnp.concatenate([c * self.step_size * lin.lam for c in _FRACTIONS], axis=1)
        return lin, split_phi_functions(h_lam)

    def propagators(self, solver_state, h):
        return solver_state


def batched(settings, ts, params):
    """Jitted ``scales -> (alpha (points, samples), steps, ok)`` over the stiffness scales."""

    @jax.jit
    @jax.vmap
    def run(scale):
        p = params.scaled(scale, 1.0)
        sol = solve(FULL, p, FULL.initial_state(ALPHA0, p), ts, settings=settings)
        return sol.alpha, sol.num_steps, sol.ok

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="64 points instead of 256")
    args = parser.parse_args()
    params = thesis_parameters()
    points = 64 if args.quick else 256
    scales = jnp.asarray(np.linspace(0.6, 1.4, points))
    checked = np.linspace(0, points - 1, 8).round().astype(int)
    solvers = {
        "adaptive ExpRK4, rtol 3e-4": SolverSettings(
            ExpRK4(), rtol=ADAPTIVE_RTOL, atol=ADAPTIVE_RTOL * 1e-3
        )
    }
    for step in (0.1, 0.2):
        solvers[f"fixed-step ExpRK4, {step:g} s"] = SolverSettings(
            FixedStepExpRK4(step_size=step),
            stepsize_controller=dfx.ConstantStepSize(),
            dt0=step,
            adjoint=dfx.ForwardMode(),
        )
    rows = []
    for rate in (100.0, 1.0):
        ts = sample_times(100.0, rate)
        if rate == 100.0:
            solvers.update(
                {f"ExpAB2, {s * 10} ms": ExpAB2(samples_per_step=s) for s in (2, 4, 5, 8)}
            )
        else:
            solvers = {
                name: settings
                for name, settings in solvers.items()
                if not name.startswith("ExpAB2")
            }
        log(f"{rate:g} Hz: references (Rodas5, rtol 1e-10) and compiling ...")
        reference = {
            i: make_runner("jax-rodas5", 1e-10, params.scaled(float(scales[i]), 1.0), ts)()
            for i in checked
        }
        cvodes = {
            i: make_runner(
                "cvodes", CVODES_RTOL, params.scaled(float(scales[i]), 1.0), np.asarray(ts)
            )
            for i in checked
        }
        runs = {name: batched(settings, ts, params) for name, settings in solvers.items()}
        outputs = {name: block(run(scales)) for name, run in runs.items()}
        tasks = {name: (lambda run=run: block(run(scales))) for name, run in runs.items()}
        tasks["cvodes"] = lambda: [cvodes[i]() for i in checked]
        times = interleaved(tasks, 3)
        cvodes_rate = len(checked) / times["cvodes"]
        errors = {"cvodes": max(float(np.abs(cvodes[i]() - reference[i]).max()) for i in checked)}
        for name, (alpha, steps, ok) in outputs.items():
            if not bool(np.all(ok)):
                raise RuntimeError(f"{name} at {rate:g} Hz: a solve failed")
            errors[name] = max(
                float(np.abs(np.asarray(alpha[i]) - reference[i]).max()) for i in checked
            )
            settings = solvers[name]
            kept = {}  # ExpAB2: points whose fixed-step solve was trusted
            if isinstance(settings, ExpAB2):
                fixed = step_count(len(ts), settings.samples_per_step)
                kept = {"fixed_step_kept": int(np.sum(np.asarray(steps) == fixed))}
            rows.append(
                dict(
                    output_hz=rate,
                    solver=name,
                    points_per_s=points / times[name],
                    speedup_vs_cvodes=points / times[name] / cvodes_rate,
                    max_steps=int(np.max(steps)),
                    us_per_point_step=times[name] / points / int(np.max(steps)) * 1e6,
                    max_error_rad=errors[name],
                    **kept,
                )
            )
        rows.append(
            dict(
                output_hz=rate,
                solver="CVODES (serial), rtol 1e-6",
                points_per_s=cvodes_rate,
                speedup_vs_cvodes=1.0,
                max_error_rad=errors["cvodes"],
            )
        )
        for row in rows[-len(solvers) - 1 :]:
            log(json.dumps(row))
    out = dict(
        points=points,
        stiffness_scale=[0.6, 1.4],
        duration_s=100.0,
        error_checked_at_points=len(checked),
        machine=dict(platform=platform.platform(), cpu_model=cpu_model(), cpus=os.cpu_count()),
        jax=jax.__version__,
        finished=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        rows=rows,
    )
    (HERE / "fixed_step_sweep.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
