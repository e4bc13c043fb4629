"""Identifiability of passive stiffness, neural stiffness, delay, damping and noise from quiet
stance: the Fisher information of the closed-loop likelihood (fit/stochastic.py) at a
physiological truth, for 60, 180 and 600 s of sway sampled at the active fits' 5 Hz.

The expected information is the mean of the Kalman filter's information
``sum_k de' de / S + dS' dS / (2 S^2)`` over ``REALISATIONS`` traces simulated exactly from the
discretised linear model at the truth.  Prints a markdown table (docs/fitting.md) and writes
``benchmarks/identifiability.json``.

    python benchmarks/identifiability.py
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

import stance_jax
from fit.active import ACTIVE_RATE_HZ, feedback_model
from fit.free import ControlGain, NoiseCorner, Nuisance, Scale
from fit.groups import ParameterSpace
from fit.kalman import discretise
from fit.stochastic import StochasticData, StochasticObjective
from stance_jax.model.control import DelayedPD

TRUTH = {
    "stiffness_scale": 0.15,
    "control_stiffness": 400.0,
    "control_damping": 250.0,
    "control_delay": 0.15,
    "noise_corner_hz": 0.5,
    "noise_torque": 3.0,
    "measurement_noise": 1e-4,
}
"""Passive elastic 0.15 x 3129 = 469 N m/rad (0.73 m g h), K_p 400 N m/rad (0.63 m g h): total
1.36 m g h."""
FREE = [
    Scale("stiffness"),
    ControlGain("stiffness"),
    ControlGain("damping"),
    ControlGain("delay"),
    NoiseCorner(),
    Nuisance("noise_torque"),
    Nuisance("measurement_noise"),
]
"""The free quantities, those of :data:`TRUTH` in its order."""
PASSIVE_ELASTIC_AT_SCALE_1 = 3129.0  # N m/rad: static 2489 + 2 g-bar (thesis set)
MGH = 640.0
DURATIONS = (60.0, 180.0, 600.0)
REALISATIONS = 4


def simulate_linear(sde, noise, meas, dt, n, key):
    Ad, Qd = discretise(sde, noise, dt)
    m = Ad.shape[0]
    Lq = jnp.linalg.cholesky(Qd + 1e-30 * jnp.eye(m))
    k1, k2 = jax.random.split(key)
    xi = jax.random.normal(k1, (n + 500, m))

    def step(x, e):
        x = Ad @ x + Lq @ e
        return x, x[0]

    _, alpha = jax.lax.scan(step, jnp.zeros(m), xi)
    return alpha[500:] + meas * jax.random.normal(k2, (n,))


def main() -> dict:
    base = stance_jax.thesis_parameters()
    space = ParameterSpace(FREE)
    names = list(space.names)
    assert names == list(TRUTH)
    model, noise = feedback_model(
        FREE,
        DelayedPD(TRUTH["control_stiffness"], TRUTH["control_damping"], TRUTH["control_delay"]),
    )
    v = jnp.asarray([TRUTH[n] for n in names])
    u = space.to_internal(TRUTH)

    def objective_of(data):
        return StochasticObjective(space, base, data, model=model, noise=noise)

    sde = objective_of(StochasticData(jnp.zeros(20), jnp.asarray(0.2), jnp.ones(20))).sde(v)
    dt = 1.0 / ACTIVE_RATE_HZ
    dv = np.asarray(jax.jacfwd(space.to_values)(u)).diagonal()  # d value / d internal
    rows = {}
    for T in DURATIONS:
        n = int(round(T / dt))
        infos = []
        for r in range(REALISATIONS):
            y = simulate_linear(
                sde, TRUTH["noise_torque"], TRUTH["measurement_noise"], dt, n, jax.random.PRNGKey(r)
            )
            y = y - jnp.mean(y)
            objective = objective_of(StochasticData(y, jnp.asarray(dt), jnp.ones(n)))
            infos.append(np.asarray(objective.information(u)))
        F = np.mean(infos, axis=0)
        cov_u = np.linalg.inv(F)
        cov_v = cov_u * np.outer(dv, dv)
        se = np.sqrt(np.diag(cov_v))
        grad_total = np.zeros(len(names))
        grad_total[names.index("stiffness_scale")] = PASSIVE_ELASTIC_AT_SCALE_1
        grad_total[names.index("control_stiffness")] = 1.0
        total = PASSIVE_ELASTIC_AT_SCALE_1 * TRUTH["stiffness_scale"] + TRUTH["control_stiffness"]
        se_total = float(np.sqrt(grad_total @ cov_v @ grad_total))
        i, j = names.index("stiffness_scale"), names.index("control_stiffness")
        corr = float(cov_v[i, j] / np.sqrt(cov_v[i, i] * cov_v[j, j]))
        rows[T] = {
            "relative_se": {nm: float(s / TRUTH[nm]) for nm, s in zip(names, se)},
            "total_stiffness_Nm_per_rad": total,
            "total_stiffness_relative_se": se_total / total,
            "corr_passive_neural_stiffness": corr,
        }
    return rows


def table(rows) -> str:
    names = list(TRUTH)
    head = "| group (truth) | " + " | ".join(f"{int(T)} s" for T in rows) + " |"
    lines = [head, "| --- |" + " --- |" * len(rows)]
    for nm in names:
        lines.append(
            f"| `{nm}` ({TRUTH[nm]:g}) | "
            + " | ".join(f"{r['relative_se'][nm]:.3g}" for r in rows.values())
            + " |"
        )
    lines.append(
        "| total stiffness 3129 s + K_p ("
        + f"{next(iter(rows.values()))['total_stiffness_Nm_per_rad']:.0f}"
        + " N m/rad) | "
        + " | ".join(f"{r['total_stiffness_relative_se']:.3g}" for r in rows.values())
        + " |"
    )
    lines.append(
        "| corr(passive, neural stiffness) | "
        + " | ".join(f"{r['corr_passive_neural_stiffness']:.3f}" for r in rows.values())
        + " |"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    rows = main()
    print("relative standard errors (SE / truth) from the expected Fisher information at 5 Hz")
    print(table(rows))
    out = pathlib.Path(__file__).with_name("identifiability.json")
    out.write_text(
        json.dumps({"truth": TRUTH, "rows": {str(k): v for k, v in rows.items()}}, indent=1) + "\n"
    )
    sys.exit(0)
