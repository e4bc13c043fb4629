"""Synthetic recovery under stimuli: traces simulated by the nonlinear FULL model closed by
``DelayedPD`` (with sensory weights), driven by a known stimulus of each kind plus low-pass torque
noise, fitted by the known-input stochastic objective with the passive stiffness free.

Per kind (external torque, surface tilt, visual tilt) the stimulus is the kind's best by the Fisher
information of ``docs/identifiability_stimuli.md`` (a multisine of the odd harmonics of 0.05 Hz in
0.05-3 Hz, 20 s period, amplitudes rising as f^2 for a torque and a surface tilt, as f for a visual
tilt), scaled to ``FORCED_SWAY_DEG`` rms of forced sway by the linear response at the truth.  All
seeds of a kind are one vmapped diffrax solve (the stimulus shared, the noise torque per seed, the
solver stepping to every knot of the noise torque, as ``benchmarks/recovery.py``), sampled at
100 Hz plus white measurement noise, and one vmapped fit (``fit.fit_batch``; the trace carries its
stimulus, so the likelihood is the known-input one at 10 Hz): free the stiffness scale under a flat
prior (``Scale("stiffness", prior=Flat())``: the data, not the active fits' default prior, decide),
K_p, K_d, tau, the weight of the stimulus' channel (W_P under a surface tilt, W_V under a visual
tilt) and the nuisances; the noise corner known.  Per seed it records the estimates, their standard
errors, whether each 2-sigma interval covers the truth and the passive elastic stiffness in m g h
(the result's ``derived``); it prints a markdown table per kind (``docs/recovery_stimuli.md``) and
writes ``benchmarks/perturbed_recovery.json``.

    python benchmarks/perturbed_recovery.py --seeds 20 --duration 120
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
from fit import ControlGain, FisherScoring, Flat, Scale, fit_batch  # noqa: E402
from fit.active import STIMULUS_RATE_HZ  # noqa: E402
from fit.derived import gravitational_stiffness, passive_elastic_stiffness  # noqa: E402
from fit.perturbed import KnownInput, input_matrix, response  # noqa: E402
from stance_jax.analysis.linear import state_space  # noqa: E402
from stance_jax.io.trace import StimulusRecord, Trace  # noqa: E402
from stance_jax.model import FullModel, QuasiStaticModel  # noqa: E402
from stance_jax.model.control import ClosedLoop, DelayedPD  # noqa: E402
from stance_jax.model.inputs import SummedInputs  # noqa: E402
from stance_jax.model.perturbation import lowpass_torque_noise, white_torque_noise  # noqa: E402
from stance_jax.simulate import sample_times, solve  # noqa: E402
from stance_jax.solver.settings import SolverSettings  # noqa: E402
from stance_jax.stimulus import ExternalTorque, Multisine, SurfaceTilt, VisualTilt  # noqa: E402

TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": 400.0,
    "control_damping": 250.0,
    "control_delay": 0.15,
    "control_proprioceptive_weight": 0.7,
    "control_visual_weight": 0.2,
    "noise_corner_hz": 0.5,
    "noise_torque": 3.0,
    "measurement_noise": 1e-4,
}
"""The quiet-stance recovery's truth (``benchmarks/recovery.py``: passive elastic 0.15 x 3129 =
469 N m/rad = 0.73 m g h, K_p 400 N m/rad = 0.62 m g h) with Peterka's sensory weights at small
stimuli, W_P 0.7 and W_V 0.2."""
START = DelayedPD(600.0, 200.0, 0.12, proprioceptive_weight=0.5, visual_weight=0.35)
"""The fit's start controller (the truth is not the start); the stiffness scale starts at its
default 1 (passive 4.9 m g h)."""
STIMULI = {
    "torque": (ExternalTorque, 2.0, "torque multisine ~ f^2"),
    "surface": (SurfaceTilt, 2.0, "surface multisine ~ f^2"),
    "visual": (VisualTilt, 1.0, "visual multisine ~ f"),
}
"""Per kind: the kind, the multisine's amplitude slope and a label.  The best of
docs/identifiability_stimuli.md for the passive stiffness (torque f^2 0.041, surface f^2 0.024 m g h
at 180 s); under a visual tilt the position PRTS (0.035) and the f-rising multisine (0.037) tie,
and the multisine is taken: smooth (a PRTS position has steps, whose rate a visual channel's K_d
would turn into impulses), and better for K_p, K_d, tau and W_V."""
WEIGHT = {
    "torque": None,
    "surface": "proprioceptive_weight",
    "visual": "visual_weight",
}
"""The sensory weight that the kind's likelihood sees (a torque sees none)."""
FORCED_SWAY_DEG = 0.5
NOISE_RATE_HZ = 100.0
TRACE_RATE_HZ = 100.0
PASSIVE_MARGIN_MGH = 0.15
"""The passive share counts as recovered within this many m g h of the truth."""


