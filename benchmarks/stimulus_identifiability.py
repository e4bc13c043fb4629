"""Identifiability of passive stiffness, neural gains, delay and sensory weights from perturbed
stance: the Fisher information of the known-input closed-loop likelihood (fit/stochastic.py with
fit/perturbed.py) at a physiological truth, for quiet stance and for a PRTS and three multisines
of each stimulus kind (external torque, surface tilt, visual tilt), each scaled to the same forced
sway, over 60, 180 and 600 s at the known-input fits' 10 Hz.

The closed loop is linear, so the innovations at the truth split into a deterministic part (the
filter applied to the response's parameter derivative) and a zero-mean part linear in the noise;
their cross term vanishes in expectation and the expected information is

    F = sum_k de_u' de_u / S_k   +   E[sum_k de_w' de_w / S_k]   +   sum_k dS' dS / (2 S_k^2),

the first term from one evaluation on the noise-free forced response (recorded at 100 Hz, the
stimulus interpolated linearly, the likelihood at 10 Hz, as a fit of a recording does), the second
the mean over ``REALISATIONS`` exact simulations of the quiet sway at 10 Hz (the quiet-stance row),
the third (no data in it but the filter's start) with the second.  Every record is padded with
zero-weight samples to the longest, so each structure compiles once.  Prints a markdown table
(docs/identifiability_stimuli.md) and writes
``benchmarks/stimulus_identifiability.json``.

    python benchmarks/stimulus_identifiability.py
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import json
import pathlib
import platform
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import stance_jax
from fit.active import STIMULUS_RATE_HZ
from fit.derived import gravitational_stiffness, passive_elastic_stiffness
from fit.design.experiment import FREE as DESIGN_FREE
from fit.design.time_domain import information_terms, quiet_sway
from fit.groups import ParameterSpace
from fit.perturbed import KnownInput, input_matrix, response
from fit.stochastic import StochasticData, StochasticObjective, WhiteNoise
from stance_jax.analysis.linear import state_space
from stance_jax.io.trace import StimulusRecord, Trace
from stance_jax.model import QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD
from stance_jax.stimulus import PRTS, ExternalTorque, Multisine, SurfaceTilt, VisualTilt

SETTING = {
    "inertia_kg_m2": 66.0,
    "passive_stiffness_mgh": 0.73,
    "control_stiffness_mgh": 0.63,
    "control_damping": 250.0,
    "control_delay": 0.15,
    "proprioceptive_weight": 0.7,
    "visual_weight": 0.2,
    "quiet_sway_rms_deg": 0.23,
    "forced_sway_rms_deg": 0.5,
    "measurement_noise": 1e-4,
}
"""The lumped comparison setting: sway inertia J (kg m^2, moving tissue included), passive
elastic and neural stiffness in m g h, K_d (N m s/rad), tau (s), Peterka's sensory weights at a
small stimulus, the rms of the quiet sway (white torque noise) and of the forced sway (deg), white
measurement noise (rad)."""
FREE = list(DESIGN_FREE)
"""Free quantities, those of ``fit.design.experiment.FREE`` (noise_torque and measurement_noise
are added); a weight that does not enter under a stimulus kind (both in quiet stance and under a
torque, W_V under a surface tilt, W_P under a visual tilt) has no information and is left out of
that row's covariance (held known)."""
SENSITIVITY_MEASUREMENT_NOISE = 1e-6
"""The torque rows at 180 s are repeated at this measurement noise (rad): how much of the
information the 1e-4 rad noise floor costs at the highest excited frequencies."""
RECORDING_HZ = 100.0
DURATIONS = (60.0, 180.0, 600.0)
REALISATIONS = 4
KINDS = {"torque": ExternalTorque, "surface": SurfaceTilt, "visual": VisualTilt}
SIGNALS = {
    "PRTS": lambda: PRTS(1.0, state_s=0.25, stages=5),
    "PRTS (position)": lambda: PRTS(1.0, state_s=0.25, stages=5, velocity=False),
    "multisine flat": lambda: Multisine.design(20.0, 0.05, 3.0, slope=0.0, rms=1.0),
    "multisine ~ f": lambda: Multisine.design(20.0, 0.05, 3.0, slope=1.0, rms=1.0),
    "multisine ~ f^2": lambda: Multisine.design(20.0, 0.05, 3.0, slope=2.0, rms=1.0),
}
"""Signals at unit size, scaled per kind to the forced sway: Peterka's velocity PRTS (242 states
of 0.25 s, 60.5 s cycle; its spectrum falls as 1/f), the same states as a position (flat to the
sinc envelope's first zero at 4 Hz), multisines of the odd harmonics of 0.05 Hz in 0.05-3 Hz
(20 s period, Schroeder phases) with amplitudes flat, rising as f and as f^2."""
LUMPED_180S_MGH = {
    "PRTS": 0.55,
    "multisine flat": 0.41,
    "multisine ~ f": 0.105,
    "multisine ~ f^2": 0.064,
}
"""Standard errors of the passive stiffness (m g h) that the lumped model of the comparison
(body J s^2 - m g h, passive K + B s, delayed PD) gives at 180 s, for comparison."""
LEFT_OUT = {
    None: ("control_proprioceptive_weight", "control_visual_weight"),
    "torque": ("control_proprioceptive_weight", "control_visual_weight"),
    "surface": ("control_visual_weight",),
    "visual": ("control_proprioceptive_weight",),
}
"""The names left out of each kind's covariance (they do not enter its likelihood)."""


