"""The cost of a known-input fit against the quiet-stance active fit of the same length.

In one process, interleaved: (a) ``fit.fit_trace(..., objective="stochastic", controller=...)`` of a
180 s synthetic quiet-stance trace at its default 5 Hz likelihood and (b) the same call on a 180 s
perturbed trace (a surface-tilt PRTS giving 0.5 deg rms forced sway, recorded at 100 Hz) at its
default 10 Hz, the same free quantities (passive stiffness scale with the default prior, K_p, K_d,
tau; the noise nuisances added) and the same start.  The first call of each is *cold* (compilation
included); then ``REPEATS`` warm calls of each, alternating, the median kept.  Beside the fits it
times the pieces of one evaluation of (b), each jitted and warm: the forward-mode value and gradient
the BFGS default takes per step (``jax.jacfwd`` of ``value``), the same at 10 Hz without the
stimulus (the filter alone), the deterministic response at 100 Hz with its parameter derivatives,
and the input matrix with its derivatives.  Prints a markdown summary (docs/benchmarks.md,
"Known-input fits") and writes ``benchmarks/known_input_speed.json``.

    python benchmarks/known_input_speed.py
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import dataclasses
import json
import pathlib
import platform
import subprocess
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import fit
from fit.active import ACTIVE_RATE_HZ, STIMULUS_RATE_HZ
from fit.design.time_domain import quiet_sway
from fit.kalman import LinearSDE
from fit.perturbed import KnownInput, input_matrix, response
from fit.stochastic import StochasticObjective
from stance_jax.analysis.linear import state_space
from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.model.control import DelayedPD
from stance_jax.stimulus import PRTS, SurfaceTilt

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from stimulus_identifiability import SETTING, setting  # noqa: E402

DURATION_S = 180.0
RECORDING_HZ = 100.0
REPEATS = 3
EVALUATIONS = 20
START = DelayedPD(600.0, 200.0, 0.12, proprioceptive_weight=0.7, visual_weight=0.2)
"""The fits' start (their controller): K_p, K_d, tau away from the truth; the weights at it."""
FREE = [fit.Scale("stiffness"), fit.ControlGain("stiffness"), fit.ControlGain("damping"),
        fit.ControlGain("delay")]  # fmt: skip


def traces():
    """The quiet and the perturbed synthetic trace (the same sway realisation), their truth."""
    base, model, truth, mgh, per_scale, _ = setting()
    params = base.scaled(truth["stiffness_scale"], 1.0)
    ss = state_space(params, jnp.zeros(model.n_states), model=model)
    sde = LinearSDE(ss.A, ss.B)
    P = scipy.linalg.solve_continuous_lyapunov(np.asarray(ss.A), -np.asarray(ss.B @ ss.B.T))
    noise = np.radians(SETTING["quiet_sway_rms_deg"]) / np.sqrt(P[0, 0])
    dt = 1.0 / RECORDING_HZ
    n = int(round(DURATION_S * RECORDING_HZ))
    t = np.arange(n) * dt
    sway = np.asarray(
        quiet_sway(sde, noise, SETTING["measurement_noise"], dt, n, jax.random.PRNGKey(0))
    )
    signal = PRTS(1.0, state_s=0.25, stages=5)
    unit = np.asarray(signal(jnp.asarray(t)))
    known = KnownInput(jnp.asarray(unit), jnp.asarray(dt), kind=SurfaceTilt, stride=1)
    G = input_matrix(model, params, SurfaceTilt)
    forced = np.asarray(response(ss.A, G, known))
    amplitude = np.radians(SETTING["forced_sway_rms_deg"]) / np.std(forced[t >= 60.5])
    quiet = Trace(t, sway, "synthetic quiet stance")
    perturbed = Trace(
        t,
        sway + amplitude * forced,
        "synthetic surface-tilt PRTS",
        stimulus=StimulusRecord("surface", amplitude * unit, "surface_tilt_rad"),
    )
    return base, model, truth, quiet, perturbed, float(amplitude)


def run_fit(trace, base):
    start = time.perf_counter()
    result = fit.fit_trace(trace, FREE, objective="stochastic", controller=START, base=base)
    return result, time.perf_counter() - start


def median_time(f, *args, repeats=EVALUATIONS):
    jax.block_until_ready(f(*args))  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def pieces(perturbed, quiet, base, model, truth) -> dict:
    """Warm seconds of one evaluation of each piece at the truth (``EVALUATIONS`` calls, median)."""
    obj_b = StochasticObjective.from_trace(
        perturbed, model=model, sample_rate=STIMULUS_RATE_HZ, base=base
    )
    space = fit.ParameterSpace(obj_b.free_quantities(FREE))
    obj_b = obj_b.bind(space)
    obj_a = StochasticObjective.from_trace(
        quiet, model=model, sample_rate=ACTIVE_RATE_HZ, base=base
    ).bind(space)
    obj_10 = dataclasses.replace(obj_b, stimulus=None)
    values = {n: truth.get(n, 0.0) for n in space.names}
    values |= {"noise_torque": 1.0, "measurement_noise": SETTING["measurement_noise"]}
    u = space.to_internal(values)
    value_and_grad = eqx.filter_jit(lambda o, u: (o.value(u), jax.jacfwd(o.value)(u)))
    linearise = eqx.filter_jit(lambda o, u: o.linearise(u))

    def response_part(o, u):
        v = o.space.to_values(u)
        params, m = o.model_at(v)
        A = o.sde(v).A
        G = input_matrix(m, params, o.stimulus.kind)
        return response(A[: m.n_states, : m.n_states], G, o.stimulus)

    def input_part(o, u):
        params, m = o.model_at(o.space.to_values(u))
        return input_matrix(m, params, o.stimulus.kind)

    resp = eqx.filter_jit(lambda o, u: jax.jacfwd(lambda x: response_part(o, x)[-1])(u))
    inp = eqx.filter_jit(lambda o, u: jax.jacfwd(lambda x: input_part(o, x))(u))
    out = {
        "a_value_grad_5Hz_s": median_time(value_and_grad, obj_a, u),
        "b_value_grad_10Hz_s": median_time(value_and_grad, obj_b, u),
        "filter_only_value_grad_10Hz_s": median_time(value_and_grad, obj_10, u),
        "response_100Hz_jacfwd_s": median_time(resp, obj_b, u),
        "input_matrix_jacfwd_s": median_time(inp, obj_b, u),
        "a_linearise_5Hz_s": median_time(linearise, obj_a, u),
        "b_linearise_10Hz_s": median_time(linearise, obj_b, u),
    }
    out["samples"] = {
        "a_likelihood": int(obj_a.data.y.shape[0]),
        "b_likelihood": int(obj_b.data.y.shape[0]),
        "b_response": int(obj_b.stimulus.values.shape[0]),
    }
    out["free"] = list(space.names)
    return out


