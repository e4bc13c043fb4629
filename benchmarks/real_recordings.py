"""Passive and active fits of the real recordings in ../shared/data.

The 30 force-plate trials (10 subjects x 3) and the motion-capture trial, each model as ONE vmapped
batch (``fit.fit_batch`` with ``compare=True``: the active batch, then the passive batch of the same
5 Hz samples).  Active: free stiffness_scale (with its default prior), K_p, K_d, tau, the noise
intensity and the measurement noise; ``--noise lowpass`` also frees the corner of low-pass torque
noise.  Passive: stiffness_scale and the nuisances.  Prints the markdown tables of
``docs/fitting.md`` (per trial; per subject the between-trial reproducibility) and writes
``benchmarks/real_recordings[_lowpass].json``.

    python benchmarks/real_recordings.py [--noise white|lowpass] [--trials N]
    python benchmarks/real_recordings.py --report benchmarks/real_recordings.json
                                                             # the tables again
    python benchmarks/real_recordings.py --lab-prior benchmarks/real_recordings.json

``--lab-prior FIRST.json`` fits the force-plate trials again with a log-normal prior on the
measurement noise: the distribution of the estimates that FIRST.json's trials determined (interior,
finite standard error), i.e. of the two plates and reader this laboratory used for all of them
(:func:`lab_prior`); the motion-capture trial keeps its row.  It writes
``benchmarks/real_recordings_lab_prior.json``.

Data: CC-BY 4.0 -- BMClab "BMC" teaching repository (M. Duarte, UFABC), and dos Santos, Fukuchi,
Fukuchi & Duarte (2017), PeerJ 5:e3626, as re-exported by rikasd/zIP_poststroke.
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import argparse
import json
import pathlib
import platform
import re
import sys
import time

import jax
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "data"
FREE_NAMES = ["stiffness_scale", "control_stiffness", "control_damping", "control_delay"]
"""The names of :func:`active_free`'s quantities (as the results report them)."""


def active_free(lowpass: bool = False) -> list:
    """The free quantities of the active fits: the passive stiffness scale, K_p, K_d and tau, and
    with low-pass torque noise its corner."""
    import fit

    gains = [fit.ControlGain(g) for g in ("stiffness", "damping", "delay")]
    return [fit.Scale("stiffness"), *gains] + ([fit.NoiseCorner()] if lowpass else [])


LITERATURE = {
    "total_per_mgh": (1.2, 1.7),
    "control_damping_per_mgh_s": (0.3, 0.77),
    "control_delay_s": (0.1, 0.35),
}
"""Peterka 2002 as used by Peterka-model toolboxes (../shared/LITERATURE.md): K_p 1.2-1.7 m g h
(with a small
passive share, i.e. total stiffness), K_d 0.3-0.77 m g h s, tau 0.1-0.35 s."""


def recordings(trials: int | None = None):
    """The mocap trial and the force-plate trials (sorted by subject and trial), read by
    stance_jax.io."""
    from stance_jax.io import read_trace

    if not SHARED.is_dir():
        sys.exit(
            f"real_recordings: {SHARED} is absent; the recordings are not part of this repository"
        )
    paths = sorted(
        (SHARED / "forceplate").glob("control_*_trial_*.tsv"),
        key=lambda p: tuple(map(int, re.findall(r"\d+", p.name))),
    )[:trials]
    traces = [read_trace(SHARED / "mocap" / "bmc_posture_quiet_standing.csv", "mocap")]
    return traces + [read_trace(p, "forceplate") for p in paths]


def lab_prior(rows: list[dict]) -> dict:
    """The log-normal distribution of the measurement noise over the force-plate trials of
    ``rows`` that determine it (not at a bound, finite standard error): the geometric mean and
    the SD of the logs, and the mean and SD of the value that :class:`fit.LogNormal`
    takes."""
    values = np.array(
        [
            r["measurement_noise"]
            for r in rows
            if r["trial"].startswith("control_")
            and "measurement_noise" not in r["at_bound"]
            and np.isfinite(r["measurement_noise_se"])
        ]
    )
    mu, s = float(np.mean(np.log(values))), float(np.std(np.log(values), ddof=1))
    mean = float(np.exp(mu + s**2 / 2))
    return {
        "trials": len(values),
        "geometric_mean_rad": float(np.exp(mu)),
        "log_sd": s,
        "mean_rad": mean,
        "sd_rad": mean * float(np.sqrt(np.expm1(s**2))),
    }


def fit_all(traces, lowpass: bool, prior: dict | None = None):
    """One vmapped active fit of ``traces`` compared with the passive model; with ``prior`` (of
    :func:`lab_prior`) the measurement noise under that log-normal prior."""
    import fit
    from fit import LogNormal
    from stance_jax.model.control import DEFAULT_PD

    free = active_free(lowpass)
    if prior is not None:
        free.append(
            fit.Nuisance("measurement_noise", prior=LogNormal(prior["mean_rad"], prior["sd_rad"]))
        )
    start = time.perf_counter()
    results = fit.fit_batch(traces, free, "stochastic", controller=DEFAULT_PD, compare=True)
    return results, time.perf_counter() - start


