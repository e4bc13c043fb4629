"""The hierarchical model (``fit.hierarchy``, as ``stance fit-group`` runs it) on the 30 shared
force-plate trials (10 subjects x 3) as one group, then split into two halves (subjects 0-4 and 5-9
of one population: no true difference), against the per-trial fits: docs/groups.md's table.

The per-trial fits are those of ``benchmarks/real_recordings.py`` (its JSON: run it first), the
same active fit as ``stance fit-group``'s (free passive stiffness scale with its default prior,
K_p, K_d and tau, each subject's body and the force plates' measurement model, started at the
default DelayedPD); the fits that did not converge are left out as fit-group leaves them out.
The sway metrics and the leg shares are computed from the recordings here.

    python benchmarks/real_groups.py            # sampling (minutes), writes real_groups.json
    python benchmarks/real_groups.py --report   # the table again

Data: CC-BY 4.0 -- dos Santos, Fukuchi, Fukuchi & Duarte (2017), PeerJ 5:e3626, as re-exported by
rikasd/zIP_poststroke.
"""

from __future__ import annotations

import os

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import argparse
import json
import pathlib
import platform
import sys
import time
import types

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "data" / "forceplate"
FITS = HERE / "real_recordings.json"
OUT = HERE / "real_groups.json"
SHOWN = ("control_delay_s", "control_damping_per_mgh_s", "control_stiffness_per_mgh")


def fitted(row: dict):
    """The stored fit of one trial in the form :func:`fit.hierarchy.trial` reads (``derived``,
    ``estimates``, ``std_errors``)."""
    damping_rel = row["control_damping_se"] / row["control_damping_Nms"]
    return types.SimpleNamespace(
        derived={
            "control": {
                "per_mgh": row["control_per_mgh"],
                "std_error_per_mgh": row["control_per_mgh_se"],
            },
            "control_damping": {
                "per_mgh": row["control_damping_per_mgh_s"],
                "std_error_per_mgh": row["control_damping_per_mgh_s"] * damping_rel,
            },
            "total": {
                "per_mgh": row["total_per_mgh"],
                "std_error_per_mgh": row["total_per_mgh_se"],
            },
        },
        estimates={"control_delay": row["control_delay_s"], "noise_torque": row["noise_torque"]},
        std_errors={
            "control_delay": row["control_delay_se"],
            "noise_torque": row["noise_torque_se"],
        },
    )


def trials_of(rows: list[dict]):
    """The converged force-plate fits as trials of one group ``all``, and the others' reasons."""
    from fit.hierarchy import subject_of, trial
    from stance_jax.analysis.legs import leg_shares
    from stance_jax.io import read_trace

    trials, excluded = [], {}
    for row in (r for r in rows if r["trial"].startswith("control_")):
        if not row["converged"]:
            excluded[row["trial"]] = row["message"]
            continue
        trace = read_trace(SHARED / f"{row['trial']}.tsv", "forceplate")
        subject = subject_of(trace.source)
        trials.append(trial(fitted(row), trace, subject, "all", leg_shares(trace)))
    return trials, excluded


def per_trial_sd(trials, name: str) -> dict:
    """The median standard error of one trial and the between-trial SD within a subject (log)."""
    by_subject: dict[str, list[float]] = {}
    for t in trials:
        v = t["values"].get(name)
        if v is not None and v > 0:
            by_subject.setdefault(t["subject"], []).append(np.log(v))
    within = np.sqrt(np.mean([np.var(v, ddof=1) for v in by_subject.values() if len(v) > 1]))
    se = np.median([t["std_errors"][name] / t["values"][name] for t in trials])
    return {"median_trial_se_log": float(se), "between_trial_sd_log": float(within)}


def markdown(result: dict) -> str:
    one, halves = result["one_group"], result["halves"]
    lines = [
        "| quantity | group mean (95 %) | between subjects (log SD) | between trials | one "
        "trial's SE (log) | mean shrinkage | halves: second - first (95 %) |",
        "|" + " --- |" * 7,
    ]
    for name in SHOWN:
        mean = one["groups"]["all"]["mean"][name]
        spread = one["groups"]["all"]["spread"][name]["estimate"]
        within = one["within_subject_sd"][name]["estimate"]
        shrink = np.mean([s[name]["shrinkage"] for s in one["groups"]["all"]["subjects"].values()])
        d = halves["difference"][name]
        lines.append(
            f"| {name} | {mean['estimate']:.4g} ({mean['interval_95'][0]:.4g}-"
            f"{mean['interval_95'][1]:.4g}) | {spread:.3f} | {within:.3f} | "
            f"{result['per_trial'][name]['median_trial_se_log']:.3f} | {shrink:.2f} | "
            f"{d['estimate']:+.3g} ({d['interval_95'][0]:+.3g} .. {d['interval_95'][1]:+.3g}) |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true", help="print the stored tables")
    args = parser.parse_args()
    if args.report:
        print(markdown(json.loads(OUT.read_text())))
        return
    if not SHARED.is_dir():
        sys.exit(f"real_groups: {SHARED} is absent; the recordings are not part of this repository")
    if not FITS.exists():
        sys.exit(f"real_groups: {FITS} is absent: run python benchmarks/real_recordings.py first")
    import jax

    jax.config.update("jax_enable_x64", True)
    from fit.hierarchy import Trial, compare_groups

    trials, excluded = trials_of(json.loads(FITS.read_text())["trials"])
    start = time.perf_counter()
    one, _ = compare_groups(trials)
    one_s = time.perf_counter() - start
    halves, _ = compare_groups(
        [
            Trial(
                t.source,
                t.subject,
                "first" if int(t.subject.split("_")[1]) < 5 else "second",
                t.values,
                t.std_errors,
            )
            for t in trials
        ]
    )
    stored = [
        {"source": t.source, "subject": t.subject, "values": t.values, "std_errors": t.std_errors}
        for t in trials
    ]
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "trials": stored,
        "excluded": excluded,
        "one_group": {k: one[k] for k in ("groups", "within_subject_sd", "sampler")}
        | {"sample_s": one_s},
        "halves": {k: halves[k] for k in ("groups", "difference", "difference_of", "sampler")},
        "per_trial": {name: per_trial_sd(stored, name) for name in SHOWN},
    }
    OUT.write_text(json.dumps(result, indent=1, default=lambda x: x.tolist()) + "\n")
    print(markdown(result))


if __name__ == "__main__":
    main()