def setting():
    """The base parameters (thesis set, body inertia raised to J), the true closed loop, the free
    values at the truth, m g h and the passive elastic stiffness per unit stiffness scale."""
    base = stance_jax.thesis_parameters()
    J0 = 1.0 / float(input_matrix(QuasiStaticModel(), base, ExternalTorque)[1, 0])
    base = eqx.tree_at(lambda p: p.body.I_zz, base, base.body.I_zz + SETTING["inertia_kg_m2"] - J0)
    J = 1.0 / float(input_matrix(QuasiStaticModel(), base, ExternalTorque)[1, 0])
    assert abs(J - SETTING["inertia_kg_m2"]) < 1e-9 * J
    mgh = float(gravitational_stiffness(base))
    per_scale = float(passive_elastic_stiffness(base))  # linear in the stiffness scale
    controller = DelayedPD(
        SETTING["control_stiffness_mgh"] * mgh,
        SETTING["control_damping"],
        SETTING["control_delay"],
        proprioceptive_weight=SETTING["proprioceptive_weight"],
        visual_weight=SETTING["visual_weight"],
    )
    truth = {
        "stiffness_scale": SETTING["passive_stiffness_mgh"] * mgh / per_scale,
        "control_stiffness": float(controller.stiffness),
        "control_damping": float(controller.damping),
        "control_delay": float(controller.delay),
        "control_proprioceptive_weight": float(controller.proprioceptive_weight),
        "control_visual_weight": float(controller.visual_weight),
    }
    return base, ClosedLoop(QuasiStaticModel(), controller), truth, mgh, per_scale, J0


