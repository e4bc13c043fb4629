"""The experiment design verified by simulation: the standard errors that
``fit.design`` predicts for a designed and for a flat multisine, against the spread of fits to
traces of the nonlinear FULL model.

Per kind (external torque; surface tilt with ``--kinds torque,surface``) the truth is that of
``benchmarks/perturbed_recovery.py`` (passive elastic 0.15 x the thesis set = 0.733 m g h, K_p
400 N m/rad, K_d 250 N m s/rad, tau 0.15 s, W_P 0.7, W_V 0.2) stated as a
``fit.design.Truth`` with the default quiet sway (0.23 deg rms, which sets the design's WHITE
torque noise) and 1e-4 rad measurement noise.  Two stimuli, each under the same
``Constraints(sway_rms=0.5 deg, stimulus_rms=30 N m)`` (a tilt: 2 deg rms): the design,
``fit.design.design(experiment(truth), kind, limits, duration_s=D)`` (A-optimal for the passive
stiffness), and the flat 0.05-3 Hz multisine, ``Multisine.design(20.0, 0.05, 3.0)`` scaled by
``fit.design.assess`` onto the same limits; each with the predicted standard errors
(``Assessment.std_errors``) of the passive stiffness (m g h), K_p, K_d and tau (and W_P under a
tilt).

Each experiment is simulated for ``--seeds`` seeds by ``perturbed_recovery.simulate_traces``
(the full model under ``DelayedPD`` at the design's truth, one vmapped diffrax solve, WHITE torque
noise of the design's intensity ``experiment.value("noise_torque")`` on a 100 Hz grid
(``white_torque_noise``: flat to well above the 3 Hz band), 1e-4 rad white measurement noise,
100 Hz samples) and fitted by ``perturbed_recovery.fit_traces`` (``fit.fit_batch``, the
known-input likelihood at 10 Hz with white torque noise, as the design's; free
``Scale("stiffness", prior=Flat())``, K_p, K_d, tau, W_P under a tilt, and the nuisances; Fisher
scoring).  Per quantity it reports the predicted standard error, the empirical SD of the
converged seeds' estimates (the passive stiffness from the results' ``derived``, m g h), their
ratio with its 95 % chi-square interval, and the mean of the fits' own standard errors; it prints
a markdown table and writes ``benchmarks/design_verification.json`` (whole or not at all, after
each kind).  The cases run in ``--jobs`` spawned processes (one thread each).

    python benchmarks/design_verification.py --seeds 20 --duration 180 --jobs 2
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import math
import multiprocessing
import os
import pathlib
import platform
import subprocess
import sys
import time

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
if "--xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import scipy.stats  # noqa: E402

import perturbed_recovery as pr  # noqa: E402  (as it: x64, synchronous dispatch)
from fit import ControlGain, Flat, Scale  # noqa: E402
from fit.design import Constraints, Truth, assess, design, experiment  # noqa: E402
from stance_jax.stimulus import ExternalTorque, Multisine, SurfaceTilt  # noqa: E402

KINDS = {
    "torque": (ExternalTorque, Constraints(math.radians(0.5), stimulus_rms=30.0), "N m"),
    "surface": (SurfaceTilt, Constraints(math.radians(0.5), stimulus_rms=math.radians(2.0)), "rad"),
}
"""Per kind: the stimulus kind, the laboratory's limits (0.5 deg rms forced sway; 30 N m rms of
torque, 2 deg rms of tilt) and the stimulus' unit."""
STIMULI = ("designed", "flat")
QUANTITIES = {
    "passive_stiffness": ("passive elastic stiffness", "m g h"),
    "control_stiffness": ("K_p", "N m/rad"),
    "control_damping": ("K_d", "N m s/rad"),
    "control_delay": ("tau", "s"),
    "proprioceptive_weight": ("W_P", ""),
}
"""The compared quantities (the design's target names), their labels and the units of the
table (the design states K_p in m g h; it is converted)."""
FIT_NAMES = {
    "control_stiffness": "control_stiffness",
    "control_damping": "control_damping",
    "control_delay": "control_delay",
    "proprioceptive_weight": "control_proprioceptive_weight",
}
TOLERANCE = 0.25
"""Issue 24: empirical SDs within 25 % of the predicted standard errors."""