def truth_params(truth: dict = TRUTH):
    """The thesis set at the true stiffness scale, its m g h and its passive elastic stiffness in
    m g h."""
    params = stance_jax.thesis_parameters().scaled(truth["stiffness_scale"], 1.0)
    mgh = float(gravitational_stiffness(params))
    return params, mgh, float(passive_elastic_stiffness(params)) / mgh


def true_controller(truth: dict = TRUTH) -> DelayedPD:
    return DelayedPD(
        truth["control_stiffness"],
        truth["control_damping"],
        truth["control_delay"],
        proprioceptive_weight=truth["control_proprioceptive_weight"],
        visual_weight=truth["control_visual_weight"],
    )


def free_of(kind_name: str) -> list:
    weight = WEIGHT[kind_name]
    return [
        Scale("stiffness", prior=Flat()),
        ControlGain("stiffness"),
        ControlGain("damping"),
        ControlGain("delay"),
    ] + ([ControlGain(weight)] if weight else [])


def stimulus_of(kind_name: str, params):
    """The kind's stimulus scaled to ``FORCED_SWAY_DEG`` rms forced sway (the linear response of
    the quasi-static closed loop at the truth, after its first 40 s of 120 s)."""
    kind, slope, _ = STIMULI[kind_name]
    loop = ClosedLoop(QuasiStaticModel(), true_controller())
    A = state_space(params, jnp.zeros(loop.n_states), model=loop).A
    unit = Multisine.design(20.0, 0.05, 3.0, slope=slope, rms=1.0)
    t = jnp.arange(0.0, 120.0, 1.0 / TRACE_RATE_HZ)
    known = KnownInput(unit(t), jnp.asarray(1.0 / TRACE_RATE_HZ), kind=kind, stride=1)
    alpha = np.asarray(response(A, input_matrix(loop, params, kind), known))
    rms = np.radians(FORCED_SWAY_DEG) / float(np.std(alpha[np.asarray(t) >= 40.0]))
    return kind(Multisine.design(20.0, 0.05, 3.0, slope=slope, rms=rms)), rms


@eqx.filter_jit
def _solve_seeds(model, params, z0, ts, knots, stimulus, torques, rtol, atol, max_steps):
    """``solve`` under the stimulus plus each noise torque, vmapped over the torques; the knots are
    traced (as a static constant XLA would spend seconds constant-folding diffrax's sort of
    them)."""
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
    sol = jax.vmap(
        lambda torque: solve(
            model, params, z0, ts, SummedInputs((stimulus, torque)), settings=settings
        )
    )(torques)
    return sol.state[:, :, 0], sol.num_steps, sol.ok


def noise_torques(truth: dict, seeds, duration: float):
    """One torque noise per seed on a ``NOISE_RATE_HZ`` grid: low-pass of intensity
    ``truth["noise_torque"]`` and corner ``truth["noise_corner_hz"]`` (``lowpass_torque_noise``),
    white of that intensity where the corner is None (``white_torque_noise``)."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(list(seeds)))
    if truth["noise_corner_hz"] is None:
        return jax.vmap(
            lambda k: white_torque_noise(
                k, duration, intensity=truth["noise_torque"], sample_rate=NOISE_RATE_HZ
            )
        )(keys)
    return jax.vmap(
        lambda k: lowpass_torque_noise(
            k,
            duration,
            intensity=truth["noise_torque"],
            corner_hz=truth["noise_corner_hz"],
            sample_rate=NOISE_RATE_HZ,
        )
    )(keys)


def simulate_traces(
    stimulus,
    truth: dict,
    seeds,
    duration: float,
    label: str,
    rtol: float = 1e-4,
    atol: float = 1e-8,
):
    """Sway angles (rad) of the full model under ``DelayedPD`` at ``truth`` (a dict as
    :data:`TRUTH`) under ``stimulus`` (a stimulus kind holding its signal) plus the truth's torque
    noise (:func:`noise_torques`), one per seed, from one vmapped solve, plus white measurement
    noise (numpy, seeded); each trace carries its stimulus, sampled on its grid, and ``label``
    in its source.  Returns the traces and every seed's solver steps."""
    params, _, _ = truth_params(truth)
    model = ClosedLoop(FullModel(), true_controller(truth))
    torques = noise_torques(truth, seeds, duration)
    ts = sample_times(duration, TRACE_RATE_HZ)
    knots = jnp.arange(torques.values.shape[-1], dtype=jnp.float64) / NOISE_RATE_HZ
    alpha, steps, ok = _solve_seeds(
        model,
        params,
        model.initial_state(0.0, params),
        ts,
        knots,
        stimulus,
        torques,
        rtol,
        atol,
        int(400 * duration) + 10_000,
    )
    if not bool(jnp.all(ok)):
        raise RuntimeError(
            f"the full-model solve failed for seeds {np.asarray(seeds)[~np.asarray(ok)]}"
        )
    kind_name = type(stimulus).name
    record = StimulusRecord(kind_name, np.asarray(stimulus.signal(ts)), f"{kind_name} stimulus")
    traces = [
        Trace(
            np.asarray(ts),
            np.asarray(a)
            + truth["measurement_noise"] * np.random.default_rng(seed).normal(size=len(ts)),
            f"full model under DelayedPD and a {label}, seed {seed}",
            {},
            record,
        )
        for seed, a in zip(seeds, alpha)
    ]
    return traces, np.asarray(steps)