def main() -> dict:
    t_start = time.perf_counter()
    base, model, truth, mgh, per_scale, J0 = setting()
    dt_rec, dt = 1.0 / RECORDING_HZ, 1.0 / STIMULUS_RATE_HZ
    stride = round(dt / dt_rec)
    n_max = int(round(max(DURATIONS) / dt))
    t_rec = np.arange(n_max * stride) * dt_rec

    # the truth's linear closed loop and the torque noise that gives the quiet sway
    params = base.scaled(truth["stiffness_scale"], 1.0)
    ss = state_space(params, jnp.zeros(model.n_states), model=model)
    A, B = np.asarray(ss.A), np.asarray(ss.B)
    assert np.all(np.linalg.eigvals(A).real < 0), "the true closed loop is unstable"
    plant = state_space(params, jnp.zeros(2), model=QuasiStaticModel())
    P_unit = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    noise = np.radians(SETTING["quiet_sway_rms_deg"]) / np.sqrt(P_unit[0, 0])
    meas = SETTING["measurement_noise"]
    values = dict(truth, noise_torque=float(noise), measurement_noise=meas)
    space = None

    def bound(objective):
        nonlocal space
        if space is None:
            space = ParameterSpace(objective.free_quantities(FREE))
        return objective.bind(space)

    probe = bound(
        StochasticObjective(
            None,
            base,
            StochasticData(jnp.zeros(n_max), jnp.asarray(dt), jnp.ones(n_max)),
            model=model,
            noise=WhiteNoise(),
        )
    )
    names = list(space.names)
    sde = probe.sde(jnp.asarray(space.to_values(space.to_internal(values))))
    respond = eqx.filter_jit(response)

    def summary(F, kind, dv):
        keep = [i for i, n in enumerate(names) if n not in LEFT_OUT[kind]]
        cov_u = np.linalg.inv(F[np.ix_(keep, keep)])
        cov = cov_u * np.outer(dv[keep], dv[keep])
        sub = [names[i] for i in keep]
        se = dict(zip(sub, np.sqrt(np.diag(cov))))
        i, j = sub.index("stiffness_scale"), sub.index("control_stiffness")
        g = np.zeros(len(sub))
        g[i], g[j] = per_scale, 1.0
        return {
            "passive_mgh": float(se["stiffness_scale"] * per_scale / mgh),
            "control_stiffness_mgh": float(se["control_stiffness"] / mgh),
            "control_damping": float(se["control_damping"]),
            "control_delay": float(se["control_delay"]),
            "proprioceptive_weight": float(se.get("control_proprioceptive_weight", np.nan)),
            "visual_weight": float(se.get("control_visual_weight", np.nan)),
            "total_mgh": float(np.sqrt(g @ cov @ g) / mgh),
            "corr_passive_neural": float(cov[i, j] / np.sqrt(cov[i, i] * cov[j, j])),
        }

    def table_rows(meas, kinds, signals, durations, timings):
        """The rows at measurement noise ``meas`` (rad)."""
        at = dict(values, measurement_noise=meas)
        u = space.to_internal(at)
        v = np.asarray(space.to_values(u))
        np.testing.assert_allclose(v, [at[n] for n in names], rtol=1e-10)
        dv = np.asarray(jax.jacfwd(space.to_values)(u)).diagonal()

        # quiet stance: the noise's share of the information, mean over realisations
        quiet = {T: [] for T in durations}
        t0 = time.perf_counter()
        for r in range(REALISATIONS):
            y_all = np.asarray(quiet_sway(sde, noise, meas, dt, n_max, jax.random.PRNGKey(r)))
            for T in durations:
                n = int(round(T / dt))
                y = y_all[:n] - y_all[:n].mean()
                data = StochasticData(jnp.asarray(y), jnp.asarray(dt), jnp.ones(n)).padded(n_max)
                objective = eqx.tree_at(lambda o: o.data, probe, data)
                Fe, FS = (np.asarray(x) for x in information_terms(objective, u))
                quiet[T].append(Fe + FS)
                if r == 0 and T == max(durations):  # the split is linearise's information
                    lin = objective.linearise(u)
                    np.testing.assert_allclose(Fe + FS, np.asarray(lin.information), rtol=1e-8)
        quiet = {T: np.mean(F, axis=0) for T, F in quiet.items()}
        timings["quiet_s"] = timings.get("quiet_s", 0.0) + time.perf_counter() - t0
        rows = [
            {
                "kind": None,
                "signal": "quiet stance",
                "duration_s": T,
                "measurement_noise": meas,
                "stimulus_rms": 0.0,
                "forced_sway_rms_deg": 0.0,
                "se": summary(quiet[T], None, dv),
            }
            for T in durations
        ]

        # the stimuli: the forced response's share, one noise-free evaluation each
        t0 = time.perf_counter()
        for kind_name in kinds:
            kind = KINDS[kind_name]
            G = input_matrix(model, params, kind)
            for signal_name in signals:
                unit = np.asarray(SIGNALS[signal_name]()(jnp.asarray(t_rec)))
                known = KnownInput(jnp.asarray(unit), jnp.asarray(dt_rec), kind=kind, stride=1)
                alpha = np.asarray(respond(jnp.asarray(A), G, known))
                steady = alpha[t_rec >= min(60.5, t_rec[-1] / 2)]  # after the transient
                amplitude = np.radians(SETTING["forced_sway_rms_deg"]) / np.std(steady)
                u_rec = amplitude * unit
                alpha = amplitude * alpha
                for T in durations:
                    m = int(round(T / dt_rec))
                    trace = Trace(
                        t_rec[:m],
                        alpha[:m],
                        f"{kind_name} {signal_name}",
                        stimulus=StimulusRecord(kind_name, u_rec[:m], kind_name),
                    )
                    objective = StochasticObjective.from_trace(
                        trace, model=model, sample_rate=STIMULUS_RATE_HZ, base=base
                    )
                    objective = bound(objective).optimised_form(n_max)
                    Fe, _ = (np.asarray(x) for x in information_terms(objective, u))
                    sway = float(np.std(alpha[:m][t_rec[:m] >= min(60.5, T / 3)]))
                    rows.append(
                        {
                            "kind": kind_name,
                            "signal": signal_name,
                            "duration_s": T,
                            "measurement_noise": meas,
                            "stimulus_rms": float(np.std(u_rec[:m])),
                            "stimulus_unit": "N m" if kind_name == "torque" else "rad",
                            "forced_sway_rms_deg": float(np.degrees(sway)),
                            "se": summary(Fe + quiet[T], kind_name, dv),
                        }
                    )
        timings["stimuli_s"] = timings.get("stimuli_s", 0.0) + time.perf_counter() - t0
        return rows

    timings = {}
    rows = table_rows(meas, list(KINDS), list(SIGNALS), DURATIONS, timings)
    sensitivity = table_rows(
        SENSITIVITY_MEASUREMENT_NOISE, ["torque"], list(SIGNALS), (180.0,), timings
    )
    timings["total_s"] = time.perf_counter() - t_start
    model_facts = {
        "inertia_thesis_kg_m2": J0,
        "mgh_Nm_per_rad": mgh,
        "passive_elastic_per_scale_Nm_per_rad": per_scale,
        "passive_damping_Nm_s_per_rad": float(-plant.A[1, 1] * SETTING["inertia_kg_m2"]),
        "noise_torque_Nm_s05": float(noise),
        "pade_order": model.controller.pade_order,
        "closed_loop_eigenvalues": sorted(
            (complex(z) for z in np.linalg.eigvals(A)), key=lambda z: -z.real
        )[:2],
    }
    return {
        "setting": SETTING,
        "truth": values,
        "free": names,
        "model": {
            k: str(x) if k == "closed_loop_eigenvalues" else x for k, x in model_facts.items()
        },
        "recording_hz": RECORDING_HZ,
        "likelihood_hz": STIMULUS_RATE_HZ,
        "realisations": REALISATIONS,
        "lumped_180s_passive_se_mgh": LUMPED_180S_MGH,
        "rows": rows,
        "sensitivity_rows": sensitivity,
        "timings": timings,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
        },
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "-"
    return f"{x:.2g}" if abs(x) < 100 else f"{x:.0f}"


