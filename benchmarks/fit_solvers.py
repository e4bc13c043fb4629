"""Fit solvers against each other, in one process: Fisher scoring, optimistix and optax on the same
fits.

Two problems, each fitted by every solver with ``fit.fit(objective, free, solver)`` (the fit API of
``docs/fitting.md``):

* ``release``: the README quick-start trace (``sample_release.csv``, a release response),
  quasi-static model, free stiffness_scale, damping_scale and the nuisance alpha0, the objective's
  default max_steps;
* ``active``: the README's active fit of the force-plate recording ``control_1_trial_0`` of
  ../shared/data (skipped where it is absent): closed loop of the quasi-static model under the
  default delayed PD, 5 Hz, free stiffness_scale (passive-stiffness prior, started at its mean),
  K_p, K_d, tau (and the noise nuisances the objective adds), max_steps 2000.

Solvers: the objective's default (``solver=None``: Fisher scoring for the release, BFGS for the
active fit), ``fit.FisherScoring()``, ``optx.BFGS(rtol=1e-8, atol=1e-3)``,
``fit.levenberg_marquardt()`` (release only: a least-squares solver), ``optax.sgd(0.5)``,
``optax.sgd(0.3, momentum=0.5)`` and ``optax.adam(0.1)`` (optax steps in coordinates whitened by the
Fisher information at the current point: learning rates are in standard errors).  For each: the wall
time of a first call (JAX's caches cleared before it with ``jax.clear_caches()``, so it includes
every compilation, as in a fresh process) and of a second identical call (warm), the iterations,
whether it converged, and each estimate with its distance from the default solver's estimate in the
default's standard errors.  Ratios are against the default solver.  Prints markdown tables and
writes ``benchmarks/fit_solvers.json`` (not with ``--quick``).

    python benchmarks/fit_solvers.py [--quick]    # --quick: the release problem only
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import argparse
import json
import pathlib
import platform
import subprocess
import sys
import time
import traceback

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
FORCEPLATE = HERE.parent.parent / "shared" / "data" / "forceplate" / "control_1_trial_0.tsv"
BFGS = "optx.BFGS(rtol=1e-8, atol=1e-3)"


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def cpu_model() -> str:
    try:
        lines = pathlib.Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    fields = {
        k.strip(): v.strip() for k, v in (line.split(":", 1) for line in lines if ":" in line)
    }
    return fields.get("model name", platform.machine())


def lscpu_head() -> list[str]:
    try:
        return subprocess.run(
            ["lscpu"], capture_output=True, text=True, check=True
        ).stdout.splitlines()[:10]
    except (OSError, subprocess.CalledProcessError):
        return []


def solvers(problem: str) -> dict:
    """The solver values by label, built once (the warm call reuses the first call's value)."""
    import optax
    import optimistix as optx

    import fit

    default = "FisherScoring()" if problem == "release" else BFGS
    out = {
        f"default ({default})": None,
        "fit.FisherScoring()": fit.FisherScoring(),
        BFGS: optx.BFGS(rtol=1e-8, atol=1e-3),
    }
    if problem == "release":
        out["fit.levenberg_marquardt()"] = fit.levenberg_marquardt()
    out |= {
        "optax.sgd(0.5)": optax.sgd(0.5),
        "optax.sgd(0.3, momentum=0.5)": optax.sgd(0.3, momentum=0.5),
        "optax.adam(0.1)": optax.adam(0.1),
    }
    return out


def release_problem():
    import fit
    from stance_jax.io import read_trace
    from stance_jax.model import QuasiStaticModel
    from stance_jax.model.params import data_file

    trace = read_trace(data_file("sample_release.csv"))
    objective = fit.TrajectoryObjective.from_trace(trace, model=QuasiStaticModel())
    free = [fit.Scale("stiffness"), fit.Scale("damping"), fit.Nuisance("alpha0")]
    return lambda solver: fit.fit(objective, free, solver)


def active_problem():
    import fit
    from stance_jax.io import read_trace
    from stance_jax.model import DEFAULT_PD, ClosedLoop, QuasiStaticModel

    trace = read_trace(FORCEPLATE, format="forceplate")
    objective = fit.StochasticObjective.from_trace(
        trace, model=ClosedLoop(QuasiStaticModel(), DEFAULT_PD), sample_rate=5.0
    )
    prior = fit.Normal(*fit.passive_stiffness_prior(objective.base))
    free = [
        fit.Scale("stiffness", prior=prior),
        fit.ControlGain("stiffness"),
        fit.ControlGain("damping"),
        fit.ControlGain("delay"),
    ]
    return lambda solver: fit.fit(
        objective, free, solver, start={"stiffness_scale": prior.mean}, max_steps=2000
    )


def timed(run, solver):
    start = time.perf_counter()
    result = run(solver)
    return result, time.perf_counter() - start


def measure(problem: str, run) -> list[dict]:
    rows = []
    for label, solver in solvers(problem).items():
        row = {"solver": label}
        try:
            jax.clear_caches()
            first, cold = timed(run, solver)
            second, warm = timed(run, solver)
        except Exception:  # noqa: BLE001 (a solver that fails is a result; the others still run)
            row["error"] = traceback.format_exc()
            log(f"{problem} {label}: ERROR\n{row['error']}")
            rows.append(row)
            continue
        same = second.estimates == first.estimates and second.iterations == first.iterations
        row |= {
            "cold_s": cold,
            "warm_s": warm,
            "iterations": first.iterations,
            "converged": first.converged,
            "message": first.message,
            "method": first.options.get("method"),
            "objective_value": first.objective_value,
            "newton_decrement": first.newton_decrement,
            "estimates": first.estimates,
            "std_errors": first.std_errors,
            "second_call_identical": same,
        }
        log(
            f"{problem} {label}: cold {cold:.1f} s, warm {warm:.1f} s, {first.iterations} "
            f"iterations, converged {first.converged} ({first.message})"
        )
        rows.append(row)
    reference = rows[0]
    if "error" in reference:
        return rows
    for row in rows:
        if "error" in row:
            continue
        row["distance_se"] = {
            k: abs(v - reference["estimates"][k]) / reference["std_errors"][k]
            for k, v in row["estimates"].items()
        }
        row["max_distance_se"] = max(row["distance_se"].values())
        row["warm_ratio"] = row["warm_s"] / reference["warm_s"]
        row["cold_ratio"] = row["cold_s"] / reference["cold_s"]
        row["iteration_ratio"] = row["iterations"] / max(reference["iterations"], 1)
        row["objective_minus_default"] = row["objective_value"] - reference["objective_value"]
    return rows


def markdown(problem: str, rows: list[dict]) -> str:
    names = next((list(r["estimates"]) for r in rows if "estimates" in r), [])
    head = (
        "| solver | cold (s) | warm (s) | warm / default | iterations | iterations / default | "
        "converged | "
        + " | ".join(f"{n} (distance, s.e.)" for n in names)
        + " | objective - default |"
    )
    lines = [f"**{problem}**", "", head, "|" + " --- |" * (head.count("|") - 1)]
    for r in rows:
        if "error" in r:
            last = r["error"].strip().splitlines()[-1]
            lines.append(f"| {r['solver']} | error: `{last}` |" + " |" * (head.count("|") - 3))
            continue
        cells = [
            r["solver"],
            f"{r['cold_s']:.1f}",
            f"{r['warm_s']:.2f}",
            f"{r.get('warm_ratio', np.nan):.2f}",
            str(r["iterations"]),
            f"{r.get('iteration_ratio', np.nan):.2f}",
            "yes" if r["converged"] else f"**no** ({r['message']})",
        ]
        cells += [
            f"{r['estimates'][n]:.4g} ({r['distance_se'][n]:.2f})"
            if "distance_se" in r
            else f"{r['estimates'][n]:.4g}"
            for n in names
        ]
        cells.append(f"{r.get('objective_minus_default', np.nan):.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the release problem only")
    args = parser.parse_args(argv)
    import optax
    import optimistix as optx

    out = {
        "finished": None,
        "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "command": "python benchmarks/fit_solvers.py" + (" --quick" if args.quick else ""),
        "machine": {
            "platform": platform.platform(),
            "cpu_model": cpu_model(),
            "nproc": os.cpu_count(),
            "lscpu": lscpu_head(),
            "load_average_start": os.getloadavg(),
            "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
        },
        "versions": {
            "jax": jax.__version__,
            "optax": optax.__version__,
            "optimistix": optx.__version__,
        },
        "problems": {},
        "skipped": {},
    }
    problems = {"release": release_problem}
    if not args.quick:
        if FORCEPLATE.is_file():
            problems["active"] = active_problem
        else:
            out["skipped"]["active"] = (
                f"{FORCEPLATE} is absent (the recordings are not part of this repository)"
            )
            log(f"active: skipped, {out['skipped']['active']}")
    for name, make in problems.items():
        out["problems"][name] = measure(name, make())
    out["machine"]["load_average_end"] = os.getloadavg()
    out["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    if not args.quick:
        (HERE / "fit_solvers.json").write_text(json.dumps(out, indent=1, default=float) + "\n")
    print("\n\n".join(markdown(name, rows) for name, rows in out["problems"].items()))


if __name__ == "__main__":
    main()