def at_bound(result) -> list[str]:
    """Free groups within 0.02 % of a bound's log-range, or run to 0 (estimate below 1e-3 standard
    errors)."""
    out = []
    for g in result.groups:
        value, se = result.estimates[g["name"]], result.std_errors[g["name"]]
        if g["bounds"] is not None:
            lo, hi = np.log(g["bounds"])
            s = (np.log(value) - lo) / (hi - lo)
            if min(s, 1 - s) < 2e-4:
                out.append(g["name"])
        elif not np.isfinite(se) or value < 1e-3 * se:
            out.append(g["name"])
    return out


def row(result) -> dict:
    d, e, s = result.derived, result.estimates, result.std_errors
    c = result.comparison
    return {
        "trial": pathlib.Path(result.source).stem,
        "converged": result.converged,
        "message": result.message,
        "at_bound": at_bound(result),
        **{f"{k}_per_mgh": d[k]["per_mgh"] for k in ("control", "passive_elastic", "total")},
        **{
            f"{k}_per_mgh_se": d[k]["std_error_per_mgh"]
            for k in ("control", "passive_elastic", "total")
        },
        "control_damping_Nms": e["control_damping"],
        "control_damping_se": s["control_damping"],
        "control_damping_per_mgh_s": d["control_damping"]["per_mgh"],
        "control_delay_s": e["control_delay"],
        "control_delay_se": s["control_delay"],
        "noise_corner_hz": e.get("noise_corner_hz"),
        "noise_corner_hz_se": s.get("noise_corner_hz"),
        "noise_torque": e["noise_torque"],
        "noise_torque_se": s["noise_torque"],
        "measurement_noise": e["measurement_noise"],
        "measurement_noise_se": s["measurement_noise"],
        "measurement_model": result.options.get("measurement"),
        "delta_aic": c["delta_aic"],
        "delta_bic": c["delta_bic"],
        "misfit_active": c["active"]["spectrum_log10_rms_ratio_below_1Hz"],
        "misfit_passive": c["passive"]["spectrum_log10_rms_ratio_below_1Hz"],
        "misfit_floor": result.goodness.get("spectrum_log10_rms_floor_below_1Hz"),
        "passive_converged": c["passive"]["converged"],
        "upright_stable": result.goodness["upright_stable"],
    }


def reproducibility(rows: list[dict]) -> dict:
    """Per quantity over the force-plate subjects: the between-trial SD within a subject against the
    median standard error of one trial, and the intraclass correlation
    ICC(1) = (MSB - MSW) / (MSB + (k - 1) MSW), over the fits that converged with no group at a
    bound (subjects with at least two)."""
    subjects: dict[str, list[dict]] = {}
    for r in (r for r in rows if r["converged"] and not r["at_bound"]):
        m = re.match(r"control_(\d+)_trial_\d+", r["trial"])
        if m:
            subjects.setdefault(m.group(1), []).append(r)
    groups = [g for g in subjects.values() if len(g) >= 2]
    out = {"subjects": len(groups), "trials": sum(len(g) for g in groups)}
    for name, se in (
        ("total_per_mgh", "total_per_mgh_se"),
        ("control_per_mgh", "control_per_mgh_se"),
        ("control_damping_Nms", "control_damping_se"),
        ("control_delay_s", "control_delay_se"),
        ("noise_torque", "noise_torque_se"),
    ):
        x = [np.array([r[name] for r in g]) for g in groups]
        within = float(np.sqrt(np.mean([np.var(v, ddof=1) for v in x])))
        k = np.mean([len(v) for v in x])
        grand = np.mean(np.concatenate(x))
        msb = sum(len(v) * (v.mean() - grand) ** 2 for v in x) / (len(x) - 1)
        msw = within**2
        out[name] = {
            "between_trial_sd": within,
            "median_se": float(np.median([r[se] for g in groups for r in g])),
            "icc1": float((msb - msw) / (msb + (k - 1) * msw)),
            "per_subject": {
                s: [float(np.mean(v)), float(np.std(v, ddof=1))]
                for s, v in zip((s for s, g in subjects.items() if len(g) >= 2), x)
            },
        }
    return out


