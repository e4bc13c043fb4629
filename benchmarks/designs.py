"""Designed perturbations against the field's stimuli: for each stimulus kind the multisine that
``fit.design.design`` finds for the passive elastic stiffness (A-optimal, 180 s, 0.5 deg rms of
forced sway and the kind's stimulus limit), against a flat 0.05-3 Hz multisine and Peterka's PRTS
under the same limits (``fit.design.assess``), and the same torque design over 60-600 s; the
Bayesian design under a prior on the passive stiffness.  Prints the markdown tables of
``docs/design.md`` and writes ``benchmarks/designs.json``.

    python benchmarks/designs.py
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import json  # noqa: E402
import math  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

import stance_jax  # noqa: E402, F401
from fit.design import Constraints, assess, design, experiment  # noqa: E402
from fit.design.prior import truth_prior  # noqa: E402
from stance_jax.stimulus import KINDS, PRTS, Multisine  # noqa: E402

LIMITS = {
    "torque": ("N m", 30.0),
    "surface": ("deg", math.radians(2.0)),
    "visual": ("deg", math.radians(5.0)),
}
"""Each kind's stimulus rms limit: a pelvis push of 30 N m rms, a 2 deg rms surface tilt, a 5 deg
rms scene tilt (beyond about 2-4 deg the sensory weights themselves shift; Peterka 2002)."""
SWAY_DEG = 0.5
DURATIONS = (60.0, 180.0, 600.0)
PRIOR = {
    "passive_stiffness_mgh": {"mean": 0.6, "sd": 0.3},
    "control_delay": {"mean": 0.15, "sd": 0.04},
}
"""The Bayesian design's prior: the active fits' passive-stiffness prior and a spread of delays."""


def row(label, a, kind):
    to_unit = (lambda x: x) if kind == "torque" else math.degrees
    return {
        "stimulus": label,
        "std_errors": a.std_errors,
        "sway_rms_deg": math.degrees(a.sway_rms),
        "stimulus_rms": to_unit(a.stimulus_rms),
        "stimulus_peak": to_unit(a.stimulus_peak),
        "crest_factor": a.crest_factor,
        "binding": a.binding,
    }


def main() -> dict:
    t0 = time.perf_counter()
    nominal = experiment()
    out = {"kinds": {}, "durations": [], "bayesian": None}
    for name, (unit, limit) in LIMITS.items():
        kind = KINDS[name]
        limits = Constraints(math.radians(SWAY_DEG), stimulus_rms=limit)
        d = design(nominal, kind, limits)
        flat = assess(nominal, kind, Multisine.design(20.0, 0.05, 3.0), limits, 180.0)
        prts = assess(nominal, kind, PRTS(1.0), limits, 180.0)
        f, X = d.assessment.signal.spectrum()
        out["kinds"][name] = {
            "unit": unit,
            "converged": d.converged,
            "rows": [
                row("designed", d.assessment, name),
                row("flat multisine", flat, name),
                row("PRTS", prts, name),
            ],
            "lines_hz": [float(x) for x, a in zip(f, abs(X)) if a > 0.05 * abs(X).max()],
        }
    torque = Constraints(math.radians(SWAY_DEG), stimulus_rms=30.0)
    for T in DURATIONS:
        d = design(nominal, KINDS["torque"], torque, duration_s=T)
        out["durations"].append({"duration_s": T, **row("designed", d.assessment, "torque")})
    truth, draws = truth_prior(PRIOR, 16, seed=0)
    prior = jax.vmap(experiment)(draws)
    robust = design(experiment(truth), KINDS["torque"], torque, prior=prior)
    plain = design(experiment(truth), KINDS["torque"], torque)
    out["bayesian"] = {
        "prior": PRIOR,
        "draws": 16,
        "robust": row("Bayesian", robust.assessment, "torque"),
        "nominal": row("nominal", plain.assessment, "torque"),
    }
    out["seconds"] = time.perf_counter() - t0
    out["machine"] = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "jax": jax.__version__,
    }
    out["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    return out


def tables(out) -> str:
    lines = [
        "| kind | stimulus | passive (m g h) | K_p (m g h) | K_d | tau (s) | W_P | W_V | "
        "sway (deg rms) | stimulus rms | peak | crest | binds |",
        "| --- " * 13 + "|",
    ]
    for name, k in out["kinds"].items():
        for r in k["rows"]:
            se = r["std_errors"]
            lines.append(
                f"| {name} | {r['stimulus']} | "
                + " | ".join(
                    "-" if not math.isfinite(se[t]) else f"{se[t]:.2g}"
                    for t in (
                        "passive_stiffness",
                        "control_stiffness",
                        "control_damping",
                        "control_delay",
                        "proprioceptive_weight",
                        "visual_weight",
                    )
                )
                + f" | {r['sway_rms_deg']:.2f} | {r['stimulus_rms']:.3g} {k['unit']} | "
                f"{r['stimulus_peak']:.3g} | {r['crest_factor']:.2f} | {r['binding']} |"
            )
    lines += ["", "| torque design, T (s) | passive (m g h) | K_p | tau (s) |", "| --- " * 4 + "|"]
    for r in out["durations"]:
        se = r["std_errors"]
        lines.append(
            f"| {r['duration_s']:.0f} | {se['passive_stiffness']:.3g} | "
            f"{se['control_stiffness']:.3g} | {se['control_delay']:.2g} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    result = main()
    print(tables(result))
    for name, k in result["kinds"].items():
        print(
            name, "converged", k["converged"], "lines (Hz) above 5 % of the largest:", k["lines_hz"]
        )
    b = result["bayesian"]
    print(
        "bayesian",
        json.dumps({k: b[k]["std_errors"]["passive_stiffness"] for k in ("robust", "nominal")}),
    )
    print(f"{result['seconds']:.0f} s")
    pathlib.Path(__file__).with_name("designs.json").write_text(
        json.dumps(result, indent=1, default=str) + "\n"
    )