def design_truth() -> Truth:
    """``perturbed_recovery``'s truth as a design ``Truth`` (stiffnesses in m g h), with the
    default quiet sway and 1e-4 rad measurement noise."""
    _, mgh, passive = pr.truth_params()
    return Truth(
        passive_stiffness_mgh=passive,
        control_stiffness_mgh=pr.TRUTH["control_stiffness"] / mgh,
        control_damping=pr.TRUTH["control_damping"],
        control_delay=pr.TRUTH["control_delay"],
        proprioceptive_weight=pr.TRUTH["control_proprioceptive_weight"],
        visual_weight=pr.TRUTH["control_visual_weight"],
        measurement_noise=1e-4,
    )


def simulation_truth(exp) -> dict:
    """The design experiment's values as ``perturbed_recovery``'s truth dict, white noise (no
    corner)."""
    names = (
        "stiffness_scale",
        "control_stiffness",
        "control_damping",
        "control_delay",
        "control_proprioceptive_weight",
        "control_visual_weight",
        "noise_torque",
        "measurement_noise",
    )
    return {n: float(exp.value(n)) for n in names} | {"noise_corner_hz": None}


def free_of(kind_name: str) -> list:
    weight = [ControlGain("proprioceptive_weight")] if kind_name == "surface" else []
    return [
        Scale("stiffness", prior=Flat()),
        ControlGain("stiffness"),
        ControlGain("damping"),
        ControlGain("delay"),
    ] + weight


def quantities_of(kind_name: str) -> list[str]:
    return list(QUANTITIES)[: 5 if kind_name == "surface" else 4]


def describe_assessment(a, mgh: float, kind_name: str) -> dict:
    """An assessment's signal, sizes and predicted standard errors (K_p in N m/rad too)."""
    s = a.signal
    se = {q: a.std_errors[q] for q in quantities_of(kind_name)}
    return {
        "signal": {
            "period_s": float(s.period_s),
            "harmonics": [int(m) for m in s.harmonics],
            "amplitudes": np.asarray(s.amplitudes).tolist(),
            "phases": np.asarray(s.phases).tolist(),
        },
        "predicted_std_errors": se,
        "predicted_std_errors_table_units": {
            q: v * (mgh if q == "control_stiffness" else 1.0) for q, v in se.items()
        },
        "sway_rms_deg": math.degrees(a.sway_rms),
        "sway_peak_deg": math.degrees(a.sway_peak),
        "stimulus_rms": a.stimulus_rms,
        "stimulus_peak": a.stimulus_peak,
        "crest_factor": a.crest_factor,
        "binding": a.binding,
    }


def run_case(kind_name: str, which: str, signal: dict, truth: dict, seeds, duration: float):
    """Simulate and fit one experiment (in a worker process): the rows of
    ``perturbed_recovery.seed_row``, the free names, the solver steps and the wall times."""
    kind = KINDS[kind_name][0]
    stimulus = kind(
        Multisine(
            signal["period_s"],
            tuple(signal["harmonics"]),
            np.asarray(signal["amplitudes"]),
            np.asarray(signal["phases"]),
        )
    )
    _, _, passive = pr.truth_params(truth)
    t0 = time.perf_counter()
    traces, steps = pr.simulate_traces(
        stimulus, truth, seeds, duration, f"{which} {kind_name} multisine"
    )
    wall = {"simulation": time.perf_counter() - t0}
    t0 = time.perf_counter()
    names, results = pr.fit_traces(traces, free_of(kind_name), truth)
    wall["fit"] = time.perf_counter() - t0
    rows = [pr.seed_row(s, r, names, passive, truth) for s, r in zip(seeds, results)]
    return {"rows": rows, "free": names, "solver_steps_per_seed": steps.tolist(), "wall_s": wall}