def fit_traces(traces, free, truth: dict, method: str = "fisher"):
    """One vmapped known-input fit of all traces with the quantities ``free`` free (the noise
    corner, if any, known at ``truth["noise_corner_hz"]``; None: white torque noise); returns
    the names of the free quantities (the nuisances included) and the results."""
    results = fit_batch(
        traces,
        free,
        "stochastic",
        controller=START,
        base=stance_jax.thesis_parameters(),  # stiffness_scale multiplies the base's stiffness
        noise_corner_hz=truth["noise_corner_hz"],
        method=FisherScoring() if method == "fisher" else None,
    )
    return [q.name for q in free] + ["noise_torque", "measurement_noise"], results


def seed_row(seed, result, names, passive_truth_mgh, truth: dict = TRUTH) -> dict:
    """Estimates, standard errors, 2-sigma coverage and the passive share of one fit."""
    covered = {}
    for n in names:  # a fit that did not converge counts as a miss
        lo, hi = result.interval(n)
        covered[n] = bool(result.converged and lo <= truth[n] <= hi)
    passive = result.derived["passive_elastic"]
    return {
        "seed": int(seed),
        "converged": bool(result.converged),
        "message": result.message,
        "estimates": {n: result.estimates[n] for n in names},
        "std_errors": {n: result.std_errors[n] for n in names},
        "covered_2sigma": covered,
        "passive_mgh": passive["per_mgh"],
        "passive_se_mgh": passive["std_error_per_mgh"],
        "passive_error_mgh": passive["per_mgh"] - passive_truth_mgh,
    }


def summary(rows, names, truth: dict = TRUTH) -> dict:
    est = {n: np.array([r["estimates"][n] for r in rows]) for n in names}
    se = {n: np.array([r["std_errors"][n] for r in rows]) for n in names}
    err = np.array([r["passive_error_mgh"] for r in rows])
    converged = np.array([r["converged"] for r in rows])
    return {
        "seeds": len(rows),
        "converged": int(converged.sum()),
        "covered_2sigma": {n: sum(r["covered_2sigma"][n] for r in rows) for n in names},
        "mean": {n: float(est[n].mean()) for n in names},
        "sd": {n: float(est[n].std(ddof=1)) for n in names},
        "median_se": {n: float(np.median(se[n])) for n in names},
        "mean_z": {n: float(np.mean((est[n] - truth[n]) / se[n])) for n in names},
        "passive_within_margin": int(np.sum(converged & (np.abs(err) < PASSIVE_MARGIN_MGH))),
        "passive_mean_error_mgh": float(err.mean()),
        "passive_max_abs_error_mgh": float(np.abs(err).max()),
        "passive_median_se_mgh": float(np.median([r["passive_se_mgh"] for r in rows])),
    }


UNITS = {
    "stiffness_scale": "",
    "control_stiffness": " N m/rad",
    "control_damping": " N m s/rad",
    "control_delay": " s",
    "control_proprioceptive_weight": "",
    "control_visual_weight": "",
    "noise_torque": " N m s^0.5",
    "measurement_noise": " rad",
}


