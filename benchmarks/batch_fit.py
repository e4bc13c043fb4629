"""The ``batchfit`` case of benchmarks/run.py: the 30-trial batch fit of spontaneous sway,
active (delayed PD, :mod:`fit.stochastic`) against passive, in the same process.

Traces: the 30 force-plate trials of ../shared/data where present, else 30 synthetic closed-loop
traces of 60 s at 100 Hz (exact samples of the linear SDE at a physiological truth); ``quick``: the
first 6. Each fit is one ``fit.fit_batch`` call, compilation included (what a user waits for), timed
once per model in the order passive, active, passive at the active fits' 5 Hz:

* passive: free stiffness_scale and damping_scale, every sample, Fisher scoring, the bounds of the
  passive real-recordings table of docs/fitting.md (today's passive batch);
* active: free stiffness_scale (default prior), K_p, K_d, tau, 5 Hz, BFGS, three delay starts;
* passive at 5 Hz: the passive half of ``compare=True``.
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import time

import numpy as np

from real_recordings import SHARED, active_free, recordings

TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": 400.0,
    "control_damping": 250.0,
    "control_delay": 0.15,
    "noise_torque": 3.0,
    "measurement_noise": 1e-4,
}


def passive_bounded() -> list:
    """The passive fit's free quantities: damping and measurement noise bounded (notebook 04)."""
    import fit

    return [
        fit.Scale("stiffness"),
        fit.Scale("damping").bounded(0.01, 1000.0),
        fit.Nuisance("noise_torque"),
        fit.Nuisance("measurement_noise").bounded(1e-6, 1e-3),
    ]


def synthetic_traces(n: int):
    import jax.numpy as jnp

    from fit import Nuisance, ParameterSpace, StochasticData, StochasticObjective
    from fit.active import feedback_model
    from fit.kalman import discretise
    from stance_jax.io.trace import Trace
    from stance_jax.model.control import DelayedPD
    from stance_jax.model.params import thesis_parameters

    free = active_free() + [Nuisance("noise_torque"), Nuisance("measurement_noise")]
    model, noise = feedback_model(free, DelayedPD(400.0, 250.0, 0.15))
    objective = StochasticObjective(
        ParameterSpace(free),
        thesis_parameters(),
        StochasticData(jnp.zeros(20), jnp.asarray(0.01), jnp.ones(20)),
        model=model,
        noise=noise,
    )
    v = jnp.asarray([TRUTH[q.name] for q in free])
    Ad, Qd = (np.asarray(x) for x in discretise(objective.sde(v), TRUTH["noise_torque"], 0.01))
    w, V = np.linalg.eigh(Qd)
    L = V * np.sqrt(np.clip(w, 0.0, None))
    traces = []
    for seed in range(n):
        rng = np.random.default_rng(seed)
        x, y = np.zeros(len(Ad)), []
        for _ in range(7000):
            x = Ad @ x + L @ rng.normal(size=len(x))
            y.append(x[0])
        y = np.asarray(y[1000:]) + TRUTH["measurement_noise"] * rng.normal(size=6000)
        traces.append(Trace(np.arange(6000) * 0.01, y, f"synthetic closed loop {seed}"))
    return traces


def case_batchfit(quick: bool) -> dict:
    import fit
    from stance_jax.model.control import DelayedPD

    n = 6 if quick else 30
    real = SHARED.is_dir()
    traces = recordings(n)[1:] if real else synthetic_traces(n)
    runs = {
        "passive": lambda: fit.fit_batch(traces, passive_bounded(), "stochastic"),
        "active": lambda: fit.fit_batch(
            traces, active_free(), "stochastic", controller=DelayedPD(600.0, 200.0, 0.15)
        ),
        "passive_5Hz": lambda: fit.fit_batch(
            traces, [fit.Scale("stiffness")], "stochastic", sample_rate=5.0
        ),
    }
    times, converged = {}, {}
    for name, run in runs.items():
        start = time.perf_counter()
        results = run()
        times[name] = time.perf_counter() - start
        converged[name] = sum(r.converged for r in results)
    return {
        "traces": "force-plate trials (../shared/data)"
        if real
        else "synthetic closed loop, 60 s at 100 Hz",
        "n_traces": n,
        "time_s": times,
        "converged": converged,
        "active_over_passive": times["active"] / times["passive"],
        "active_over_passive_5Hz": times["active"] / times["passive_5Hz"],
    }