def compare(case: dict, predicted: dict, kind_name: str) -> dict:
    """Per quantity, over the converged seeds: the predicted SE, the empirical SD (ddof 1), their
    ratio with its 95 % chi-square interval (a normal estimator at the predicted SE), the mean
    and median of the fits' own SEs, and the mean error (table units)."""
    rows = [r for r in case["rows"] if r["converged"]]
    n = len(rows)
    out = {}
    for q in quantities_of(kind_name):
        if q == "passive_stiffness":
            est = np.array([r["passive_mgh"] for r in rows])
            se = np.array([r["passive_se_mgh"] for r in rows])
            truth = case["passive_truth_mgh"]
        else:
            est = np.array([r["estimates"][FIT_NAMES[q]] for r in rows])
            se = np.array([r["std_errors"][FIT_NAMES[q]] for r in rows])
            truth = case["truth"][FIT_NAMES[q]]
        sd = float(est.std(ddof=1)) if n > 1 else math.nan
        p = predicted[q]
        lo, hi = (
            (math.sqrt(scipy.stats.chi2.ppf(x, n - 1) / (n - 1)) for x in (0.025, 0.975))
            if n > 1
            else (math.nan, math.nan)
        )
        out[q] = {
            "predicted_se": p,
            "empirical_sd": sd,
            "ratio": sd / p,
            "ratio_95_interval_if_exact": [lo, hi],
            "within_25_percent": bool(abs(sd / p - 1) <= TOLERANCE),
            "mean_fitted_se": float(se.mean()),
            "median_fitted_se": float(np.median(se)),
            "mean_error": float(est.mean() - truth),
            "rmse": float(np.sqrt(np.mean((est - truth) ** 2))),
            "seeds": n,
        }
    return out


def table(kind_name: str, results: dict) -> str:
    lines = [
        "| stimulus | quantity (unit) | predicted SE | empirical SD | SD / predicted | "
        "mean fitted SE | mean error | converged |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for which in STIMULI:
        r = results[which]
        for q, c in r["comparison"].items():
            label, unit = QUANTITIES[q]
            lines.append(
                f"| {which} | {label}{f' ({unit})' if unit else ''} | {c['predicted_se']:.3g} | "
                f"{c['empirical_sd']:.3g} | **{c['ratio']:.2f}** | {c['mean_fitted_se']:.3g} | "
                f"{c['mean_error']:+.3g} | {c['seeds']} / {len(r['seeds'])} |"
            )
    n = r["comparison"]["passive_stiffness"]["seeds"]
    lo, hi = r["comparison"]["passive_stiffness"]["ratio_95_interval_if_exact"]
    within = scipy.stats.chi2.cdf((n - 1) * (1 + TOLERANCE) ** 2, n - 1) - scipy.stats.chi2.cdf(
        (n - 1) * (1 - TOLERANCE) ** 2, n - 1
    )
    lines.append(
        f"\nWere the predicted SE exact (normal estimates, {n} seeds), SD / predicted would fall "
        f"in [{lo:.2f}, {hi:.2f}] with 95 % probability, and within {TOLERANCE:.0%} with "
        f"probability {within:.2f}."
    )
    return "\n".join(lines)


def _machine() -> dict:
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": load,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
    }


