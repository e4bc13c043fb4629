"""How the dominant and non-dominant legs share the weight and the corrective ankle torque in the
30 shared dual-force-plate trials (dos Santos et al. 2017, PeerJ 5:e3626, CC-BY 4.0; docs/legs.md).

Writes ``benchmarks/leg_shares.json`` and prints a Markdown table: per subject the means over its
three trials, then the mean over subjects of the dominant leg's shares and of the
dominant-minus-non-dominant differences, with standard errors from the scatter between subjects
(and, for comparison, the trials' own within-trial standard errors). Also the torque share with
the ankles put 5 cm behind the mean CoM instead of under it (the plates do not locate the ankle).

    python benchmarks/leg_shares.py [--data ../shared/data/forceplate]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import warnings

import numpy as np

from stance_jax.analysis.legs import leg_shares
from stance_jax.io import read_forceplate

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "forceplate"
OUT = ROOT / "benchmarks" / "leg_shares.json"
ANKLE_SHIFT_M = -0.05
"""The ankle put 5 cm behind the mean CoM (the ankle under the mean CoM by default)."""
LEGS = ("dominant", "non-dominant")


def trial(path: pathlib.Path) -> dict:
    """The dominant leg's shares of one trial, and the torque share with the ankle moved."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # these recordings read without a warning
        trace = read_forceplate(path)
        moved = read_forceplate(path, ankle_ap_m=trace.metadata["ankle_ap_m"] + ANKLE_SHIFT_M)
    shares, shifted = leg_shares(trace)[LEGS[0]], leg_shares(moved)[LEGS[0]]
    keys = ("weight_share", "weight_share_std_error", "torque_share", "torque_share_std_error")
    return {k: shares[k] for k in keys} | {
        "low_torque_share": shares["by_band"]["low"]["torque_share"],
        "high_torque_share": shares["by_band"]["high"]["torque_share"],
        "torque_share_ankle_moved": shifted["torque_share"],
        "band_hz": shares["band_hz"],
    }


def mean_se(values) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    return float(values.mean()), float(values.std(ddof=1) / np.sqrt(values.size))


def summarise(trials: dict) -> dict:
    """Per-subject means and, over subjects, the dominant leg's mean shares and the dominant minus
    non-dominant differences (2 share - 1) with their standard errors."""
    subjects = sorted({name.rsplit("_trial_", 1)[0] for name in trials}, key=lambda s: int(s[8:]))
    per_subject = {
        s: {
            k: float(np.mean([v[k] for n, v in trials.items() if n.startswith(s + "_trial_")]))
            for k in next(iter(trials.values()))
            if k != "band_hz"
        }
        for s in subjects
    }
    overall = {}
    for k in ("weight_share", "torque_share", "low_torque_share", "high_torque_share"):
        means = [per_subject[s][k] for s in subjects]
        overall[k] = mean_se(means)
        overall[k.replace("share", "difference")] = mean_se(2 * np.array(means) - 1)
    gap = [per_subject[s]["torque_share"] - per_subject[s]["weight_share"] for s in subjects]
    overall["torque_minus_weight_share"] = mean_se(gap)
    within = {
        k: float(np.sqrt(np.mean([v[k] ** 2 for v in trials.values()])))
        for k in ("weight_share_std_error", "torque_share_std_error")
    }
    between = {  # the scatter of a subject's three trials about their mean
        k: float(
            np.sqrt(
                np.mean(
                    [
                        np.var([v[k] for n, v in trials.items() if n.startswith(s + "_")], ddof=1)
                        for s in subjects
                    ]
                )
            )
        )
        for k in ("weight_share", "torque_share")
    }
    moved = [v["torque_share_ankle_moved"] - v["torque_share"] for v in trials.values()]
    return {
        "per_subject": per_subject,
        "over_subjects": overall,
        "within_trial_se_rms": within,
        "between_trial_sd": between,
        "ankle_moved_change_max": float(np.max(np.abs(moved))),
    }


def table(summary: dict) -> str:
    rows = [
        "| subject | weight share (dom.) | torque share (dom.) | below 0.5 Hz | above 0.5 Hz |",
        "| --- | --- | --- | --- | --- |",
    ]
    for s, v in summary["per_subject"].items():
        rows.append(
            f"| {s} | {v['weight_share']:.3f} | {v['torque_share']:.3f} | "
            f"{v['low_torque_share']:.3f} | {v['high_torque_share']:.3f} |"
        )
    o = summary["over_subjects"]
    cell = lambda k: f"{o[k][0]:.3f} ± {o[k][1]:.3f}"  # noqa: E731
    rows.append(
        f"| mean ± SE | {cell('weight_share')} | {cell('torque_share')} | "
        f"{cell('low_torque_share')} | {cell('high_torque_share')} |"
    )
    rows.append(
        f"| dom. − non-dom. | {cell('weight_difference')} | {cell('torque_difference')} | "
        f"{cell('low_torque_difference')} | {cell('high_torque_difference')} |"
    )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=pathlib.Path, default=DATA)
    args = parser.parse_args()
    files = sorted(args.data.glob("control_*_trial_*.tsv"))
    if not files:
        raise SystemExit(f"no control_*_trial_*.tsv in {args.data}")
    trials = {path.stem: trial(path) for path in files}
    summary = summarise(trials)
    OUT.write_text(json.dumps({"trials": trials, **summary}, indent=1) + "\n")
    print(table(summary))
    o = summary["over_subjects"]
    print(
        f"\ntorque share minus weight share (dominant): {o['torque_minus_weight_share'][0]:.3f} ± "
        f"{o['torque_minus_weight_share'][1]:.3f}; within-trial SE (RMS) "
        f"{summary['within_trial_se_rms']}; between-trial SD {summary['between_trial_sd']}; "
        f"ankle moved 5 cm back: torque shares change by at most "
        f"{summary['ankle_moved_change_max']:.3f}"
    )


if __name__ == "__main__":
    main()