def describe(result, seconds):
    return {
        "seconds": seconds,
        "iterations": int(result.iterations),
        "starts": len(result.restart_values),
        "converged": bool(result.converged),
        "estimates": {k: float(v) for k, v in result.estimates.items()},
    }


def machine() -> dict:
    def run(*cmd):
        try:
            return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return ""

    model = [ln.split(":", 1)[1].strip() for ln in run("lscpu").splitlines() if "Model name" in ln]
    return {
        "cpu": model[0] if model else platform.processor(),
        "nproc": run("nproc").strip(),
        "load_average": list(os.getloadavg()),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
    }


def main() -> dict:
    at_start = machine()
    base, model, truth, quiet, perturbed, amplitude = traces()
    cold = {}
    fa, cold["a"] = run_fit(quiet, base)
    fb, cold["b"] = run_fit(perturbed, base)
    warm = {"a": [], "b": []}
    for _ in range(REPEATS):
        fa, s = run_fit(quiet, base)
        warm["a"].append(s)
        fb, s = run_fit(perturbed, base)
        warm["b"].append(s)
    med = {k: float(np.median(x)) for k, x in warm.items()}
    parts = pieces(perturbed, quiet, base, model, truth)
    return {
        "duration_s": DURATION_S,
        "recording_hz": RECORDING_HZ,
        "stimulus": {
            "kind": "surface",
            "signal": "PRTS(peak_to_peak, state_s=0.25, stages=5)",
            "peak_to_peak_deg": float(np.degrees(amplitude)),
            "forced_sway_rms_deg": SETTING["forced_sway_rms_deg"],
        },
        "truth": truth,
        "start": {"K_p": 600.0, "K_d": 200.0, "tau": 0.12, "stiffness_scale": "prior mean"},
        "cold_s": cold,
        "warm_s": warm,
        "warm_median_s": med,
        "ratio_warm_b_over_a": med["b"] / med["a"],
        "ratio_cold_b_over_a": cold["b"] / cold["a"],
        "compile_estimate_s": {k: cold[k] - med[k] for k in cold},
        "a": describe(fa, med["a"]),
        "b": describe(fb, med["b"]),
        "pieces": parts,
        "machine_at_start": at_start,
        "load_average_at_end": list(os.getloadavg()),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def summary(r: dict) -> str:
    p = r["pieces"]
    rows = [
        "| | (a) quiet stance, 5 Hz | (b) known input, 10 Hz | (b) / (a) |",
        "| --- | --- | --- | --- |",
        f"| fit, warm (median of {REPEATS}) (s) | {r['warm_median_s']['a']:.2f} | "
        f"{r['warm_median_s']['b']:.2f} | **{r['ratio_warm_b_over_a']:.2f}** |",
        f"| fit, cold (s) | {r['cold_s']['a']:.1f} | {r['cold_s']['b']:.1f} | "
        f"{r['ratio_cold_b_over_a']:.2f} |",
        f"| iterations (best start) / starts | {r['a']['iterations']} / {r['a']['starts']} | "
        f"{r['b']['iterations']} / {r['b']['starts']} | |",
        f"| value + forward gradient (ms) | {1e3 * p['a_value_grad_5Hz_s']:.1f} | "
        f"{1e3 * p['b_value_grad_10Hz_s']:.1f} | "
        f"{p['b_value_grad_10Hz_s'] / p['a_value_grad_5Hz_s']:.2f} |",
        f"| linearise: value, gradient, information (ms) | {1e3 * p['a_linearise_5Hz_s']:.1f} | "
        f"{1e3 * p['b_linearise_10Hz_s']:.1f} | "
        f"{p['b_linearise_10Hz_s'] / p['a_linearise_5Hz_s']:.2f} |",
    ]
    rows += [
        "",
        "pieces of (b)'s value + forward gradient (ms): "
        f"filter alone at 10 Hz {1e3 * p['filter_only_value_grad_10Hz_s']:.1f}, "
        f"response at 100 Hz with its derivatives {1e3 * p['response_100Hz_jacfwd_s']:.1f}, "
        f"input matrix with its derivatives {1e3 * p['input_matrix_jacfwd_s']:.2f}",
    ]
    return "\n".join(rows)


if __name__ == "__main__":
    result = main()
    print(summary(result))
    out = pathlib.Path(__file__).with_name("known_input_speed.json")
    out.write_text(json.dumps(result, indent=1) + "\n")
    sys.exit(0)