def _git() -> dict:
    """The commit, and the uncommitted changes of the code this benchmark runs."""
    root = pathlib.Path(__file__).resolve().parent.parent

    def git(*args):
        try:
            return subprocess.run(
                ["git", *args], cwd=root, capture_output=True, text=True, timeout=30
            ).stdout.rstrip()
        except (OSError, subprocess.SubprocessError):
            return None

    return {
        "head": git("rev-parse", "HEAD"),
        "modified": (
            git("status", "--porcelain", "--", "fit", "stance_jax", "benchmarks") or ""
        ).splitlines(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0 .. N-1 (default 20)")
    parser.add_argument(
        "--duration",
        type=float,
        default=180.0,
        help="record length, s, a whole number of the 20 s period (default 180)",
    )
    parser.add_argument(
        "--kinds", default="torque", help="comma-separated, of torque,surface (default torque)"
    )
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument(
        "--json",
        type=pathlib.Path,
        default=pathlib.Path(__file__).with_name("design_verification.json"),
        help="write the results here (default benchmarks/design_verification.json)",
    )
    args = parser.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    periods = args.duration / 20.0
    if (
        args.seeds < 2
        or args.jobs < 1
        or not (periods >= 1 and abs(periods - round(periods)) < 1e-9)
        or not kinds
        or not set(kinds) <= set(KINDS)
    ):
        print(
            f"error: seeds = {args.seeds}, jobs = {args.jobs}, duration = {args.duration}, kinds "
            f"= {kinds}: expected >= 2 seeds, >= 1 job, a whole number of 20 s and kinds among "
            f"{sorted(KINDS)}",
            file=sys.stderr,
        )
        return 2
    started = time.perf_counter()
    seeds = list(range(args.seeds))
    truth = design_truth()
    exp = experiment(truth)
    sim = simulation_truth(exp)
    _, mgh, passive = pr.truth_params(sim)
    document = {
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": _machine(),
        "git": _git(),
        "design_truth": {k: float(getattr(truth, k)) for k in Truth.__dataclass_fields__},
        "simulation_truth": sim,
        "passive_elastic_mgh": passive,
        "mgh_Nm_per_rad": mgh,
        "settings": {
            "seeds": seeds,
            "duration_s": args.duration,
            "jobs": args.jobs,
            "torque_noise": "white (white_torque_noise, intensity "
            f"experiment.value('noise_torque'), {pr.NOISE_RATE_HZ:g} Hz grid, linear "
            "interpolation)",
            "measurement_noise_rad": sim["measurement_noise"],
            "trace_rate_Hz": pr.TRACE_RATE_HZ,
            "solver": "rodas5-lu (ClosedLoop default), rtol 1e-4, atol 1e-8, stepping to the "
            "noise knots",
            "fit": "fit_batch, known-input stochastic likelihood (quasi-static closed loop, white "
            "noise, 10 Hz), FisherScoring()",
            "start": pr.START.describe(),
            "constraints": {
                k: {
                    "sway_rms_deg": 0.5,
                    "stimulus_rms": KINDS[k][1].stimulus_rms,
                    "stimulus_unit": KINDS[k][2],
                }
                for k in kinds
            },
            "design": "fit.design.design(experiment(truth), kind, limits, duration_s=D) "
            "(A-optimal, passive_stiffness; 20 s period, odd lines 0.05-3 Hz)",
            "flat": "fit.design.assess(experiment(truth), kind, "
            "Multisine.design(20.0, 0.05, 3.0), limits, D)",
            "tolerance": TOLERANCE,
        },
        "kinds": {},
    }
    cases = []
    for kind_name in kinds:
        kind, limits, _ = KINDS[kind_name]
        t0 = time.perf_counter()
        d = design(exp, kind, limits, duration_s=args.duration)
        flat = assess(exp, kind, Multisine.design(20.0, 0.05, 3.0), limits, args.duration)
        entry = {
            "design_converged": d.converged,
            "design_start_criteria": list(d.start_criteria),
            "design_wall_s": time.perf_counter() - t0,
        }
        for which, a in zip(STIMULI, (d.assessment, flat)):
            entry[which] = describe_assessment(a, mgh, kind_name)
            cases.append((kind_name, which))
        document["kinds"][kind_name] = entry
        print(
            f"{kind_name}: designed SE(passive) {d.assessment.std_errors['passive_stiffness']:.4f}"
            f" m g h, flat {flat.std_errors['passive_stiffness']:.4f} (design "
            f"{entry['design_wall_s']:.0f} s, converged {d.converged})",
            flush=True,
        )
    done: dict[str, set] = {k: set() for k in kinds}
    context = multiprocessing.get_context("spawn")  # JAX is multithreaded: no fork
    with concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=context) as pool:
        futures = {
            pool.submit(
                run_case,
                k,
                w,
                document["kinds"][k][w]["signal"],
                sim,
                seeds,
                args.duration,
            ): (k, w)
            for k, w in cases
        }
        for future in concurrent.futures.as_completed(futures):
            kind_name, which = futures[future]
            case = future.result() | {"truth": sim, "passive_truth_mgh": passive}
            entry = document["kinds"][kind_name][which]
            comparison = compare(case, entry["predicted_std_errors_table_units"], kind_name)
            entry.update(
                {
                    "comparison": comparison,
                    "converged": sum(r["converged"] for r in case["rows"]),
                    "free": case["free"],
                    "seeds": case["rows"],
                    "solver_steps_per_seed": case["solver_steps_per_seed"],
                    "wall_s": case["wall_s"],
                }
            )
            print(
                f"{kind_name} {which}: simulation {case['wall_s']['simulation']:.0f} s, fit "
                f"{case['wall_s']['fit']:.0f} s, converged {entry['converged']} / {len(seeds)}",
                flush=True,
            )
            done[kind_name].add(which)
            if done[kind_name] == set(STIMULI):
                print(f"\n{kind_name}, {args.duration:g} s, {len(seeds)} seeds:")
                print(table(kind_name, document["kinds"][kind_name]), flush=True)
                finished = [k for k in kinds if done[k] == set(STIMULI)]
                pr._write(  # the kinds done so far: an interrupted run keeps them
                    args.json,
                    document
                    | {
                        "kinds": {k: document["kinds"][k] for k in finished},
                        "kinds_done": finished,
                        "wall_s": time.perf_counter() - started,
                    },
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