def table(s, passive_truth_mgh) -> str:
    lines = [
        f"converged: {s['converged']} / {s['seeds']} (coverage counts a fit that did not converge "
        "as a miss)",
        "",
        "| quantity (truth) | 2-sigma covers truth | mean of estimates | SD of estimates | "
        "median s.e. | mean (est - truth) / s.e. |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for n, k in s["covered_2sigma"].items():
        lines.append(
            f"| `{n}` ({TRUTH[n]:g}{UNITS[n]}) | {k} / {s['seeds']} | {s['mean'][n]:.4g} | "
            f"{s['sd'][n]:.3g} | {s['median_se'][n]:.3g} | {s['mean_z'][n]:+.2f} |"
        )
    lines.append(
        f"| passive elastic ({passive_truth_mgh:.3f} m g h) | within {PASSIVE_MARGIN_MGH} m g h: "
        f"{s['passive_within_margin']} / {s['seeds']} | mean error "
        f"{s['passive_mean_error_mgh']:+.4f} | max error {s['passive_max_abs_error_mgh']:.4f} | "
        f"{s['passive_median_se_mgh']:.4f} | |"
    )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0 .. N-1 (default 20)")
    parser.add_argument(
        "--duration", type=float, default=120.0, help="record length, s (default 120)"
    )
    parser.add_argument(
        "--kinds",
        default="surface,torque,visual",
        help="comma-separated stimulus kinds (default surface,torque,visual)",
    )
    parser.add_argument(
        "--method",
        choices=("fisher", "bfgs"),
        default="fisher",
        help="FisherScoring() (default) or the active fits' default optx.BFGS",
    )
    parser.add_argument(
        "--json",
        type=pathlib.Path,
        default=pathlib.Path(__file__).with_name("perturbed_recovery.json"),
        help="write the results here (default benchmarks/perturbed_recovery.json)",
    )
    args = parser.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    if args.seeds < 1 or not args.duration > 0 or not set(kinds) <= set(STIMULI):
        print(
            f"error: seeds = {args.seeds}, duration = {args.duration}, kinds = {kinds}: expected "
            f"positive values and kinds among {sorted(STIMULI)}",
            file=sys.stderr,
        )
        return 2
    seeds = list(range(args.seeds))
    _, mgh, passive_truth = truth_params()
    document = {
        "truth": TRUTH,
        "passive_elastic_mgh": passive_truth,
        "mgh_Nm_per_rad": mgh,
        "settings": {
            "seeds": seeds,
            "duration_s": args.duration,
            "forced_sway_rms_deg": FORCED_SWAY_DEG,
            "trace_rate_Hz": TRACE_RATE_HZ,
            "noise_rate_Hz": NOISE_RATE_HZ,
            "solver": {
                "name": "rodas5-lu (ClosedLoop default)",
                "rtol": 1e-4,
                "atol": 1e-8,
                "step_to_noise_knots": True,
            },
            "fixed": {"noise_corner_hz": TRUTH["noise_corner_hz"]},
            "priors": "none (stiffness_scale Flat())",
            "start": START.describe(),
            "method": args.method,
            "likelihood_sample_rate_Hz": STIMULUS_RATE_HZ,
        },
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
        },
        "kinds": {},
    }
    for kind_name in kinds:
        t0 = time.perf_counter()
        stimulus, rms = stimulus_of(kind_name, truth_params()[0])
        traces, steps = simulate_traces(
            stimulus, TRUTH, seeds, args.duration, STIMULI[kind_name][2]
        )
        wall = {"simulation": time.perf_counter() - t0}
        t0 = time.perf_counter()
        names, results = fit_traces(traces, free_of(kind_name), TRUTH, args.method)
        wall["fit"] = time.perf_counter() - t0
        rows = [seed_row(s, r, names, passive_truth) for s, r in zip(seeds, results)]
        s = summary(rows, names)
        size = f"{rms:.3g} N m" if kind_name == "torque" else f"{np.degrees(rms):.3g} deg"
        print(f"\n{STIMULI[kind_name][2]}, {size} rms, {args.duration:g} s:")
        print(table(s, passive_truth))
        print(
            f"wall times (s): simulation {wall['simulation']:.0f}, fit {wall['fit']:.0f}; "
            f"{int(steps.max())} solver steps per seed at most",
            flush=True,
        )
        document["kinds"][kind_name] = {
            "stimulus": STIMULI[kind_name][2],
            "stimulus_rms": rms,
            "stimulus_unit": "N m" if kind_name == "torque" else "rad",
            "free": names,
            "summary": s,
            "seeds": rows,
            "solver_steps_per_seed": steps.tolist(),
            "wall_s": wall,
        }
        _write(args.json, document)  # after each kind: an interrupted run keeps the kinds done
    return 0


def _write(path: pathlib.Path, document: dict) -> None:
    """Write the JSON whole or not at all (a temporary file renamed over the target)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=1) + "\n")
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