def markdown(rows: list[dict], repro: dict, lowpass: bool) -> str:
    head = (
        "| trial | K_p/mgh | passive/mgh | total/mgh | K_d (N m s/rad) | tau (s) | "
        + ("f_c (Hz) | " if lowpass else "")
        + "sigma_w | meas. noise (rad) | dAIC | misfit active / passive "
        "(floor) | converged |"
    )
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for r in rows:
        bound = f", {'/'.join(r['at_bound'])} at bound" if r["at_bound"] else ""
        floor = f" ({r['misfit_floor']:.2f})" if r["misfit_floor"] is not None else ""
        cells = [
            r["trial"],
            f"{r['control_per_mgh']:.2f} +/- {r['control_per_mgh_se']:.2f}",
            f"{r['passive_elastic_per_mgh']:.2f} +/- {r['passive_elastic_per_mgh_se']:.2f}",
            f"{r['total_per_mgh']:.3f} +/- {r['total_per_mgh_se']:.3f}",
            f"{r['control_damping_Nms']:.0f} +/- {r['control_damping_se']:.0f}",
            f"{r['control_delay_s']:.3f} +/- {r['control_delay_se']:.3f}",
        ]
        if lowpass:
            cells.append(f"{r['noise_corner_hz']:.3g} +/- {r['noise_corner_hz_se']:.2g}")
        cells += [
            f"{r['noise_torque']:.3g} +/- {r['noise_torque_se']:.2g}",
            f"{r['measurement_noise']:.2g} +/- {r['measurement_noise_se']:.2g}",
            f"{r['delta_aic']:.1f}",
            f"{r['misfit_active']:.2f} / {r['misfit_passive']:.2f}{floor}",
            ("yes" if r["converged"] else "**no**") + bound,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "| quantity | between-trial SD (within subject) | median s.e. of one trial | ICC(1) over "
        f"{repro['subjects']} subjects ({repro['trials']} trials) |",
        "| --- | --- | --- | --- |",
    ]
    for name, v in repro.items():
        if isinstance(v, dict):
            lines.append(
                f"| {name} | {v['between_trial_sd']:.3g} | {v['median_se']:.3g} | {v['icc1']:.2f} |"
            )
    return "\n".join(lines)


def summary(rows: list[dict]) -> dict:
    plates = [r for r in rows if r["trial"].startswith("control_")]
    ok = [r for r in plates if r["converged"] and not r["at_bound"]]
    return {
        "forceplate_trials": len(plates),
        "converged_no_bound": len(ok),
        "measurement_noise_interior": int(
            sum(
                "measurement_noise" not in r["at_bound"] and np.isfinite(r["measurement_noise_se"])
                for r in plates
            )
        ),
        "active_wins_aic": sum(r["delta_aic"] < 0 for r in plates),
        "median_misfit_active": float(np.median([r["misfit_active"] for r in plates])),
        "median_misfit_passive": float(np.median([r["misfit_passive"] for r in plates])),
        "median_misfit_floor": (
            float(np.median([r["misfit_floor"] for r in plates]))
            if all(r["misfit_floor"] is not None for r in plates)
            else None
        ),
        "median_total_per_mgh": float(np.median([r["total_per_mgh"] for r in plates])),
        "median_control_damping_per_mgh_s": float(
            np.median([r["control_damping_per_mgh_s"] for r in plates])
        ),
        "median_delay_s": float(np.median([r["control_delay_s"] for r in plates])),
        "literature": LITERATURE,
    }


def document(noise: str, wall: float, rows: list[dict], free: list[str]) -> dict:
    """The JSON document of one run: its settings, summary, reproducibility and per-trial rows."""
    return {
        "noise": noise,
        "wall_s": wall,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "free": free,
        "summary": summary(rows),
        "reproducibility": reproducibility(rows),
        "trials": rows,
    }


def write(path: pathlib.Path, out: dict) -> None:
    path.write_text(json.dumps(out, indent=1, default=lambda x: x.tolist()) + "\n")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", choices=["white", "lowpass"], default="white")
    parser.add_argument(
        "--trials", type=int, default=None, help="only the first N force-plate trials"
    )
    parser.add_argument(
        "--report",
        type=pathlib.Path,
        default=None,
        help="print the tables of a JSON written before, without fitting",
    )
    parser.add_argument(
        "--lab-prior",
        type=pathlib.Path,
        default=None,
        metavar="FIRST_JSON",
        help="fit the force-plate trials again, the measurement noise under the log-normal "
        "distribution of FIRST_JSON's determined estimates",
    )
    args = parser.parse_args(argv)
    if args.lab_prior is not None:
        jax.config.update("jax_enable_x64", True)
        first = json.loads(args.lab_prior.read_text())
        prior = lab_prior(first["trials"])
        traces = recordings(args.trials)[1:]  # the force plates: the mocap trial keeps its row
        results, wall = fit_all(traces, first["noise"] == "lowpass", prior)
        rows = [r for r in first["trials"] if not r["trial"].startswith("control_")]
        rows += [row(r) for r in results]
        out = document(
            first["noise"], wall, rows, FREE_NAMES + ["measurement_noise (log-normal lab prior)"]
        )
        out["lab_prior"] = prior | {"from": str(args.lab_prior)}
        if args.trials is None:
            write(HERE / "real_recordings_lab_prior.json", out)
    elif args.report is not None:
        out = json.loads(args.report.read_text())
        rows = out["trials"]
        out |= {"summary": summary(rows), "reproducibility": reproducibility(rows)}
    else:
        jax.config.update("jax_enable_x64", True)
        traces = recordings(args.trials)
        results, wall = fit_all(traces, args.noise == "lowpass")
        rows = [row(r) for r in results]
        out = document(args.noise, wall, rows, FREE_NAMES)
        name = "real_recordings" + ("_lowpass" if args.noise == "lowpass" else "") + ".json"
        if args.trials is None:
            write(HERE / name, out)
    print(markdown(rows, out["reproducibility"], out["noise"] == "lowpass"))
    print(json.dumps(out["summary"]))


if __name__ == "__main__":
    main()