def table(result: dict, key: str = "rows") -> str:
    head = (
        "| stimulus | T (s) | stimulus rms | passive (m g h) | K_p (m g h) | K_d (N m s/rad) | "
        "tau (s) | W_P | W_V | total (m g h) | corr(passive, K_p) |"
    )
    lines = [head, "| --- " * 11 + "|"]
    for row in result[key]:
        se = row["se"]
        if row["kind"] is None:
            label, size = "quiet stance", "-"
        else:
            label = f"{row['kind']}: {row['signal']}"
            size = (
                f"{row['stimulus_rms']:.3g} N m"
                if row["kind"] == "torque"
                else f"{np.degrees(row['stimulus_rms']):.3g} deg"
            )
        lines.append(
            f"| {label} | {row['duration_s']:.0f} | {size} | "
            + " | ".join(
                _fmt(se[k])
                for k in (
                    "passive_mgh",
                    "control_stiffness_mgh",
                    "control_damping",
                    "control_delay",
                    "proprioceptive_weight",
                    "visual_weight",
                    "total_mgh",
                )
            )
            + f" | {se['corr_passive_neural']:.3f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    result = main()
    print(
        "standard errors from the expected Fisher information of the known-input likelihood "
        f"at {STIMULUS_RATE_HZ:g} Hz; forced sway {SETTING['forced_sway_rms_deg']} deg rms, "
        f"quiet sway {SETTING['quiet_sway_rms_deg']} deg rms"
    )
    print(table(result))
    print(
        f"\nthe torque rows at 180 s with measurement noise {SENSITIVITY_MEASUREMENT_NOISE:g} rad"
    )
    print(table(result, "sensitivity_rows"))
    print(f"timings (s): {json.dumps({k: round(x, 1) for k, x in result['timings'].items()})}")
    out = pathlib.Path(__file__).with_name("stimulus_identifiability.json")
    out.write_text(json.dumps(result, indent=1) + "\n")
    sys.exit(0)
