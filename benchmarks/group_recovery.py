"""A known group difference recovered through the whole pipeline, and the sampler's calibration.

``--full``: two groups of ``--subjects`` subjects x ``--trials`` trials of 60 s closed-loop
sway (exact samples of the linear SDE under delayed PD feedback at 20 Hz), the second group's
delay ``--difference`` s longer (0.18 s against 0.21 s by default; between subjects 15 % on the
log scale, between trials 8 %, the other gains shared); every trace fitted as ``stance fit-group``
fits it (one ``fit.fit_batch``), then :func:`fit.hierarchy.compare_groups`.  Writes
``benchmarks/group_recovery.json``: the difference's interval against the truth and zero, the
per-trial against the shrunk error of the subjects' delays.

``--calibration N``: the coverage of the 95 % intervals of the difference over N simulated sets of
per-trial estimates (the model's second stage, as tests/test_hierarchy.py simulates them), NUTS
against the plug-in (empirical Bayes) interval at the posterior mode, where the hyperparameters'
uncertainty is left out.

    python benchmarks/group_recovery.py --full [--subjects 20] [--trials 3]
    python benchmarks/group_recovery.py --calibration 40
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import argparse
import json
import math
import pathlib
import platform
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": 400.0,
    "control_damping": 250.0,
    "noise_torque": 3.0,
    "measurement_noise": 1e-4,
}
"""The gains every subject shares (batch_fit.py's truth); the delay varies."""
DELAY_S = 0.18
BETWEEN_SUBJECTS, BETWEEN_TRIALS = 0.15, 0.08
DT, SECONDS = 0.05, 60.0


def delays(rng, subjects: int, trials: int, difference: float):
    """``{(group, subject): [delay of each trial]}`` and the subjects' own (log-normal) delays."""
    out, own = {}, {}
    for group, mean in (("controls", DELAY_S), ("patients", DELAY_S + difference)):
        for s in range(subjects):
            theta = math.log(mean) + BETWEEN_SUBJECTS * rng.standard_normal()
            own[(group, f"{group}_{s}")] = math.exp(theta)
            out[(group, f"{group}_{s}")] = [
                math.exp(theta + BETWEEN_TRIALS * rng.standard_normal()) for _ in range(trials)
            ]
    return out, own


def closed_loop_trace(objective, free, delay: float, seed: int, source: str):
    """60 s of exact samples of the closed loop at ``delay`` (the filter's own discretisation)."""
    import jax.numpy as jnp

    from fit.kalman import discretise
    from stance_jax.io.trace import Trace

    v = jnp.asarray([TRUTH.get(q.name, delay) for q in free])
    Ad, Qd = (np.asarray(x) for x in discretise(objective.sde(v), TRUTH["noise_torque"], DT))
    w, V = np.linalg.eigh(Qd)
    L = V * np.sqrt(np.clip(w, 0.0, None))
    rng = np.random.default_rng(seed)
    n, burn = int(SECONDS / DT), 400
    x, y = np.zeros(len(Ad)), np.empty(n + burn)
    for k in range(n + burn):
        x = Ad @ x + L @ rng.normal(size=len(x))
        y[k] = x[0]
    y = y[burn:] + TRUTH["measurement_noise"] * rng.normal(size=n)
    return Trace(np.arange(n) * DT, y, source)


def full(subjects: int, trials: int, difference: float, seed: int) -> dict:
    import jax.numpy as jnp

    import fit
    from fit.active import feedback_model
    from fit.hierarchy import compare_groups, trial
    from stance_jax.model.control import DEFAULT_PD, DelayedPD
    from stance_jax.model.params import thesis_parameters

    rng = np.random.default_rng(seed)
    plan, own = delays(rng, subjects, trials, difference)
    free = [
        fit.Scale("stiffness"),
        *(fit.ControlGain(n) for n in ("stiffness", "damping", "delay")),
    ]
    free += [fit.Nuisance("noise_torque"), fit.Nuisance("measurement_noise")]
    model, noise = feedback_model(free, DelayedPD(400.0, 250.0, 0.15))
    objective = fit.StochasticObjective(
        fit.ParameterSpace(free),
        thesis_parameters(),
        fit.StochasticData(jnp.zeros(20), jnp.asarray(DT), jnp.ones(20)),
        model=model,
        noise=noise,
    )
    traces, labels = [], []
    for (group, subject), taus in plan.items():
        for t, tau in enumerate(taus):
            source = f"{subject}_trial_{t}"
            traces.append(
                closed_loop_trace(objective, free, tau, len(traces) + 1000 * seed, source)
            )
            labels.append((group, subject, tau))
    start = time.perf_counter()
    results = fit.fit_batch(traces, free[:4], "stochastic", controller=DEFAULT_PD)
    fit_s = time.perf_counter() - start
    kept = [
        trial(r, x, subject, group)
        for r, x, (group, subject, _) in zip(results, traces, labels, strict=True)
        if r.converged
    ]
    start = time.perf_counter()
    report, table = compare_groups(kept, seed=seed)
    sample_s = time.perf_counter() - start
    truth = {g: DELAY_S + (difference if g == "patients" else 0.0) for g in table.groups}
    d = report["difference"]["control_delay_s"]
    per_trial, shrunk, own_delay = [], [], []
    for g, group in report["groups"].items():
        for name, subject in group["subjects"].items():
            per_trial.append(subject["control_delay_s"]["trial_mean"])
            shrunk.append(subject["control_delay_s"]["estimate"])
            own_delay.append(own[(g, name)])
    per_trial, shrunk, own_delay = map(np.asarray, (per_trial, shrunk, own_delay))
    fitted = [(r, tau) for r, (_, _, tau) in zip(results, labels, strict=True) if r.converged]
    error = np.array([r.estimates["control_delay"] - tau for r, tau in fitted])
    se = np.array([r.std_errors["control_delay"] for r, _ in fitted])
    return {
        "subjects_per_group": subjects,
        "trials_per_subject": trials,
        "converged_fits": len(kept),
        "fits": len(results),
        "difference_truth_s": difference,
        "difference": d,
        "covers_truth": d["interval_95"][0] < difference < d["interval_95"][1],
        "excludes_zero": d["interval_95"][0] > 0 or d["interval_95"][1] < 0,
        "group_means_truth_s": truth,
        "group_means": {g: report["groups"][g]["mean"]["control_delay_s"] for g in table.groups},
        "rms_error_subject_delay_s": {
            "trial_mean": float(np.sqrt(np.mean((per_trial - own_delay) ** 2))),
            "shrunk": float(np.sqrt(np.mean((shrunk - own_delay) ** 2))),
        },
        "trial_delay_fits": {
            "rms_error_s": float(np.sqrt(np.mean(error**2))),
            "mean_error_s": float(np.mean(error)),
            "median_std_error_s": float(np.median(se)),
            "sd_of_error_over_std_error": float(np.std(error / se)),
        },
        "spreads_truth_log": {
            "between_subjects": BETWEEN_SUBJECTS,
            "between_trials": BETWEEN_TRIALS,
        },
        "spreads_log": {
            "between_subjects": {
                g: report["groups"][g]["spread"]["control_delay_s"] for g in table.groups
            },
            "between_trials": report["within_subject_sd"]["control_delay_s"],
        },
        "subjects": [
            {"own_s": o, "trial_mean_s": m, "shrunk_s": e}
            for o, m, e in zip(own_delay, per_trial, shrunk, strict=True)
        ],
        "sampler": report["sampler"],
        "fit_s": fit_s,
        "sample_s": sample_s,
    }


def calibration(replicates: int) -> dict:
    """Coverage of the difference's 95 % interval: NUTS, and the plug-in normal interval at the
    posterior mode (optimistix BFGS on the same potential, the hyperparameters held there)."""
    import jax
    import jax.flatten_util
    import jax.numpy as jnp
    import optimistix as optx

    from fit.hierarchy import Quantity, TrialTable, sample, simulated_study
    from fit.hierarchy.sample import potential

    hits = {"nuts": 0, "plug_in": 0}
    widths = {"nuts": [], "plug_in": []}
    start = time.perf_counter()
    for r in range(replicates):
        table = TrialTable.from_trials(simulated_study(100 + r)[0], [Quantity("tau", "s")])
        post = sample(table, seed=r)
        diff = np.exp(post.mu[:, 0, 1]) - np.exp(post.mu[:, 0, 0])
        lo, hi = np.percentile(diff, [2.5, 97.5])
        hits["nuts"] += lo < 0.03 < hi
        widths["nuts"].append(hi - lo)
        minus_log_posterior, _, (centre, scale) = potential(table)
        flat0, unravel = jax.flatten_util.ravel_pytree(
            {
                "mu": jnp.zeros((1, 2)),
                "log_sigma": jnp.full((1, 2), -0.7),
                "log_omega": jnp.full(1, -0.7),
            }
        )

        def f(u, _):
            return minus_log_posterior(unravel(u))

        mode = optx.minimise(f, optx.BFGS(rtol=1e-10, atol=1e-10), flat0).value
        cov = np.asarray(jnp.linalg.inv(jax.hessian(lambda u: f(u, None))(mode)))
        at_mu = np.asarray(unravel(jnp.arange(flat0.size, dtype=flat0.dtype))["mu"][0], int)
        p = unravel(mode)
        mu = np.asarray(p["mu"][0]) * scale[0] + centre[0]
        grad = np.array([-np.exp(mu[0]), np.exp(mu[1])]) * scale[0]
        var = float(grad @ cov[np.ix_(at_mu, at_mu)] @ grad)
        est = np.exp(mu[1]) - np.exp(mu[0])
        lo, hi = est - 1.96 * math.sqrt(var), est + 1.96 * math.sqrt(var)
        hits["plug_in"] += lo < 0.03 < hi
        widths["plug_in"].append(hi - lo)
    return {
        "replicates": replicates,
        "coverage_95": {k: v / replicates for k, v in hits.items()},
        "median_width_s": {k: float(np.median(v)) for k, v in widths.items()},
        "wall_s": time.perf_counter() - start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true")
    parser.add_argument("--subjects", type=int, default=20)
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--difference", type=float, default=0.03)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--calibration", type=int, default=0, metavar="N")
    args = parser.parse_args()
    new = {}
    if args.full:
        new["full"] = full(args.subjects, args.trials, args.difference, args.seed)
    if args.calibration:
        new["calibration"] = calibration(args.calibration)
    print(json.dumps(new, indent=1, default=lambda x: x.tolist()))
    out_path = HERE / "group_recovery.json"  # read when writing: another run may have written
    out = json.loads(out_path.read_text()) if out_path.exists() else {}
    out |= new | {"machine": f"{platform.machine()}, {os.cpu_count()} cores"}
    out_path.write_text(json.dumps(out, indent=1, default=lambda x: x.tolist()) + "\n")


if __name__ == "__main__":
    main()
